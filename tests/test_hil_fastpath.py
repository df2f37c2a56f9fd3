"""Every HIL message value class, both ways, against pymavlink as the oracle: the hand-packed
encoder's frames equal pymavlink's byte for byte, and the decoder's values of pymavlink's frames
equal pymavlink's own reading of them (in the value's units). Also: pymavlink's ``fastcrc`` CRC
equals its pure-Python one, and the codec's direct path and its pymavlink fallback (split, signed,
odd frames) give the same values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from atdm_sitl.errors import ProtocolError
from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.codec import MavCodec, OtherMessage, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sim import hil_convert
from atdm_sitl.sim.hil_frames import hil_sensor


def _clip16(v: float) -> int:
    return int(max(-32767, min(32767, round(v))))


def _decode(wire: bytes, cls) -> list:
    return MavCodec(2, 1, vocabulary=(cls,)).decode(wire)


def _pymavlink(wire: bytes) -> list:
    return MavCodec(2, 1).decode(wire)


# ---- HIL_STATE_QUATERNION ----------------------------------------------------------------------------


def _reference_hil_state_quaternion(truth: VehicleTruth, position: Geodetic):
    """The pymavlink-built HIL_STATE_QUATERNION before the hand-packed path, verbatim."""
    q = [float(v) for v in truth.quat_ned_frd]
    p, q_rate, r = (float(v) for v in truth.angular_velocity_frd_rad_s)
    vel_cm_s = [_clip16(v * 100.0) for v in truth.velocity_ned_m_s]
    acc_mg = [_clip16(a / 9.80665 * 1000.0) for a in truth.acceleration_ned_m_s2]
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


def test_hil_state_quaternion_both_ways():
    rng = np.random.default_rng(6)
    ours, ref = MavCodec(1, 200), MavCodec(1, 200)
    for k in range(1500):
        truth = _random_truth(rng, k)
        pos = Geodetic(47.0 + rng.uniform(-1, 1), 8.0 + rng.uniform(-1, 1), 400 + rng.uniform(-50, 50))
        wire = ours.encode_value(hil_convert.hil_state_quaternion(truth, pos))
        assert wire == ref.encode(_reference_hil_state_quaternion(truth, pos))
        (got,) = _decode(wire, hm.HilStateQuaternion)
        (m,) = _pymavlink(wire)
        assert isinstance(got, hm.HilStateQuaternion) and got.time_us == m.time_usec
        assert tuple(got.quat_ned_frd) == tuple(m.attitude_quaternion)
        assert tuple(got.angular_velocity_frd_rad_s) == (m.rollspeed, m.pitchspeed, m.yawspeed)
        assert (got.lat_deg, got.lon_deg, got.alt_m) == (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        assert tuple(got.velocity_ned_m_s) == (m.vx * 1e-2, m.vy * 1e-2, m.vz * 1e-2)
        assert (got.ind_airspeed_m_s, got.true_airspeed_m_s) == (m.ind_airspeed * 1e-2, m.true_airspeed * 1e-2)
        mg = 1e-3 * hp.G0_M_S2
        assert tuple(got.acceleration_ned_m_s2) == (m.xacc * mg, m.yacc * mg, m.zacc * mg)
    assert ours.stats.by_type_out == ref.stats.by_type_out == {"HIL_STATE_QUATERNION": 1500}


def test_fastcrc_frames_equal_pure_python_crc(monkeypatch):
    from pymavlink.dialects.v20 import development as dialect

    if dialect.x25crc is not getattr(dialect, "_x25crc_fast", None):
        pytest.skip("fastcrc is not installed: pymavlink uses its pure-Python CRC")
    rng = np.random.default_rng(4)
    msgs = [_reference_hil_state_quaternion(_random_truth(rng, k), Geodetic(47.4, 8.5, 488.0)) for k in range(200)]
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


# ---- HIL_SENSOR --------------------------------------------------------------------------------------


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


def _reference_hil_sensor(frame, sensor_id: int):
    """The pymavlink-built HIL_SENSOR before the hand-packed path (keywords: the constructor is
    positional and ``temperature`` precedes ``fields_updated``)."""
    fields = 0b111111
    mag = baro = None
    if frame.mag is not None:
        fields |= 0b111000000
        mag = frame.mag.field_frd_gauss
    if frame.baro is not None:
        fields |= 512 | 2048 | 4096
        baro = frame.baro
    a, g = frame.imu.accel_frd_m_s2, frame.imu.gyro_frd_rad_s
    values = [*map(float, a), *map(float, g)]
    values += [0.0] * 3 if mag is None else [float(b) for b in mag]
    values += [0.0] * 4 if baro is None else [baro.pressure_hpa, 0.0, baro.pressure_altitude_m, baro.temperature_degc]
    return hil_sensor(frame.time_us, fields, values, sensor_id)


def test_hil_sensor_hand_packed_frames_equal_pymavlink():
    rng = np.random.default_rng(5)
    ours, ref = MavCodec(1, 200), MavCodec(1, 200)
    for k in range(600):  # > 256: sequence numbers wrap the same way
        frame = _random_sensor_frame(rng, k)
        sensor_id = k % 3 if k % 50 == 0 else 0  # id 0 is a trailing zero: MAVLink 2 cuts it
        wire = ours.encode_value(hil_convert.hil_sensor(frame, sensor_id))
        assert wire == ref.encode(_reference_hil_sensor(frame, sensor_id))
    assert ours.stats.by_type_out == ref.stats.by_type_out == {"HIL_SENSOR": 600}


def _random_hil_sensor(rng: np.random.Generator, k: int):
    fields = hp.FIELDS_ACCEL | hp.FIELDS_GYRO
    fields |= hp.FIELDS_MAG if k % 2 else 0
    fields |= hp.FIELDS_BARO if k % 3 == 0 else (512 if k % 5 == 0 else 0)  # partial baro group: not baro
    v = rng.normal(size=13) * 10.0 ** rng.uniform(-3, 3)
    if k % 11 == 0:
        v[6:9] = 0.0  # trailing zeros inside the payload
    return hil_sensor(4000 * (k + 1), fields, v, k % 2 if k % 13 == 0 else 0)


def _assert_sensor_equals(f, r) -> None:
    """A decoded HilSensor ``f`` holds what pymavlink read from the same frame ``r``."""
    assert isinstance(f, hm.HilSensor) and f.gps is None
    assert (f.time_us, f.sensor_id) == (r.time_usec, r.id)
    assert f.accel_frd_m_s2.tolist() == [r.xacc, r.yacc, r.zacc]
    assert f.gyro_frd_rad_s.tolist() == [r.xgyro, r.ygyro, r.zgyro]
    has_mag = r.fields_updated & hp.FIELDS_MAG == hp.FIELDS_MAG
    assert (None if f.mag_frd_gauss is None else f.mag_frd_gauss.tolist()) == (
        [r.xmag, r.ymag, r.zmag] if has_mag else None
    )
    has_baro = r.fields_updated & hp.FIELDS_BARO == hp.FIELDS_BARO
    assert (f.baro_pressure_hpa, f.baro_temperature_c, f.baro_pressure_alt_m) == (
        (r.abs_pressure, r.temperature, r.pressure_alt) if has_baro else (None, None, None)
    )


# ---- HIL_GPS -----------------------------------------------------------------------------------------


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
        vn=_clip16(vn * 100.0),
        ve=_clip16(ve * 100.0),
        vd=_clip16(vd * 100.0),
        cog=cog_cdeg,
        satellites_visible=int(sample.satellites_visible),
        id=gps_id,
        yaw=0,
    )


def test_hil_gps_hand_packed_frames_equal_pymavlink():
    from atdm_sitl.sensors.gps import GpsSample

    rng = np.random.default_rng(8)
    ours, ref = MavCodec(1, 200), MavCodec(1, 200)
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
        assert ours.encode_value(hil_convert.hil_gps(g, gps_id)) == ref.encode(_reference_hil_gps(g, gps_id))
    assert ours.stats.by_type_out == ref.stats.by_type_out == {"HIL_GPS": 600}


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


def _assert_gps_equals(f, r) -> None:
    """A decoded HilGps ``f`` holds what pymavlink read from the same frame ``r``, in SI units."""
    assert isinstance(f, hm.HilGps)
    assert (f.time_us, f.fix_type, f.satellites_visible, f.gps_id) == (
        r.time_usec,
        r.fix_type,
        r.satellites_visible,
        r.id,
    )
    assert (f.lat_deg, f.lon_deg, f.alt_msl_m) == (r.lat * 1e-7, r.lon * 1e-7, r.alt * 1e-3)
    assert (f.eph_m, f.epv_m) == (r.eph * 1e-2, r.epv * 1e-2)
    assert f.velocity_ned_m_s.dtype == float
    assert f.velocity_ned_m_s.tolist() == [r.vn * 1e-2, r.ve * 1e-2, r.vd * 1e-2]


def test_hil_sensor_and_gps_decoders_equal_pymavlink():
    rng = np.random.default_rng(5)
    msgs = []
    for k in range(1500):
        msgs.append(_random_hil_sensor(rng, k))
        if k % 3 == 0:
            msgs.append(_random_hil_gps(rng, k))
    wire = b"".join(MavCodec(1, 200).encode(m) for m in msgs)
    ours = MavCodec(2, 1, vocabulary=(hm.HilSensor, hm.HilGps)).decode(wire)
    ref = _pymavlink(wire)
    assert len(ours) == len(ref) == len(msgs)
    for f, r in zip(ours, ref):
        if r.get_type() == "HIL_SENSOR":
            _assert_sensor_equals(f, r)
        else:
            _assert_gps_equals(f, r)


# ---- HIL_ACTUATOR_CONTROLS ---------------------------------------------------------------------------


def _random_controls(rng: np.random.Generator, k: int) -> list[float]:
    c = rng.uniform(-1, 1, 16)
    if k % 4 == 0:
        c[6:] = 0.0  # idle aux outputs and mode 0 make a long run of trailing zeros (cut on the wire)
    if k % 9 == 0:
        c[7] = float("nan")
    return c.tolist()


def test_actuator_controls_both_ways():
    rng = np.random.default_rng(7)
    ours, ref = MavCodec(1, 1), MavCodec(1, 1)
    rx = MavCodec(2, 200, vocabulary=(hm.ActuatorControls,))
    for k in range(400):
        controls, mode, flags = _random_controls(rng, k), (129, 0, 1)[k % 3], k % 2
        msg = mavlink.MAVLink_hil_actuator_controls_message(k + 1, controls, mode, flags)
        wire = ref.encode(msg)
        sent = controls if k % 2 else np.array(controls)  # any sequence of 16 floats
        assert ours.encode_value(hm.ActuatorControls(k + 1, sent, mode, flags)) == wire
        (got,) = rx.decode(wire)
        (r,) = _pymavlink(wire)
        assert isinstance(got, hm.ActuatorControls)
        assert (got.time_us, got.mode, got.flags) == (r.time_usec, r.mode, r.flags)
        assert (got.armed, got.lockstep) == (r.mode & 128 != 0, r.flags & 1 != 0)
        assert isinstance(got.controls, np.ndarray) and got.controls.dtype == float
        np.testing.assert_array_equal(got.controls, r.controls)  # NaN == NaN here; bitwise float32
    assert rx.stats.by_type_in == {"HIL_ACTUATOR_CONTROLS": 400}


# ---- HEARTBEAT, COMMAND_LONG, COMMAND_ACK ------------------------------------------------------------


def test_handshake_and_command_messages_both_ways():
    rng = np.random.default_rng(11)
    ours, ref = MavCodec(3, 1), MavCodec(3, 1)
    rx = MavCodec(2, 200, vocabulary=hm.HIL_VOCABULARY)
    for k in range(300):
        hb = hm.Heartbeat(*(int(v) for v in rng.integers(0, 256, 3)), int(rng.integers(0, 2**32)), k % 9, 3)
        params = [float(np.float32(v)) for v in rng.normal(size=7) * 1e4]
        if k % 5 == 0:
            params[4:] = [0.0, 0.0, 0.0]
        cmd = hm.CommandLong(k % 3, k % 2, int(rng.integers(0, 65536)), k % 4, *params)
        ack = hm.CommandAck(int(rng.integers(0, 65536)), k % 10, k % 101, int(rng.integers(-(2**31), 2**31)), 3, 1)
        refs = (
            mavlink.MAVLink_heartbeat_message(
                hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status, hb.mavlink_version
            ),
            mavlink.MAVLink_command_long_message(
                cmd.target_system, cmd.target_component, cmd.command, cmd.confirmation, *params
            ),
            mavlink.MAVLink_command_ack_message(
                ack.command, ack.result, ack.progress, ack.result_param2, ack.target_system, ack.target_component
            ),
        )
        for value, msg in zip((hb, cmd, ack), refs):
            wire = ours.encode_value(value)
            assert wire == ref.encode(msg)
            (got,) = rx.decode(wire)
            (r,) = _pymavlink(wire)
            assert type(got) is type(value)
            for name in r.fieldnames:
                assert getattr(got, name) == getattr(r, name), name
            if isinstance(got, hm.CommandLong):
                assert (got.source_system, got.source_component) == (r.get_srcSystem(), r.get_srcComponent()) == (3, 1)


# ---- DEBUG_FLOAT_ARRAY (the simulator's arm telemetry) ------------------------------------------------


def test_debug_float_array_both_ways():
    """Any length up to 58 floats, NaN-padded on the wire: the frames equal pymavlink's (its array
    padded the same way), and the decoder gives pymavlink's values, all 58 of them."""
    rng = np.random.default_rng(13)
    ours, ref = MavCodec(1, 200), MavCodec(1, 200)
    rx = MavCodec(2, 1, vocabulary=(hm.DebugFloatArray,))
    for k in range(200):
        n = int(rng.integers(0, hp.FLOAT_ARRAY_LEN + 1))
        data = [float(np.float32(v)) for v in rng.normal(size=n) * 100.0]
        name, array_id = ((hp.ARM_ARRAY_NAME, hp.ARM_ARRAY_ID), (hp.DRIVES_ARRAY_NAME, hp.DRIVES_ARRAY_ID))[k % 2]
        padded = data + [math.nan] * (hp.FLOAT_ARRAY_LEN - n)
        msg = mavlink.MAVLink_debug_float_array_message(k + 1, name.encode(), array_id, padded)
        wire = ours.encode_value(hm.DebugFloatArray(k + 1, array_id, name, data))
        assert wire == ref.encode(msg)
        (got,) = rx.decode(wire)
        (r,) = _pymavlink(wire)
        assert isinstance(got, hm.DebugFloatArray)
        assert (got.time_us, got.array_id, got.name) == (r.time_usec, r.array_id, r.name) == (k + 1, array_id, name)
        np.testing.assert_array_equal(got.data, r.data)
        np.testing.assert_array_equal(got.data, padded)
    with pytest.raises(ProtocolError, match="58 floats"):
        hm.DebugFloatArray(1, 1, "ARM", [0.0] * 59).pack_payload()


