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
from atdm_sitl.mavlink.codec import MavCodec, mavlink, pack_frame
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic


def _reference_hil_state_quaternion(truth: VehicleTruth, position: Geodetic):
    q = [float(v) for v in truth.quat_ned_frd]
    p, q_rate, r = (float(v) for v in truth.angular_velocity_frd_rad_s)
    vel_cm_s = [hm._clip_int(v * 100.0) for v in truth.velocity_ned_m_s]
    acc_mg = [hm._clip_int(a / hm._G0_M_S2 * 1000.0) for a in truth.acceleration_ned_m_s2]
    airspeed_cm_s = min(65535, int(round(float(np.linalg.norm(truth.velocity_ned_m_s)) * 100.0)))
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_usec=int(truth.time_us),
        attitude_quaternion=q,
        rollspeed=p,
        pitchspeed=q_rate,
        yawspeed=r,
        lat=int(round(position.lat_deg * 1e7)),
        lon=int(round(position.lon_deg * 1e7)),
        alt=int(round(position.alt_m * 1000.0)),
        vx=vel_cm_s[0],
        vy=vel_cm_s[1],
        vz=vel_cm_s[2],
        ind_airspeed=airspeed_cm_s,
        true_airspeed=airspeed_cm_s,
        xacc=acc_mg[0],
        yacc=acc_mg[1],
        zacc=acc_mg[2],
    )


def _random_truth(rng: np.random.Generator, k: int) -> VehicleTruth:
    q = rng.normal(size=4)
    # Scales from hover to the int16 clip limits (327 m/s, ~33 g), and exact .5 cm/s ties.
    scale = 10.0 ** rng.uniform(-3, 3)
    vel = rng.normal(size=3) * scale
    if k % 7 == 0:
        vel = np.round(vel * 100.0) / 100.0 + 0.005
    return VehicleTruth(
        time_us=4000 * (k + 1),
        position_ned_m=rng.normal(size=3) * 50,
        velocity_ned_m_s=vel,
        acceleration_ned_m_s2=rng.normal(size=3) * scale,
        quat_ned_frd=q / np.linalg.norm(q),
        angular_velocity_frd_rad_s=rng.normal(size=3),
        specific_force_frd_m_s2=rng.normal(size=3),
        on_ground=False,
    )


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
    msgs += [
        mavlink.MAVLink_hil_actuator_controls_message(k + 1, rng.uniform(0, 1, 16).tolist(), 129, 1) for k in range(200)
    ]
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


# -- hand-packed per-tick frames (MavCodec.encode_values / FastDecoder) ------------------------------


def _random_sensor_frame(rng: np.random.Generator, k: int):
    from atdm_sitl.sensors.baro import BaroSample
    from atdm_sitl.sensors.imu import ImuSample
    from atdm_sitl.sensors.mag import MagSample
    from atdm_sitl.sensors.suite import SensorFrame

    t = 4000 * (k + 1)
    acc = rng.normal(size=3) * 10.0
    if k % 5 == 0:
        acc[:] = 0.0  # zeros inside the payload are kept; only trailing ones are cut
    mag = MagSample(t, rng.normal(size=3) * 0.5) if k % 2 else None
    baro = BaroSample(t, 950 + rng.normal(), 11.0 + rng.normal(), 480 + rng.normal()) if k % 3 == 0 else None
    return SensorFrame(t, ImuSample(t, acc, rng.normal(size=3)), mag, baro, None)


def test_hil_sensor_hand_packed_frames_equal_pymavlink():
    rng = np.random.default_rng(5)
    fast, ref, rx = MavCodec(1, 200), MavCodec(1, 200), MavCodec(2, 1)
    for k in range(600):  # > 256: sequence numbers wrap the same way
        frame = _random_sensor_frame(rng, k)
        sensor_id = k % 3 if k % 50 == 0 else 0  # id 0 is a trailing zero: MAVLink 2 cuts it
        wire = fast.encode_values(hm.HIL_SENSOR, hm.hil_sensor_values(frame, sensor_id))
        assert wire == ref.encode(hm.hil_sensor(frame, sensor_id))
        (m,) = rx.decode(wire)
        assert m.get_type() == "HIL_SENSOR" and m.time_usec == frame.time_us and m.id == sensor_id
    assert fast.stats.by_type_out == ref.stats.by_type_out == {"HIL_SENSOR": 600}


