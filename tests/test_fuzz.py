"""Fuzzing every byte-level input of the simulator with seeded random and mutated traffic.

Targets (each with the real component behind it, over real loopback sockets / ptys):

- the HIL server's TCP port while a session runs (plant keeps stepping, garbage counted in
  summary.json ``bad_bytes``/``bad_crc``; a well-behaved peer then flies lockstep again);
- the embedded autopilot's ground link (UDP) while it is armed and holding after a take-off (it keeps
  heartbeating, keeps flying, and still answers a command);
- the simulated CAN bus directly and through the socketcand server (bad DLC, unknown IDs and
  commands, error frames, floods, malformed protocol lines); the INNFOS driver still works after;
- the XM430 ptys (garbage and truncated Dynamixel packets); ``dynamixel_sdk`` still pings after.

Sizes: small by default so CI stays fast. On demand::

    ATDM_FUZZ_BYTES=1000000 ATDM_FUZZ_FRAMES=100000 .venv/bin/python -m pytest -q tests/test_fuzz.py

``ATDM_FUZZ_BYTES`` is the number of hostile bytes per MAVLink port and per pty, ``ATDM_FUZZ_FRAMES``
the number of hostile CAN frames / socketcand lines; ``ATDM_FUZZ_SEED`` changes the seed (the
failing seed is in every assertion message, so a failure can be replayed).
"""

from __future__ import annotations

import itertools
import json
import os
import select
import socket
import threading
import time

import can
import numpy as np
import pytest
from support.hil_peer import REPLY, ScriptedPeer
from support.observers import Hooks

from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session

FUZZ_BYTES = int(os.environ.get("ATDM_FUZZ_BYTES", "30000"))
FUZZ_FRAMES = int(os.environ.get("ATDM_FUZZ_FRAMES", "3000"))
SEED = int(os.environ.get("ATDM_FUZZ_SEED", "7"))
MARKERS = (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)


# ---------------------------------------------------------------------------------------------------
# MAVLink corpus and mutators (pure: a Generator in, bytes out)


def _random_floats(rng: np.random.Generator, n: int) -> list[float]:
    """Mostly ordinary numbers, sometimes the values a parser must survive: NaN, +-inf, huge."""
    special = np.array([np.nan, np.inf, -np.inf, 3.4e38, -3.4e38, 0.0, -1.0, 1e-45])
    out = rng.normal(0.0, 1e3, n)
    pick = rng.random(n) < 0.3
    out[pick] = rng.choice(special, int(pick.sum()))
    return [float(v) for v in out]


def real_frames(codec: MavCodec, rng: np.random.Generator) -> list[bytes]:
    """Valid frames a HIL/ground link sees (and some it should not): the seeds for the mutators."""
    f = _random_floats(rng, 64)
    m = mavlink
    msgs = [
        m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        m.MAVLink_hil_actuator_controls_message(int(rng.integers(1, 2**40)), [0.5] * 16, 129, 1),
        m.MAVLink_command_long_message(1, 1, int(rng.integers(0, 65536)), 0, *f[0:7]),
        m.MAVLink_command_long_message(0, 0, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, *f[7:14]),
        m.MAVLink_command_long_message(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(
            1,
            1,
            0,
            int(rng.integers(0, 65536)),
            0,
            0,
            *f[14:18],
            int(rng.integers(-(2**31), 2**31)),
            int(rng.integers(-(2**31), 2**31)),
            f[18],
        ),
        m.MAVLink_hil_sensor_message(int(rng.integers(0, 2**63)), *f[19:32], 0x1FFF, 0),
        m.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1),
        m.MAVLink_param_request_read_message(
            1, 1, bytes(rng.integers(1, 128, 16, dtype=np.uint8)), int(rng.integers(-32768, 32768))
        ),
        m.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", f[32], 9),
        m.MAVLink_param_request_list_message(1, 1),
        m.MAVLink_mission_count_message(1, 1, int(rng.integers(0, 65536)), 0),
        m.MAVLink_mission_item_int_message(
            1,
            1,
            int(rng.integers(0, 65536)),
            6,
            16,
            0,
            1,
            *f[33:37],
            int(rng.integers(-(2**31), 2**31)),
            int(rng.integers(-(2**31), 2**31)),
            f[37],
            0,
        ),
        m.MAVLink_mission_request_int_message(1, 1, int(rng.integers(0, 65536)), 0),
        m.MAVLink_mission_ack_message(1, 1, int(rng.integers(0, 256)), 0),
        m.MAVLink_set_mode_message(1, int(rng.integers(0, 256)), int(rng.integers(0, 2**32))),
        m.MAVLink_manual_control_message(
            1, *(int(v) for v in rng.integers(-32768, 32768, 4)), int(rng.integers(0, 65536))
        ),
        m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, int(rng.integers(1, 20)), int(rng.integers(0, 65536)), *f[38:49]
        ),
        m.MAVLink_hil_gps_message(int(rng.integers(0, 2**63)), 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 10),
        m.MAVLink_system_time_message(int(rng.integers(0, 2**63)), 0),
        m.MAVLink_statustext_message(6, b"fuzz"),
    ]
    return [codec.encode(msg) for msg in msgs]