# ---- the codec: direct path, pymavlink fallback, skipped ids -----------------------------------------


def test_the_fallback_path_gives_the_direct_paths_values():
    """Frames pymavlink parses (split across reads, signed-looking flags, MAVLink 1) reach the same
    decoder: the values equal those of whole frames read directly."""
    rng = np.random.default_rng(6)
    tx = MavCodec(1, 200)
    msgs = []
    for k in range(200):
        msgs += [_random_hil_sensor(rng, k), _random_hil_gps(rng, k)]
    wire = b"".join(tx.encode(m) for m in msgs)
    vocabulary = (hm.HilSensor, hm.HilGps)
    whole = MavCodec(2, 1, vocabulary=vocabulary).decode(wire)
    split = MavCodec(2, 1, vocabulary=vocabulary)
    pieces = [v for i in range(0, len(wire), 7) for v in split.decode(wire[i : i + 7])]
    ref = _pymavlink(wire)
    assert len(whole) == len(pieces) == len(ref) == 400
    for a, b, r in zip(whole, pieces, ref):
        check = _assert_sensor_equals if r.get_type() == "HIL_SENSOR" else _assert_gps_equals
        check(a, r)
        check(b, r)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)  # MAVLink 1: no extensions (id 0)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    first = msgs[0]
    first.id = 0
    frame_v1 = bytes(first.pack(v1, force_mavlink1=True))
    assert frame_v1[0] == 0xFE
    (got,) = MavCodec(2, 1, vocabulary=vocabulary).decode(frame_v1)
    _assert_sensor_equals(got, _pymavlink(frame_v1)[0])