def _reference_hil_gps(sample, gps_id: int = 0):
    """The pymavlink-built HIL_GPS before the hand-packed path, verbatim."""
    vn, ve, vd = (float(v) for v in sample.velocity_ned_m_s)
    ground_speed = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
    return mavlink.MAVLink_hil_gps_message(
        time_usec=int(sample.time_us),
        fix_type=int(sample.fix_type),
        lat=int(round(sample.lat_deg * 1e7)),
        lon=int(round(sample.lon_deg * 1e7)),
        alt=int(round(sample.alt_m * 1000.0)),
        eph=min(65534, max(1, int(round(sample.eph_m * 100.0)))),
        epv=min(65534, max(1, int(round(sample.epv_m * 100.0)))),
        vel=min(65534, int(round(ground_speed * 100.0))),
        vn=int(max(-32767, min(32767, round(vn * 100.0)))),
        ve=int(max(-32767, min(32767, round(ve * 100.0)))),
        vd=int(max(-32767, min(32767, round(vd * 100.0)))),
        cog=cog_cdeg,
        satellites_visible=int(sample.satellites_visible),
        id=gps_id,
        yaw=0,
    )


def test_hil_gps_hand_packed_frames_equal_the_pymavlink_builder():
    from atdm_sitl.sensors.gps import GpsSample

    rng = np.random.default_rng(8)
    fast, ref, builder = MavCodec(1, 200), MavCodec(1, 200), MavCodec(1, 200)
    for k in range(600):
        scale = 10.0 ** rng.uniform(-3, 3)  # up to 1 km/s: the int16 cm/s fields clip
        vel = np.zeros(3) if k % 9 == 0 else rng.normal(size=3) * scale
        g = GpsSample(
            4000 * (k + 1),
            4000 * k,
            47.4 + rng.uniform(-1, 1),
            8.5 + rng.uniform(-1, 1),
            488.0 + rng.normal() * 100,
            vel,
            10.0 ** rng.uniform(-3, 3),
            10.0 ** rng.uniform(-3, 3),
            int(rng.integers(0, 30)),
            int(rng.integers(0, 7)),
        )
        gps_id = k % 2
        wire = fast.encode_values(hm.HIL_GPS, hm.hil_gps_values(g, gps_id))
        assert wire == ref.encode(_reference_hil_gps(g, gps_id)) == builder.encode(hm.hil_gps(g, gps_id))
    assert fast.stats.by_type_out == ref.stats.by_type_out == {"HIL_GPS": 600}


def test_hil_state_quaternion_hand_packed_frames_equal_pymavlink():
    rng = np.random.default_rng(6)
    fast, ref = MavCodec(1, 200), MavCodec(1, 200)
    for k in range(1000):
        truth = _random_truth(rng, k)
        pos = Geodetic(47.0 + rng.uniform(-1, 1), 8.0 + rng.uniform(-1, 1), 400 + rng.uniform(-50, 50))
        assert fast.encode_values(hm.HIL_STATE_QUATERNION, hm.hil_state_quaternion_values(truth, pos)) == ref.encode(
            _reference_hil_state_quaternion(truth, pos)
        )


def _random_controls(rng: np.random.Generator, k: int) -> list[float]:
    c = rng.uniform(-1, 1, 16)
    if k % 4 == 0:
        c[6:] = 0.0  # idle aux outputs and mode 0 make a long run of trailing zeros (cut on the wire)
    if k % 9 == 0:
        c[7] = float("nan")
    return c.tolist()