def nasty_frames(codec: MavCodec) -> list[bytes]:
    """Valid frames that once broke the HIL loop, sent first in every run (regressions): a
    SET_MESSAGE_INTERVAL with NaN / inf parameters (crashed the session with ValueError /
    OverflowError) and HIL_ACTUATOR_CONTROLS from the future (made every later lockstep wait
    succeed at once, so the loop stopped reading the peer)."""
    m, nan, inf = mavlink, float("nan"), float("inf")
    return [
        codec.encode(msg)
        for msg in (
            m.MAVLink_command_long_message(0, 0, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, nan, 5000, 0, 0, 0, 0, 0),
            m.MAVLink_command_long_message(0, 0, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, inf, 0, 0, 0, 0, 0),
            m.MAVLink_command_long_message(0, 0, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -inf, nan, 0, 0, 0, 0, 0),
            m.MAVLink_hil_actuator_controls_message(2**62, [1.0] * 16, 129, 1),
        )
    ]


def mutate(frame: bytes, corpus: list[bytes], rng: np.random.Generator) -> bytes:
    """One hostile chunk derived from a real frame: flipped bytes, truncation, splice, bogus length,
    a bare start marker, random bytes, or the frame untouched (valid, possibly an unexpected id)."""
    b = bytearray(frame)
    kind = int(rng.integers(0, 8))
    if kind == 0:  # flip 1-4 bytes anywhere (header, payload or CRC)
        for i in rng.integers(0, len(b), int(rng.integers(1, 5))):
            b[i] ^= int(rng.integers(1, 256))
    elif kind == 1:  # truncated frame
        b = b[: int(rng.integers(1, len(b)))]
    elif kind == 2:  # splice: the head of one frame, the tail of another
        other = corpus[int(rng.integers(0, len(corpus)))]
        b = b[: int(rng.integers(1, len(b)))] + bytearray(other[int(rng.integers(0, len(other))) :])
    elif kind == 3:  # bogus payload length (claims more or less than follows)
        b[1] = int(rng.integers(0, 256))
    elif kind == 4:  # a start marker followed by random bytes
        b = bytearray([MARKERS[int(rng.integers(0, 2))]]) + bytearray(
            rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        )
    elif kind == 5:  # pure noise
        b = bytearray(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes())
    elif kind == 6:  # bogus message id with a (now wrong) CRC, MAVLink 2 only
        if b[0] == mavlink.PROTOCOL_MARKER_V2 and len(b) > 9:
            b[7:10] = int(rng.integers(0, 2**24)).to_bytes(3, "little")
    return bytes(b)  # kind 7: the valid frame as is


