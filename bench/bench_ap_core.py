"""Cost of the embedded autopilot's flight core per sensor frame: estimator and controller update
times (CPU us: process time, robust to other load on the machine), in process on the real plant and
sensors during a hover. Prints figures; asserts nothing.

    .venv/bin/python bench/bench_ap_core.py [--seconds 20]

The full SITL's real-time factor is bounded by 4 ms / (plant + sensors + link + these) per tick.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from atdm_sitl.autopilot import control, estimation
from atdm_sitl.autopilot.interfaces import GpsSample, SensorFrame, Setpoint
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.plant.plant import Plant
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.vehicle.loader import load_vehicle


def _frame(f) -> SensorFrame:
    gps = None
    if f.gps is not None:
        g = f.gps
        gps = GpsSample(
            g.time_us,
            g.lat_deg,
            g.lon_deg,
            g.alt_m,
            g.velocity_ned_m_s,
            g.eph_m,
            g.epv_m,
            g.fix_type,
            g.satellites_visible,
        )
    mag = None if f.mag is None else f.mag.field_frd_gauss
    b = f.baro
    return SensorFrame(
        f.time_us,
        f.imu.accel_frd_m_s2,
        f.imu.gyro_frd_rad_s,
        mag,
        None if b is None else b.pressure_hpa,
        None if b is None else b.temperature_degc,
        None if b is None else b.pressure_altitude_m,
        gps,
    )


def run(seconds: float = 20.0) -> dict[str, float]:
    vehicle = load_vehicle()
    plant = Plant(vehicle, "atdm")
    sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(1))
    store = ParamStore((*NAVIGATION_PARAMS, *estimation.PARAMS, *control.PARAMS))
    est_ = estimation.Estimator(vehicle, store)
    ctl = control.Controller(vehicle, store)
    plant.step(4)
    t_est, t_ctl, t_plant = [], [], []
    armed = False
    target = None
    for _ in range(int((22.0 + seconds) / 0.004)):
        a = time.process_time()
        frame = _frame(sensors.sample(plant.truth()))
        b = time.process_time()
        est = est_.update(frame)
        c = time.process_time()
        if not armed and est.converged:
            armed, target = True, est.position_ned_m + np.array([0.0, 0.0, -5.0])
        motors = ctl.update(est, Setpoint(est.time_us, target), 0.004).motors if armed else np.zeros(6)
        d = time.process_time()
        plant.set_rotor_commands(motors)
        plant.step(4)
        e = time.process_time()
        t_est.append(c - b)
        if armed:
            t_ctl.append(d - c)
        t_plant.append((b - a) + (e - d))
    out = {
        "estimator_us": 1e6 * float(np.median(t_est)),
        "controller_us": 1e6 * float(np.median(t_ctl)),
        "plant_and_sensors_us": 1e6 * float(np.median(t_plant)),
    }
    out["core_real_time_factor"] = 4000.0 / (out["estimator_us"] + out["controller_us"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0, help="hover time after convergence (sim s)")
    for k, v in run(p.parse_args().seconds).items():
        print(f"{k:24s} {v:10.1f}")


if __name__ == "__main__":
    main()