def test_actuator_controls_hand_packed_and_fast_decoded_equal_pymavlink():
    rng = np.random.default_rng(7)
    tx, fast_rx, ref_rx = MavCodec(1, 1), MavCodec(2, 200, fast=(hm.ACTUATOR_CONTROLS_DECODER,)), MavCodec(2, 200)
    for k in range(400):
        controls, mode, flags = _random_controls(rng, k), (129, 0, 1)[k % 3], k % 2
        msg = mavlink.MAVLink_hil_actuator_controls_message(k + 1, controls, mode, flags)
        wire = tx.encode(msg)
        assert wire == pack_frame(
            hm.HIL_ACTUATOR_CONTROLS, k % 256, 1, 1, hm.actuator_controls_values(k + 1, controls, mode, flags)
        )
        (got,) = fast_rx.decode(wire)
        (ref_msg,) = ref_rx.decode(wire)
        want = hm.actuator_controls(ref_msg)
        assert isinstance(got, hm.ActuatorControls)
        assert (got.time_us, got.armed, got.lockstep, got.mode, got.flags) == (
            want.time_us,
            want.armed,
            want.lockstep,
            want.mode,
            want.flags,
        )
        np.testing.assert_array_equal(got.controls, want.controls)  # NaN == NaN here; bitwise float32
    assert fast_rx.stats.by_type_in == ref_rx.stats.by_type_in == {"HIL_ACTUATOR_CONTROLS": 400}


def test_fast_decoder_in_a_hostile_stream_matches_pymavlink():
    """Fast frames mixed with other messages, garbage, corrupt CRCs, signed-looking flags and
    frames split at every possible chunk boundary: same messages in the same order, same counters."""
    rng = np.random.default_rng(8)
    tx = MavCodec(1, 1)
    parts: list[bytes] = []
    for k in range(300):
        kind = k % 6
        if kind == 0:
            parts.append(tx.encode(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3)))
        elif kind == 1:
            parts.append(bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)))
        elif kind == 2:
            bad = bytearray(
                tx.encode(mavlink.MAVLink_hil_actuator_controls_message(k, _random_controls(rng, k), 129, 1))
            )
            bad[int(rng.integers(10, len(bad) - 2))] ^= 0x40
            parts.append(bytes(bad))
        elif kind == 3:
            odd = bytearray(
                tx.encode(mavlink.MAVLink_hil_actuator_controls_message(k, _random_controls(rng, k), 129, 1))
            )
            odd[2] = 0x02  # an incompat flag we do not know: pymavlink's decision, not the fast path's
            parts.append(bytes(odd))
        else:
            parts.append(tx.encode(mavlink.MAVLink_hil_actuator_controls_message(k, _random_controls(rng, k), 129, 1)))
    stream = b"".join(parts)

    def summary(msgs):
        return [
            ("HIL_ACTUATOR_CONTROLS", m.time_us)
            if isinstance(m, hm.ActuatorControls)
            else (m.get_type(), m.time_usec if m.get_type() == "HIL_ACTUATOR_CONTROLS" else None)
            for m in msgs
        ]

    for chunk in (None, len(stream), 1, 7, 81, 93):  # None: one message per read, as a socket delivers
        chunks = parts if chunk is None else [stream[i : i + chunk] for i in range(0, len(stream), chunk)]
        fast, ref = MavCodec(2, 200, fast=(hm.ACTUATOR_CONTROLS_DECODER,)), MavCodec(2, 200)
        got, want = [], []
        for piece in chunks:
            got += fast.decode(piece)
            want += ref.decode(piece)
        assert summary(got) == summary(want)
        if chunk is None:  # the fast path really ran (it steps aside whenever pymavlink holds bytes)
            assert sum(isinstance(m, hm.ActuatorControls) for m in got) >= 50
        assert (fast.stats.messages_in, fast.stats.bad_crc, fast.stats.bad_bytes, fast.stats.by_type_in) == (
            ref.stats.messages_in,
            ref.stats.bad_crc,
            ref.stats.bad_bytes,
            ref.stats.by_type_in,
        )
    assert sum(1 for name, _ in summary(got) if name == "HIL_ACTUATOR_CONTROLS") >= 100


def test_scalar_rotor_commands_equal_the_numpy_clip(vehicle):
    from atdm_sitl.sim.arm_channels import ArmChannelMap

    cmap = ArmChannelMap(vehicle)
    rng = np.random.default_rng(9)
    specials = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1.0, 1.0 + 1e-12, -1e-300]
    for _ in range(2000):
        c = rng.uniform(-0.5, 1.5, 16)
        c[rng.integers(0, 6, 2)] = rng.choice(specials, 2)
        u = np.nan_to_num(c[:6], nan=0.0, posinf=0.0, neginf=0.0)
        want = np.clip(u, 0.0, 1.0)
        got = cmap.rotor_commands(c, armed=True)
        assert got.shape == (6,) and got.dtype == float
        np.testing.assert_array_equal(got, want)


