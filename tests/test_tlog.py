"""Telemetry logs read back by pymavlink's own tlog reader, frame for frame and stamp for stamp."""

from __future__ import annotations

from pymavlink import mavutil

from atdm_sitl.mavlink.codec import mavlink
from atdm_sitl.mavlink.tlog import TlogWriter, tlog_record


def _frames():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mavlink.MAVLink_heartbeat_message(2, 12, 129, 0x04000000, 4, 3),
        mavlink.MAVLink_statustext_message(4, b"cable broken: elbow_a"),
        mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03),
    ]
    return [m.pack(mav) for m in msgs]


def test_record_layout_is_big_endian_microseconds_then_the_frame():
    frame = _frames()[0]
    rec = tlog_record(1_766_570_000_123_456, frame)
    assert rec[:8] == (1_766_570_000_123_456).to_bytes(8, "big") and rec[8:] == frame


def test_pymavlink_reads_every_frame_with_its_stamp(tmp_path):
    path = tmp_path / "link.tlog"
    t0 = 1_766_570_000_000_000
    frames = _frames()
    with TlogWriter(path) as log:
        for i, frame in enumerate(frames):
            log.write(t0 + i * 250_000, frame)
    assert log.records == 3
    reader = mavutil.mavlink_connection(str(path))
    got = []
    while (msg := reader.recv_match()) is not None:
        got.append(msg)
    reader.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT", "STATUSTEXT", "ATTITUDE"]
    assert [m.get_msgbuf() for m in got] == frames
    assert [round(m._timestamp * 1e6) for m in got] == [t0, t0 + 250_000, t0 + 500_000]
    assert got[1].text == "cable broken: elbow_a"