def hostile_stream(rng: np.random.Generator, codec: MavCodec, chunk_limit: int):
    """Yields hostile chunks of at most ``chunk_limit`` bytes, forever (the caller counts bytes)."""
    corpus = real_frames(codec, rng)
    while True:
        if rng.random() < 0.05:
            corpus = real_frames(codec, rng)  # fresh random field values now and then
        seed = corpus[int(rng.integers(0, len(corpus)))]
        yield mutate(seed, corpus, rng)[:chunk_limit]


# ---------------------------------------------------------------------------------------------------
# (a) the HIL server while a session runs


class FuzzingPeer(threading.Thread):
    """A flight stack that answers every HIL_SENSOR with lockstep controls, preceded by hostile bytes.

    The hostile chunks never contain HIL_ACTUATOR_CONTROLS the peer did not mean (the corpus' one is a
    valid frame; mutated ones fail their CRC). Stops after ``budget`` hostile bytes and hangs up.
    """

    def __init__(self, port: int, budget: int, seed: int) -> None:
        super().__init__(daemon=True, name="fuzzing-peer")
        self.port, self.budget = port, budget
        self.rng = np.random.default_rng(seed)
        self.codec = MavCodec(1, 1)
        self.sent = 0
        self.sensors = 0
        self.sim_times_us: list[int] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:
            self.error = exc

    def _run(self) -> None:
        deadline = time.monotonic() + 30
        while True:
            try:
                sock = socket.create_connection(("127.0.0.1", self.port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
        sock.settimeout(0.5)
        chunks = itertools.chain(nasty_frames(MavCodec(1, 1)), hostile_stream(self.rng, MavCodec(1, 1), 600))
        buf = MavCodec(200, 200)  # decodes what the simulator sends us
        try:
            while self.sent < self.budget:
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    data = b""
                if data == b"" and sock.fileno() < 0:
                    return
                for msg in buf.decode(data):
                    if msg.get_type() != "HIL_SENSOR":
                        continue
                    self.sensors += 1
                    self.sim_times_us.append(msg.time_usec)
                    junk = next(chunks)
                    self.sent += len(junk)
                    reply = self.codec.encode(
                        mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.0] * 16, 1, 1)
                    )
                    sock.sendall(junk + reply)
                if not data:  # nothing arrived: a stalled exchange; hostile bytes keep coming
                    junk = next(chunks)
                    self.sent += len(junk)
                    sock.sendall(junk)
        finally:
            sock.close()