# ---- the flight stack's fast path: HIL_SENSOR / HIL_GPS in, HIL_STATE_QUATERNION skipped, ------------
# ---- HIL_ACTUATOR_CONTROLS out; every value compared with pymavlink's --------------------------------
def _random_hil_sensor(rng: np.random.Generator, k: int):
    fields = hm.FIELDS_ACCEL | hm.FIELDS_GYRO
    fields |= hm.FIELDS_MAG if k % 2 else 0
    fields |= hm.FIELDS_BARO if k % 3 == 0 else (512 if k % 5 == 0 else 0)  # partial baro group: not baro
    v = rng.normal(size=13) * 10.0 ** rng.uniform(-3, 3)
    if k % 11 == 0:
        v[6:9] = 0.0  # trailing zeros inside the payload
    return mavlink.MAVLink_hil_sensor_message(
        time_usec=4000 * (k + 1),
        xacc=v[0],
        yacc=v[1],
        zacc=v[2],
        xgyro=v[3],
        ygyro=v[4],
        zgyro=v[5],
        xmag=v[6],
        ymag=v[7],
        zmag=v[8],
        abs_pressure=v[9],
        diff_pressure=v[10],
        pressure_alt=v[11],
        temperature=v[12],
        fields_updated=fields,
        id=k % 2 if k % 13 == 0 else 0,
    )


def _random_hil_gps(rng: np.random.Generator, k: int):
    return mavlink.MAVLink_hil_gps_message(
        time_usec=4000 * (k + 1),
        fix_type=int(rng.integers(0, 7)),
        lat=int(rng.integers(-900_000_000, 900_000_000)),
        lon=int(rng.integers(-1_800_000_000, 1_800_000_000)),
        alt=int(rng.integers(-10_000, 9_000_000)),
        eph=int(rng.integers(1, 65535)),
        epv=int(rng.integers(1, 65535)),
        vel=int(rng.integers(0, 65535)),
        vn=int(rng.integers(-32767, 32767)),
        ve=int(rng.integers(-32767, 32767)),
        vd=int(rng.integers(-32767, 32767)),
        cog=int(rng.integers(0, 36000)),
        satellites_visible=int(rng.integers(0, 30)),
        id=int(k % 3 == 0),
        yaw=k % 7,
    )


def test_hil_sensor_and_gps_fast_decoders_equal_pymavlink():
    rng = np.random.default_rng(5)
    msgs = []
    for k in range(1500):
        msgs.append(_random_hil_sensor(rng, k))
        if k % 3 == 0:
            msgs.append(_random_hil_gps(rng, k))
    wire = b"".join(MavCodec(1, 200).encode(m) for m in msgs)
    fast = MavCodec(2, 1, fast=(hm.HIL_SENSOR_DECODER, hm.HIL_GPS_DECODER)).decode(wire)
    ref = MavCodec(2, 1).decode(wire)
    assert len(fast) == len(ref) == len(msgs)
    for f, r in zip(fast, ref):
        if r.get_type() == "HIL_SENSOR":
            assert isinstance(f, hm.HilSensor)
            assert (f.time_us, f.fields_updated, f.sensor_id) == (r.time_usec, r.fields_updated, r.id)
            assert f.accel_frd_m_s2 == (r.xacc, r.yacc, r.zacc)
            assert f.gyro_frd_rad_s == (r.xgyro, r.ygyro, r.zgyro)
            has_mag = r.fields_updated & hm.FIELDS_MAG == hm.FIELDS_MAG
            assert f.mag_frd_gauss == ((r.xmag, r.ymag, r.zmag) if has_mag else None)
            has_baro = r.fields_updated & hm.FIELDS_BARO == hm.FIELDS_BARO
            assert f.baro == ((r.abs_pressure, r.temperature, r.pressure_alt) if has_baro else None)
        else:
            assert isinstance(f, hm.HilGps)
            assert (
                f.time_us,
                f.lat_e7,
                f.lon_e7,
                f.alt_mm,
                f.eph_cm,
                f.epv_cm,
                f.vel_cm_s,
                f.vn_cm_s,
                f.ve_cm_s,
                f.vd_cm_s,
                f.cog_cdeg,
                f.fix_type,
                f.satellites_visible,
                f.gps_id,
                f.yaw_cdeg,
            ) == (
                r.time_usec,
                r.lat,
                r.lon,
                r.alt,
                r.eph,
                r.epv,
                r.vel,
                r.vn,
                r.ve,
                r.vd,
                r.cog,
                r.fix_type,
                r.satellites_visible,
                r.id,
                r.yaw,
            )