def test_the_decoder_in_a_hostile_stream_matches_pymavlink():
    """Vocabulary frames mixed with other messages, garbage, corrupt CRCs, signed-looking flags and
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
            odd[2] = 0x02  # an incompat flag we do not know: pymavlink's decision, not the direct path's
            parts.append(bytes(odd))
        else:
            parts.append(tx.encode(mavlink.MAVLink_hil_actuator_controls_message(k, _random_controls(rng, k), 129, 1)))
    stream = b"".join(parts)

    def ours_summary(msgs):
        assert all(isinstance(m, hm.ActuatorControls | OtherMessage) for m in msgs)
        return [
            ("HIL_ACTUATOR_CONTROLS", m.time_us) if isinstance(m, hm.ActuatorControls) else (m.name, None) for m in msgs
        ]

    def ref_summary(msgs):
        return [(m.get_type(), getattr(m, "time_usec", None)) for m in msgs]

    for chunk in (None, len(stream), 1, 7, 81, 93):  # None: one message per read, as a socket delivers
        chunks = parts if chunk is None else [stream[i : i + chunk] for i in range(0, len(stream), chunk)]
        ours, ref = MavCodec(2, 200, vocabulary=(hm.ActuatorControls,)), MavCodec(2, 200)
        got, want = [], []
        for piece in chunks:
            got += ours.decode(piece)
            want += ref.decode(piece)
        assert ours_summary(got) == ref_summary(want)
        assert (ours.stats.messages_in, ours.stats.bad_crc, ours.stats.bad_bytes, ours.stats.by_type_in) == (
            ref.stats.messages_in,
            ref.stats.bad_crc,
            ref.stats.bad_bytes,
            ref.stats.by_type_in,
        )
    assert sum(1 for name, _ in ours_summary(got) if name == "HIL_ACTUATOR_CONTROLS") >= 100


def test_skipped_ground_truth_is_counted_not_decoded_and_a_corrupt_one_is_refused():
    rng = np.random.default_rng(7)
    tx = MavCodec(1, 200)
    truth = [_reference_hil_state_quaternion(_random_truth(rng, k), Geodetic(47.4, 8.5, 488.0)) for k in range(50)]
    sensors = [_random_hil_sensor(rng, k) for k in range(50)]
    wire = b"".join(tx.encode(q) + tx.encode(s) for q, s in zip(truth, sensors))
    rx = MavCodec(2, 1, vocabulary=(hm.HilSensor,), skip=(hm.HilStateQuaternion,))
    got = rx.decode(wire)
    assert [g.time_us for g in got] == [s.time_usec for s in sensors]
    assert rx.stats.by_type_in == {"HIL_STATE_QUATERNION": 50, "HIL_SENSOR": 50}
    # A corrupted ground-truth frame fails the CRC: pymavlink takes over, counts it, and its parse of
    # the next frame comes out as the same value class.
    bad = bytearray(tx.encode(truth[0]))
    bad[12] ^= 0xFF
    rx = MavCodec(2, 1, vocabulary=(hm.HilSensor,), skip=(hm.HilStateQuaternion,))
    got = rx.decode(bytes(bad) + tx.encode(sensors[0]))
    assert rx.stats.bad_crc == 1
    assert len(got) == 1 and isinstance(got[0], hm.HilSensor) and got[0].time_us == sensors[0].time_usec
    # Split frames of a skipped id (pymavlink's path) are dropped too.
    rx = MavCodec(2, 1, vocabulary=(hm.HilSensor,), skip=(hm.HilStateQuaternion,))
    frames = tx.encode(truth[1]) + tx.encode(sensors[1])
    got = rx.decode(frames[:5]) + rx.decode(frames[5:])
    assert [type(g) for g in got] == [hm.HilSensor]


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