def test_hil_server_survives_hostile_streams_and_a_real_peer_flies_after(vehicle, tmp_path):
    instance = 81
    port = port_for_instance(instance)
    fuzzer = FuzzingPeer(port, FUZZ_BYTES, SEED)
    peer = ScriptedPeer(port, lambda i, m: REPLY, max_sensors=500, seed=SEED)

    def next_peer() -> None:
        # Once the fuzzer hung up (the plant pauses), a well-behaved peer connects and must be
        # served in lockstep on the same running plant.
        fuzzer.join(120)
        peer.start()

    def done() -> bool:
        return (peer.is_alive() is False and peer.ident is not None) or peer.log.replies >= 500

    options = RunOptions(
        autopilot="external",
        out_dir=tmp_path / "run",
        instance=instance,
        duration_s=3600,
        lockstep=LockstepConfig(reply_deadline_s=0.02, connect_timeout_s=30),
    )
    fuzzer.start()
    threading.Thread(target=next_peer, daemon=True).start()
    with Session(options, vehicle, observers=[Hooks(should_stop=done)]) as session:
        summary = session.run()
    fuzzer.join(5)
    peer.stop()
    peer.join(5)
    ctx = f"seed {SEED}, {fuzzer.sent} hostile bytes"
    assert fuzzer.error is None, f"{ctx}: {fuzzer.error!r}"
    assert fuzzer.sent >= FUZZ_BYTES, ctx
    assert peer.error is None, f"{ctx}: {peer.error!r}"
    # The plant kept stepping under fire: the fuzzer saw sim time advance, strictly.
    times = fuzzer.sim_times_us
    assert len(times) > 10 and all(b > a for a, b in zip(times, times[1:])), ctx
    # The garbage was counted, not swallowed silently.
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["bad_bytes"] + on_disk["bad_crc"] > 0, ctx
    assert on_disk["bad_bytes"] == summary.bad_bytes and on_disk["bad_crc"] == summary.bad_crc
    # Frames of ids the dialect does not know are one count, not one key per id: the summary stays
    # small whatever a peer sends (messages_in names only messages of the dialect).
    assert on_disk["unknown_messages"] == summary.unknown_messages > 0, ctx
    assert not [k for k in on_disk["messages_in"] if k.startswith("UNKNOWN_")], on_disk["messages_in"]
    assert set(on_disk["messages_in"]) <= set(mavlink.mavlink_map[i].msgname for i in mavlink.mavlink_map), ctx
    assert len(json.dumps(on_disk)) < 4096, on_disk["messages_in"]
    # And the next flight stack was served normally, in lockstep, on the same running plant.
    assert summary.ended_by == "done", ctx
    assert summary.connections == 2 and summary.reconnects == 1, ctx
    assert peer.log.replies >= 500, ctx
    # The server kept reading the hostile peer to the end: most of its genuine replies (those not
    # swallowed by a preceding truncated frame) were decoded, so its hostile bytes were too.
    from_fuzzer = summary.messages_in.get("HIL_ACTUATOR_CONTROLS", 0) - peer.log.replies
    assert from_fuzzer >= fuzzer.sensors // 2, f"{ctx}: {from_fuzzer} of {fuzzer.sensors} replies decoded"


# ---------------------------------------------------------------------------------------------------
# (b) the embedded autopilot's ground link while it flies


class RawGcs:
    """A raw-socket ground station on 127.0.0.1:14540+N (where the autopilot sends), counting what
    it hears; the autopilot's own address is learnt from its heartbeats."""

    def __init__(self, instance: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 14540 + instance))
        self.sock.settimeout(0.2)
        self.codec = MavCodec(255, 190)
        self.autopilot: tuple[str, int] | None = None
        self.heartbeats: list[tuple[float, int]] = []  # (wall time, base_mode)
        self.acks: list = []
        self.relative_alt_m = float("nan")
        self.prearm_ok = False

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in self.codec.decode(data):
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.autopilot = addr
                    self.heartbeats.append((time.monotonic(), msg.base_mode))
                elif kind == "COMMAND_ACK":
                    self.acks.append(msg)
                elif kind == "GLOBAL_POSITION_INT":
                    self.relative_alt_m = msg.relative_alt * 1e-3
                elif kind == "SYS_STATUS":
                    bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
                    self.prearm_ok = bool(msg.onboard_control_sensors_health & bit)

    def send(self, data: bytes) -> None:
        assert self.autopilot is not None
        self.sock.sendto(data, self.autopilot)

    def command(self, system_id: int, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.codec.encode(mavlink.MAVLink_command_long_message(system_id, 1, command, 0, *p)))

    def wait_ack(self, command: int, timeout_s: float):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for a in self.acks:
                if a.command == command:
                    self.acks.remove(a)
                    return a
            self.pump(0.1)
        return None

    def close(self) -> None:
        self.sock.close()


