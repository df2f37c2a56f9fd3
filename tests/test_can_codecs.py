"""Golden bytes: every worked frame of docs/can-protocols.md §1.3, the Dynamixel PING, and codec round trips."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from atdm_sitl.can import bitstuff as bs
from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can import innfos_codec as ic
from atdm_sitl.can.innfos_commands import NO_REPLY_COMMANDS, Alarm, Cmd, Mode


# ---------------------------------------------------------------- INNFOS worked frames (docs/can-protocols.md §1.3)
def test_set_position_60_r():
    assert ic.make_position(60.0) == bytes.fromhex("0A 3C 00 00 00")
    req = ic.decode_request(bytes.fromhex("0A 3C 00 00 00"))
    assert req.cmd == Cmd.SET_POSITION and req.value == 60.0
    assert Cmd.SET_POSITION in NO_REPLY_COMMANDS


def test_set_velocity_100_rpm():
    assert ic.make_velocity(100.0) == bytes.fromhex("09 00 04 44 44")


def test_set_current_2_a():
    assert ic.make_current(2.0, 16.5) == bytes.fromhex("08 00 1F 07 C2")


def test_mode_write_and_ack():
    assert ic.make_mode(Mode.POSITION) == bytes.fromhex("07 03")
    assert ic.decode_reply(bytes.fromhex("07 01")) == ic.WriteAck(0x07, True)
    assert ic.decode_reply(bytes.fromhex("07 00")) == ic.WriteAck(0x07, False)


def test_current_full_scale_iq8():
    r = ic.decode_reply(bytes.fromhex("53 10 80"))
    assert r.value == 16.5


def test_cvp_worked_frame():
    r = ic.decode_reply(bytes.fromhex("94 0A 80 00 03 33 07 C2"))
    assert isinstance(r, ic.CvpReply)
    assert r.position_r == 10.5
    assert r.velocity_rpm == pytest.approx(300, abs=0.1)
    assert r.current_a(16.5) == pytest.approx(2.0, abs=1e-3)
    assert r.encode() == bytes.fromhex("94 0A 80 00 03 33 07 C2")
    assert ic.CvpReply.from_values(10.5, 300, 2.0, 16.5).encode() == bytes.fromhex("94 0A 80 00 03 33 07 C2")


def test_no_reply_set_is_the_three_setpoints():
    assert {0x08, 0x09, 0x0A} == NO_REPLY_COMMANDS
    with pytest.raises(ic.InnfosDecodeError):
        ic.decode_reply(bytes.fromhex("0A 3C 00 00 00"))


def test_alarm_word_is_raw_and_bits_named():
    r = ic.decode_reply(bytes.fromhex("FF 02 05"))
    assert r.word == 0x0205
    assert r.alarms == Alarm.POSITION_STEP | Alarm.LOCKED_ROTOR | Alarm.OVER_VOLTAGE


def test_voltage_is_iq10():
    assert ic.decode_reply(bytes.fromhex("45 A8 00")).value == 42.0


def test_wrong_dlc_and_unknown_command():
    with pytest.raises(ic.InnfosDecodeError, match="DLC 5"):
        ic.decode_request(bytes.fromhex("0A 3C 00"))
    with pytest.raises(ic.UnknownCommandError):
        ic.decode_request(bytes.fromhex("3E"))
    with pytest.raises(ic.InnfosDecodeError):
        ic.decode_request(b"")


def test_out_of_range_is_an_error_not_a_wrap():
    with pytest.raises(ValueError):
        ic.make_position(128.0)
    with pytest.raises(ValueError):
        ic.to_fixed(2.0, 14, 16)


@given(st.floats(-127.99, 127.99))
def test_position_round_trip(x):
    req = ic.decode_request(ic.make_position(x))
    assert abs(req.value - x) <= 2**-25


# ---------------------------------------------------------------- Dynamixel Protocol 2.0
def test_ping_golden():
    assert dc.ping(1).encode() == bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
    assert dc.crc16(bytes.fromhex("FF FF FD 00 01 03 00 01")) == 0x4E19


def test_emanual_read_example():
    # e-manual protocol2 "Read" example: ID 1 reads Present Position (132, 4 bytes).
    assert dc.read(1, 132, 4).encode() == bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")


def test_stuffing_round_trip_and_length():
    pkt = dc.write(1, 116, bytes.fromhex("FF FF FD 00"))
    raw = pkt.encode()
    assert b"\xff\xff\xfd\xfd" in raw[7:]
    assert raw[5] | raw[6] << 8 == len(raw) - 7
    assert dc.decode(raw) == pkt


def test_crc_error_detected():
    raw = bytearray(dc.ping(1).encode())
    raw[-1] ^= 1
    with pytest.raises(dc.CrcError):
        dc.decode(bytes(raw))


def test_parser_resyncs_on_garbage():
    p = dc.PacketParser()
    good = dc.ping(3).encode()
    out = p.feed(b"\x00\xff\x12\xff\xff\xfd\x00\x99" + good[:5])
    out += p.feed(good[5:] + b"\xff")
    pkts = [o for o in out if isinstance(o, dc.Packet)]
    assert pkts == [dc.ping(3)]


@given(st.binary(max_size=40))
def test_stuff_unstuff_inverse(body):
    assert dc.unstuff(dc.stuff(body)) == body


def test_sdk_packet_handler_agrees():
    """Our encoder and the official dynamixel_sdk produce the same bytes (its txPacket path)."""
    from dynamixel_sdk import protocol2_packet_handler as p2

    class Port:
        is_using = False

        def clearPort(self):
            pass

        def writePort(self, packet):
            self.sent = bytes(packet)
            return len(packet)

    port = Port()
    ph = p2.Protocol2PacketHandler()
    txpacket = [0] * 14
    txpacket[4] = 1
    txpacket[5], txpacket[6] = 7, 0
    txpacket[7] = dc.Instruction.READ
    txpacket[8:12] = [132, 0, 4, 0]
    ph.txPacket(port, txpacket)
    assert port.sent == dc.read(1, 132, 4).encode()


# ---------------------------------------------------------------- bit stuffing
def test_bit_counts_within_bounds():
    for n in range(9):
        lo, hi = 47 + 8 * n, bs.worst_case_bit_count(n)
        for arb in (0x000, 0x001, 0x2AA, 0x7FF):
            for fill in (0x00, 0xFF, 0x55, 0x0F):
                bits = bs.frame_bit_count(arb, bytes([fill]) * n)
                assert lo <= bits <= hi
    assert bs.worst_case_bit_count(8) == 135


def test_stuff_count_rule():
    assert bs.stuff_count([0] * 5) == 1
    assert bs.stuff_count([0] * 9) == 1
    assert bs.stuff_count([0] * 10) == 2
    assert bs.stuff_count([0] * 5 + [1] * 4) == 2  # 00000 s(1) 1111: the stuff bit starts the next run
    assert bs.stuff_count([0, 1] * 20) == 0


def test_fast_paths_match_the_typed_codec():
    from atdm_sitl.can import innfos_codec as ic

    # The worked CVP frame (docs/can-protocols.md §1.3): 10.5 R, raw velocity 0x0333, raw current 0x07C2 at 16.5 A.
    args = (10.5, 0x0333 / 16384 * 6000, 0x07C2 / 16384 * 16.5, 16.5)
    assert ic.encode_cvp(*args) == bytes.fromhex("940A8000033307C2") == ic.CvpReply.from_values(*args).encode()
    for args in [(-3.25, -7000.0, 20.0, 16.5), (0.0, 1e-3, -1e-3, 16.5), (127.9, 6000.0, -16.5, 16.5)]:
        assert ic.encode_cvp(*args) == ic.CvpReply.from_values(*args).encode()
    for data in [ic.make_position(60.0), ic.make_position(-0.3), ic.make_velocity(100.0), ic.make_current(2.0, 16.5)]:
        assert ic.decode_setpoint(data) == (data[0], ic.decode_request(data).value)
    assert ic.decode_setpoint(b"\x0a\x3c\x00\x00") is None  # wrong DLC: the typed path rejects it
    assert ic.decode_setpoint(ic.make_read(Cmd.READ_CVP)) is None
