"""The autopilot's HIL codec cost per sensor tick, pymavlink path vs the hand-packed fast path, in
one run (CPU us, process time). Prints figures and the ratio; asserts nothing.

One tick's traffic as the plant sends it in a hover: one HIL_SENSOR (mag every 2nd, baro every 5th
tick as the sensor rates give), one HIL_GPS every 25th, and ~0.8 HIL_STATE_QUATERNION (the ground
truth PX4 asks for at 200 Hz, here every tick but every 5th). The autopilot decodes them into
SensorFrames and packs one HIL_ACTUATOR_CONTROLS:

- "pymavlink": ``MavCodec.decode`` without a vocabulary (every frame through pymavlink), the values
  built from pymavlink's messages, the reply packed by pymavlink (the autopilot before the
  hand-packed path);
- "fast": the HIL client's codec (HIL_SENSOR / HIL_GPS hand-unpacked into their value classes,
  HIL_STATE_QUATERNION dropped by id after its CRC) + ``actuator_controls`` + ``encode_value``.

The two alternate in chunks of 500 ticks on the same thread; the median of the per-chunk ratios is
quoted (load on this shared machine changes between seconds).

    .venv/bin/python bench/bench_ap_hil_codec.py [--chunks 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from atdm_sitl.autopilot import hil_client as hc
from atdm_sitl.autopilot.interfaces import ControlOutput
from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sim.hil_convert import hil_state_quaternion
from atdm_sitl.sim.hil_frames import hil_gps, hil_sensor

CHUNK = 500


def _wire(n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    tx = MavCodec(1, 200)
    out = []
    for k in range(n):
        t = 4000 * (k + 1)
        fields = hp.FIELDS_ACCEL | hp.FIELDS_GYRO | (hp.FIELDS_MAG if k % 2 == 0 else 0)
        fields |= hp.FIELDS_BARO if k % 5 == 0 else 0
        v = rng.normal(size=13)
        values = (v[0], v[1], -9.8 + v[2], *v[3:9], 955.0, 0.0, 488.0, 11.8)
        data = tx.encode(hil_sensor(t, fields, values))
        if k % 25 == 0:
            data += tx.encode(hil_gps(t))
        if k % 5:
            q = rng.normal(size=4)
            truth = VehicleTruth(
                time_us=t,
                position_ned_m=rng.normal(size=3),
                velocity_ned_m_s=rng.normal(size=3),
                acceleration_ned_m_s2=rng.normal(size=3),
                quat_ned_frd=q / np.linalg.norm(q),
                angular_velocity_frd_rad_s=rng.normal(size=3),
                specific_force_frd_m_s2=rng.normal(size=3),
                on_ground=False,
            )
            data += tx.encode_value(hil_state_quaternion(truth, Geodetic(47.4, 8.5, 490.0)))
        out.append(data)
    return out


def _pymavlink_tick(codec: MavCodec, data: bytes, control: ControlOutput) -> int:
    gps = None
    n = 0
    for m in codec.decode(data):
        name = m.get_type()
        if name == "HIL_GPS":
            gps = hm.HilGps(
                int(m.time_usec),
                m.lat * 1e-7,
                m.lon * 1e-7,
                m.alt * 1e-3,
                np.array([m.vn, m.ve, m.vd], dtype=float) * 1e-2,
                m.eph * 1e-2,
                m.epv * 1e-2,
                int(m.fix_type),
                int(m.satellites_visible),
            )
        elif name == "HIL_SENSOR":
            f = int(m.fields_updated)
            baro = f & hp.FIELDS_BARO == hp.FIELDS_BARO
            frame = hm.HilSensor(
                int(m.time_usec),
                np.array([m.xacc, m.yacc, m.zacc], dtype=float),
                np.array([m.xgyro, m.ygyro, m.zgyro], dtype=float),
                np.array([m.xmag, m.ymag, m.zmag], dtype=float) if f & hp.FIELDS_MAG == hp.FIELDS_MAG else None,
                float(m.abs_pressure) if baro else None,
                float(m.temperature) if baro else None,
                float(m.pressure_alt) if baro else None,
                gps,
            )
            gps = None
            reply = hc.actuator_controls(frame.time_us, control, True)
            n += len(
                codec.encode(
                    mavlink.MAVLink_hil_actuator_controls_message(
                        time_usec=reply.time_us, controls=list(reply.controls), mode=reply.mode, flags=reply.flags
                    )
                )
            )
    return n


def _fast_tick(codec: MavCodec, data: bytes, control: ControlOutput) -> int:
    gps = None
    n = 0
    for m in codec.decode(data):
        match m:
            case hm.HilGps():
                gps = m
            case hm.HilSensor():
                m.gps, gps = gps, None
                n += len(codec.encode_value(hc.actuator_controls(m.time_us, control, True)))
    return n


def run(chunks: int = 20) -> dict[str, float]:
    wire = _wire(CHUNK)
    control = ControlOutput(np.full(6, 0.55), np.zeros(6))
    slow_us, fast_us, ratios = [], [], []
    for _ in range(chunks):
        slow_codec, fast_codec = MavCodec(1, 1), hc._codec(1, 1)
        a = time.process_time()
        bytes_slow = sum(_pymavlink_tick(slow_codec, d, control) for d in wire)
        b = time.process_time()
        bytes_fast = sum(_fast_tick(fast_codec, d, control) for d in wire)
        c = time.process_time()
        assert bytes_slow == bytes_fast  # the same replies went out
        slow_us.append((b - a) / CHUNK * 1e6)
        fast_us.append((c - b) / CHUNK * 1e6)
        ratios.append(slow_us[-1] / max(fast_us[-1], 1e-9))
    return {
        "pymavlink_us_per_tick": statistics.median(slow_us),
        "fast_us_per_tick": statistics.median(fast_us),
        "ratio_median": statistics.median(ratios),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=20)
    r = run(parser.parse_args().chunks)
    print(
        f"autopilot HIL codec per tick (CPU, median of chunks): pymavlink {r['pymavlink_us_per_tick']:.1f} us, "
        f"fast path {r['fast_us_per_tick']:.1f} us, ratio {r['ratio_median']:.1f}x"
    )


if __name__ == "__main__":
    main()