def test_ground_link_keeps_flying_and_answering_under_hostile_udp(vehicle, tmp_path):
    instance = 82
    sysid = instance + 1
    gcs = RawGcs(instance)
    state: dict = {}
    run_dir = tmp_path / "run"

    def fly() -> None:
        try:
            deadline = time.monotonic() + 150
            while not gcs.prearm_ok and time.monotonic() < deadline:
                gcs.pump(0.5)
            assert gcs.prearm_ok, "no pre-arm OK within 150 s"
            gcs.command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            ack = gcs.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 5)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
            gcs.command(
                sysid, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")
            )
            ack = gcs.wait_ack(mavlink.MAV_CMD_NAV_TAKEOFF, 5)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
            end = time.monotonic() + 60
            while not gcs.relative_alt_m > 1.5 and time.monotonic() < end:
                gcs.pump(0.2)
            assert gcs.relative_alt_m > 1.5, f"did not climb: {gcs.relative_alt_m}"
            # Under fire: hostile datagrams at the autopilot while it holds in the air.
            rng = np.random.default_rng(SEED)
            chunks = hostile_stream(rng, MavCodec(255, 190), 1400)
            sent, t0 = 0, time.monotonic()
            hb_before = len(gcs.heartbeats)
            while sent < FUZZ_BYTES:
                # A datagram of several hostile chunks (UDP: each datagram parsed on its own).
                datagram = b"".join(next(chunks) for _ in range(int(rng.integers(1, 4))))[:1400]
                gcs.send(datagram)
                sent += len(datagram)
                if sent % 20 < 3:
                    gcs.pump(0.001)
            gcs.pump(2.5)
            state["sent"], state["fuzz_s"] = sent, time.monotonic() - t0
            state["heartbeats_during"] = len(gcs.heartbeats) - hb_before
            state["armed_after"] = bool(gcs.heartbeats[-1][1] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            state["alt_after"] = gcs.relative_alt_m
            # Still answers a well-formed request after the storm.
            # (Retried like MAVSDK retries a command: UDP is lossy, and a hostile SET_MESSAGE_INTERVAL
            # may have left a stream running fast enough to overflow our receive buffer.)
            gcs.acks.clear()
            for attempt in range(3):
                gcs.command(sysid, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                state["ack_after"] = gcs.wait_ack(mavlink.MAV_CMD_REQUEST_MESSAGE, 3)
                if state["ack_after"] is not None:
                    break
            state["command_attempts"] = attempt + 1
            gaps = np.diff([t for t, _ in gcs.heartbeats[hb_before - 1 :]])
            state["max_heartbeat_gap_s"] = float(gaps.max()) if gaps.size else float("inf")
        except BaseException as exc:
            state["error"] = exc
        finally:
            state["done"] = True

    flyer = threading.Thread(target=fly, daemon=True)
    options = RunOptions(
        autopilot="embedded",
        out_dir=run_dir,
        instance=instance,
        duration_s=3600,
        lockstep=LockstepConfig(connect_timeout_s=60),
    )
    try:
        flyer.start()
        with Session(options, vehicle, observers=[Hooks(should_stop=lambda: state.get("done", False))]) as session:
            summary = session.run()
    finally:
        flyer.join(10)
        gcs.close()
    ctx = f"seed {SEED}"
    assert "error" not in state, f"{ctx}: {state.get('error')!r}"
    assert summary.ended_by == "done", f"{ctx}: the autopilot ended the session: {summary.ended_by}"
    assert state["sent"] >= FUZZ_BYTES
    assert state["heartbeats_during"] >= 1 and state["max_heartbeat_gap_s"] < 2.0, (ctx, state)
    assert state["armed_after"] and state["alt_after"] > 1.5, (ctx, state)
    assert state["ack_after"] is not None and state["ack_after"].result == mavlink.MAV_RESULT_ACCEPTED, (ctx, state)
    assert summary.reconnects == 0, ctx  # (a lockstep timeout or two is load on a shared machine)
    console = (run_dir / "autopilot.log").read_text(errors="replace")
    assert "Traceback" not in console, f"{ctx}: the autopilot logged an exception:\n{console[-3000:]}"


# ---------------------------------------------------------------------------------------------------
# (c) CAN: malformed frames onto the simulated bus, and through socketcand


def hostile_can_frames(rng: np.random.Generator, n: int, device_ids: list[int]):
    """``n`` frames a broken or hostile host could hand a controller: bad DLC, unknown IDs and
    commands, truncated INNFOS commands, extended/FD/error/remote frames. Yields can.Message."""
    from atdm_sitl.can.innfos_commands import Cmd

    commands = [int(c) for c in Cmd]
    for _ in range(n):
        kind = int(rng.integers(0, 9))
        arb = int(rng.choice(device_ids)) if rng.random() < 0.6 else int(rng.integers(0, 0x800))
        size = int(rng.integers(0, 9))
        data = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
        if kind <= 2 and data:  # a known command byte with a random (often wrong-length) payload
            data[0] = int(rng.choice(commands))
        elif kind == 3 and data:  # an unknown command byte
            data[0] = int(rng.integers(0, 256))
        kw: dict = dict(arbitration_id=arb, data=bytes(data), check=False)
        if kind == 4:
            kw["dlc"] = int(rng.integers(0, 16))  # DLC that disagrees with the data (or > 8)
        elif kind == 5:
            kw.update(is_extended_id=True, arbitration_id=int(rng.integers(0, 2**29)))
        elif kind == 6:
            kw.update(is_error_frame=True)
        elif kind == 7:
            kw.update(is_remote_frame=True, data=b"", dlc=int(rng.integers(0, 9)))
        elif kind == 8:
            kw.update(is_fd=True, data=bytes(rng.integers(0, 256, int(rng.integers(9, 65)), dtype=np.uint8)))
        else:
            kw["is_extended_id"] = False
        kw.setdefault("is_extended_id", False)
        yield can.Message(**kw)


def _check_drives_answer(driver, device_ids: list[int]) -> None:
    from atdm_sitl.can.innfos_commands import Mode

    for i in device_ids:
        driver.clear_alarms(i)
        assert driver.handshake(i), f"device {i} no longer answers"
        driver.configure(i, Mode.POSITION)
        s0 = driver.read_cvp(i)
        assert np.isfinite(s0.position_r) and np.isfinite(s0.current_a)


def test_simulated_can_bus_survives_malformed_frames_floods_and_error_frames(vehicle):
    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.rig import ActuatorRig
    from atdm_sitl.can.simbus import SimCanBus
    from atdm_sitl.can.wire import FaultPlan

    rng = np.random.default_rng(SEED)
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(SEED + 1))
    ids = {ch: [d.device_id for d in devs] for ch, devs in rig.layout.can.items()}
    fuzz = {ch: SimCanBus(network=rig.network, channel=ch, node_name=f"fuzz-{ch}") for ch in ids}
    hosts = {ch: SimCanBus(network=rig.network, channel=ch, node_name=f"host-{ch}") for ch in ids}
    rejected, sent = 0, 0
    try:
        media = list(rig.network.media.values())
        for k, msg in enumerate(hostile_can_frames(rng, FUZZ_FRAMES, sorted({i for v in ids.values() for i in v}))):
            ch = list(ids)[k % len(ids)]
            try:
                fuzz[ch].send(msg)
                sent += 1
            except can.CanError:
                rejected += 1  # refused at the controller: invalid frame, tx queue full (a flood)
            if k % 97 == 0:
                # Corrupted transmissions now and then: error frames on the wire, error counters move.
                for m in media:
                    m.faults = FaultPlan(corrupt_probability=0.3) if rng.random() < 0.3 else None
            if k % int(rng.integers(1, 40)) == 0:  # bursts between steps: floods fill the tx queue
                rig.step()
        for m in media:
            m.faults = None
        babbler = media[0].add_babbler(0x000, rig.now_ns, rig.now_ns + 50_000_000)  # 50 ms top-priority flood
        for _ in range(60):
            rig.step()
        media[0].detach(babbler)
        for _ in range(200):  # quiet time: bus-off recoveries, replies drained
            rig.step()
        assert rejected > 0 and sent > 0, (rejected, sent)
        error_frames = sum(m.stats().error_frames for m in media)
        assert error_frames > 0, "no error frame was produced"
        for ch, dev_ids in ids.items():
            for _ in range(3):
                while hosts[ch].recv(0.0) is not None:
                    pass  # whatever the storm left in the host's queue
            _check_drives_answer(InnfosDriver(hosts[ch], timeout_s=0.01, retries=3), dev_ids)
    finally:
        for b in (*fuzz.values(), *hosts.values()):
            b.shutdown()
        rig.close()


@pytest.fixture
def running_can_sim(vehicle):
    from support.can_sim import running_can_simulator

    with running_can_simulator(vehicle, SEED) as sim:
        yield sim


def hostile_socketcand_lines(rng: np.random.Generator, n: int) -> list[bytes]:
    """Protocol lines a broken client could send: malformed sends (bad hex, DLC mismatch, 9+ bytes,
    huge IDs, missing fields), unknown commands, stray brackets, non-ASCII, a long unterminated run."""
    out = []
    for _ in range(n):
        kind = int(rng.integers(0, 10))
        arb = int(rng.integers(0, 0x800)) if rng.random() < 0.8 else int(rng.integers(0, 2**32))
        data = rng.integers(0, 256, int(rng.integers(0, 12)), dtype=np.uint8)
        hexes = " ".join(f"{b:x}" for b in data)
        if kind == 0:
            line = f"< send {arb:03x} {len(data):x} {hexes} >"
        elif kind == 1:
            line = f"< send {arb:03x} {int(rng.integers(0, 16)):x} {hexes} >"
        elif kind == 2:
            line = f"< send {arb:08x} {len(data) % 9:x} {hexes} >"
        elif kind == 3:
            line = f"< send zz{arb:x} 2 g1 0 >"
        elif kind == 4:
            line = "< send >" if rng.random() < 0.5 else f"< send {arb:x} >"
        elif kind == 5:
            line = "< " + rng.choice(["bogus", "open", "open canX", "rawmode", "bcmmode", "echo", ""]) + " >"
        elif kind == 6:
            line = "<<< send 1 1 1 >>>" if rng.random() < 0.5 else "> < >"
        elif kind == 7:
            out.append(bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)))
            continue
        elif kind == 8:
            line = "< send " + "1" * int(rng.integers(100, 5000))
        else:
            line = f"< send {arb:03x} -1 >"
        out.append(line.encode("ascii"))
    return out