def test_autopilot_frames_from_the_fast_path_equal_the_pymavlink_path():
    from atdm_sitl.autopilot import hil_client as hc

    rng = np.random.default_rng(6)
    codec = MavCodec(1, 200)
    for k in range(300):
        wire = codec.encode(_random_hil_sensor(rng, k)) + codec.encode(_random_hil_gps(rng, k))
        fs, fg = MavCodec(2, 1, fast=(hm.HIL_SENSOR_DECODER, hm.HIL_GPS_DECODER)).decode(wire)
        s, g = MavCodec(2, 1).decode(wire)
        a, b = hc.sensor_frame_fast(fs, hc.gps_sample_fast(fg)), hc.sensor_frame(s, hc.gps_sample(g))
        for name in ("time_us", "baro_pressure_hpa", "baro_temperature_c", "baro_pressure_alt_m"):
            assert getattr(a, name) == getattr(b, name)
        for name in ("accel_frd_m_s2", "gyro_frd_rad_s", "mag_frd_gauss"):
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None and y is None) or np.array_equal(x, y)
        for name in a.gps.__dataclass_fields__:
            assert np.array_equal(getattr(a.gps, name), getattr(b.gps, name)), name


def test_skipped_ground_truth_is_counted_not_decoded_and_a_corrupt_one_is_refused():
    rng = np.random.default_rng(7)
    tx = MavCodec(1, 200)
    truth = [hm.hil_state_quaternion(_random_truth(rng, k), Geodetic(47.4, 8.5, 488.0)) for k in range(50)]
    sensors = [_random_hil_sensor(rng, k) for k in range(50)]
    wire = b"".join(tx.encode(q) + tx.encode(s) for q, s in zip(truth, sensors))
    rx = MavCodec(2, 1, fast=(hm.HIL_SENSOR_DECODER,), skip=(hm.HIL_STATE_QUATERNION,))
    got = rx.decode(wire)
    assert [g.time_us for g in got] == [s.time_usec for s in sensors]
    assert rx.stats.by_type_in == {"HIL_STATE_QUATERNION": 50, "HIL_SENSOR": 50}
    # A corrupted ground-truth frame fails the CRC: pymavlink takes over and counts it.
    bad = bytearray(tx.encode(truth[0]))
    bad[12] ^= 0xFF
    rx = MavCodec(2, 1, fast=(hm.HIL_SENSOR_DECODER,), skip=(hm.HIL_STATE_QUATERNION,))
    got = rx.decode(bytes(bad) + tx.encode(sensors[0]))
    assert rx.stats.bad_crc == 1
    assert len(got) == 1 and got[0].get_type() == "HIL_SENSOR"  # after the fallback: pymavlink's


def test_actuator_controls_values_pack_the_same_bytes_as_the_pymavlink_message():
    from atdm_sitl.autopilot import hil_client as hc
    from atdm_sitl.autopilot.interfaces import ControlOutput

    rng = np.random.default_rng(8)
    a, b = MavCodec(1, 1), MavCodec(1, 1)
    for k in range(2000):
        motors = rng.uniform(-0.5, 1.5, 6)
        aux = rng.uniform(-1.5, 1.5, 6)
        if k % 9 == 0:
            motors[k % 6] = np.nan
            aux[k % 6] = np.inf
        control = None if k % 17 == 0 else ControlOutput(motors, aux)
        armed = k % 4 != 0
        assert a.encode_values(
            hm.HIL_ACTUATOR_CONTROLS, hc.actuator_controls_values(4000 * k + 1, control, armed)
        ) == b.encode(hc.actuator_controls_message(4000 * k + 1, control, armed))
