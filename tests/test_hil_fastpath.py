"""The HIL path's speedups change no byte on the wire.

- ``hil_state_quaternion`` converts the truth's arrays with ``tolist()`` before rounding (numpy's
  ``__round__`` was most of its cost); the reference below is the previous implementation, verbatim.
- pymavlink computes its CRC with ``fastcrc`` when installed (a project dependency for that reason);
  frames packed and parsed with it equal those of pymavlink's pure-Python CRC.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic


def _reference_hil_state_quaternion(truth: VehicleTruth, position: Geodetic):
    q = [float(v) for v in truth.quat_ned_frd]
    p, q_rate, r = (float(v) for v in truth.angular_velocity_frd_rad_s)
    vel_cm_s = [hm._clip_int(v * 100.0) for v in truth.velocity_ned_m_s]
    acc_mg = [hm._clip_int(a / hm._G0_M_S2 * 1000.0) for a in truth.acceleration_ned_m_s2]
    airspeed_cm_s = min(65535, int(round(float(np.linalg.norm(truth.velocity_ned_m_s)) * 100.0)))
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_usec=int(truth.time_us), attitude_quaternion=q, rollspeed=p, pitchspeed=q_rate, yawspeed=r,
        lat=int(round(position.lat_deg * 1e7)), lon=int(round(position.lon_deg * 1e7)),
        alt=int(round(position.alt_m * 1000.0)),
        vx=vel_cm_s[0], vy=vel_cm_s[1], vz=vel_cm_s[2],
        ind_airspeed=airspeed_cm_s, true_airspeed=airspeed_cm_s,
        xacc=acc_mg[0], yacc=acc_mg[1], zacc=acc_mg[2],
    )


def _random_truth(rng: np.random.Generator, k: int) -> VehicleTruth:
    q = rng.normal(size=4)
    # Scales from hover to the int16 clip limits (327 m/s, ~33 g), and exact .5 cm/s ties.
    scale = 10.0 ** rng.uniform(-3, 3)
    vel = rng.normal(size=3) * scale
    if k % 7 == 0:
        vel = np.round(vel * 100.0) / 100.0 + 0.005
    return VehicleTruth(time_us=4000 * (k + 1), position_ned_m=rng.normal(size=3) * 50,
                        velocity_ned_m_s=vel, acceleration_ned_m_s2=rng.normal(size=3) * scale,
                        quat_ned_frd=q / np.linalg.norm(q), angular_velocity_frd_rad_s=rng.normal(size=3),
                        specific_force_frd_m_s2=rng.normal(size=3), on_ground=False)


def test_hil_state_quaternion_bytes_unchanged():
    rng = np.random.default_rng(3)
    a, b = MavCodec(1, 200), MavCodec(1, 200)
    for k in range(3000):
        truth = _random_truth(rng, k)
        pos = Geodetic(47.0 + rng.uniform(-1, 1), 8.0 + rng.uniform(-1, 1), 400 + rng.uniform(-50, 50))
        assert a.encode(hm.hil_state_quaternion(truth, pos)) == b.encode(_reference_hil_state_quaternion(truth, pos))


def test_fastcrc_frames_equal_pure_python_crc(monkeypatch):
    from pymavlink.dialects.v20 import development as dialect

    if dialect.x25crc is not getattr(dialect, "_x25crc_fast", None):
        pytest.skip("fastcrc is not installed: pymavlink uses its pure-Python CRC")
    rng = np.random.default_rng(4)
    msgs = [hm.hil_state_quaternion(_random_truth(rng, k), Geodetic(47.4, 8.5, 488.0)) for k in range(200)]
    msgs += [mavlink.MAVLink_hil_actuator_controls_message(k + 1, rng.uniform(0, 1, 16).tolist(), 129, 1)
             for k in range(200)]
    fast = MavCodec(1, 200)
    wire_fast = [fast.encode(m) for m in msgs]
    monkeypatch.setattr(dialect, "x25crc", dialect._x25crc_slow)
    slow = MavCodec(1, 200)
    assert [slow.encode(m) for m in msgs] == wire_fast
    parsed_slow = MavCodec(2, 1).decode(b"".join(wire_fast))
    monkeypatch.undo()
    parsed_fast = MavCodec(2, 1).decode(b"".join(wire_fast))
    assert len(parsed_fast) == len(parsed_slow) == len(msgs)
    for x, y in zip(parsed_fast, parsed_slow):
        assert x.get_msgbuf() == y.get_msgbuf()
    # A corrupted frame is still rejected by the fast CRC.
    bad = bytearray(wire_fast[0])
    bad[12] ^= 0x01
    codec = MavCodec(2, 1)
    assert codec.decode(bytes(bad)) == [] and codec.stats.bad_crc == 1
    assert math.isfinite(parsed_fast[0].attitude_quaternion[0])