def test_socketcand_survives_malformed_lines_and_a_real_client_still_drives(running_can_sim):
    from atdm_sitl.can.drivers.innfos import InnfosDriver

    sim = running_can_sim
    rng = np.random.default_rng(SEED)
    lines = hostile_socketcand_lines(rng, FUZZ_FRAMES)
    raw = socket.create_connection(("127.0.0.1", sim.server.port), timeout=5)
    try:
        assert raw.recv(64) == b"< hi >"
        raw.sendall(b"< open can0 >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"< rawmode >")
        assert raw.recv(64) == b"< ok >"
        for k in range(0, len(lines), 50):
            raw.sendall(b"".join(lines[k : k + 50]))
            while select.select([raw], [], [], 0.0)[0] and raw.recv(65536):
                pass  # replies and frames: read so the server never blocks on us
        raw.sendall(b"< echo >")
        end = time.monotonic() + 5
        seen = b""
        raw.settimeout(0.2)
        while b"< echo >" not in seen and time.monotonic() < end:
            try:
                seen = (seen + raw.recv(65536))[-100_000:]
            except TimeoutError:
                pass
        assert b"< echo >" in seen, "the fuzzed connection stopped answering"
    finally:
        raw.close()
    assert sim.server.rejected > 0
    # A real python-can client on a fresh connection still drives the drives.
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=sim.server.port, channel="can0")
    try:
        ids = [d.device_id for d in sim.rig.layout.can["can0"]]
        _check_drives_answer(InnfosDriver(bus, timeout_s=0.1, retries=3), ids)
    finally:
        bus.shutdown()


# ---------------------------------------------------------------------------------------------------
# (d) Dynamixel: garbage and truncated packets onto the ptys


def hostile_dynamixel(rng: np.random.Generator, budget: int):
    """Chunks of garbage and mutated Dynamixel 2.0 packets (never a valid write of ID or baud: the
    servos must still be reachable at their address afterwards)."""
    from atdm_sitl.can import dynamixel_codec as dc

    def packets() -> list[bytes]:
        return [
            p.encode() if hasattr(p, "encode") else bytes(p)
            for p in (
                dc.ping(int(rng.integers(0, 256)) % 0xFD),
                dc.read(1, 132, 4),
                dc.read(2, int(rng.integers(0, 700)), 4),
                dc.write(1, 65, b"\x01"),
                dc.write(2, 116, int(rng.integers(0, 4096)).to_bytes(4, "little")),
                dc.sync_read(132, 4, [1, 2]),
                dc.action(),
            )
        ]

    sent = 0
    while sent < budget:
        pk = bytearray(packets()[int(rng.integers(0, 7))])
        kind = int(rng.integers(0, 5))
        if kind == 0:
            pk = pk[: int(rng.integers(1, len(pk)))]  # truncated
        elif kind == 1:
            for i in rng.integers(0, len(pk), int(rng.integers(1, 4))):
                pk[i] ^= int(rng.integers(1, 256))  # corrupted (CRC fails)
        elif kind == 2:
            pk[5:7] = int(rng.integers(0, 65536)).to_bytes(2, "little")  # bogus length
        elif kind == 3:
            pk = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        chunk = bytes(pk)
        sent += len(chunk)
        yield chunk


def test_ptys_survive_garbage_and_truncated_dynamixel_packets(running_can_sim, vehicle):
    from atdm_sitl.can import dynamixel_codec as dc
    from atdm_sitl.can.drivers.dynamixel import DynamixelDriver

    sim = running_can_sim
    rng = np.random.default_rng(SEED)
    for ch, pty in sim.ptys.items():
        fd = os.open(pty.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        got = 0
        try:
            import tty

            tty.setraw(fd)
            for chunk in hostile_dynamixel(rng, FUZZ_BYTES):
                view = memoryview(chunk)
                while view:
                    try:
                        view = view[os.write(fd, view) :]
                    except BlockingIOError:
                        time.sleep(0.001)  # the simulated line drains at the servo's baud
                    try:
                        got += len(os.read(fd, 65536))
                    except BlockingIOError:
                        pass
            # The simulated line still carries the burst (1 Mbit/s): read until it has been quiet for
            # 0.3 s, so no late status of the storm is taken for the next request's answer.
            # The bytes cross the line at 10 bits each at 1 Mbit/s, in real time (the simulator is paced).
            line_s = FUZZ_BYTES * 10 / 1e6
            drained_at, end = time.monotonic() + line_s, time.monotonic() + line_s + 20
            quiet_since = time.monotonic()
            while (time.monotonic() < drained_at or time.monotonic() - quiet_since < 0.3) and time.monotonic() < end:
                try:
                    got += len(os.read(fd, 65536))
                    quiet_since = time.monotonic()
                except BlockingIOError:
                    time.sleep(0.01)
        finally:
            os.close(fd)
        # (Few or no status packets come back during the storm: the TTL line is half duplex and the
        # host never stops talking. What matters is that the servos answer once it does.)
        drv = DynamixelDriver(pty.path, working_load_n=vehicle.cable.working_load_n)
        try:
            for d in sim.rig.layout.ttl[ch]:
                assert drv.ping(d.device_id) == dc.XM430_MODEL_NUMBER, f"{ch}: servo {d.device_id} lost"
        finally:
            drv.close()
