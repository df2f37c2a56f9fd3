"""Whether the vehicle may arm: the pre-arm checks the commander runs and reports.

Behaviour follows PX4's commander where MAVSDK can observe it (``src/modules/commander``):

- Arming needs a converged estimator (local + global position, attitude), a home position, the
  vehicle upright and at rest; otherwise the command is refused with the reason.
- Upright: |roll| <= FD_FAIL_R and |pitch| <= FD_FAIL_P (estimated Euler angles; PX4's failure
  detector flag, which PX4 turns into "Preflight Fail: Attitude failure (roll)"). A vehicle that
  fell on its side cannot take off; spinning up its rotors would only throw it across the ground.
- At rest (:mod:`.land_detector`): estimated |v_z| < LNDMC_Z_VEL_MAX, |v_xy| < LNDMC_XY_VEL_MAX
  and body rate < LNDMC_ROT_MAX, held for LNDMC_TRIG_TIME / 3 (PX4's land detector's ground-contact criteria and
  hysteresis; any hold longer than a ballistic apex, 2 LNDMC_Z_VEL_MAX / g = 51 ms, rules out a
  bounce).
  PX4 has no such arming check (a disarmed PX4 counts as landed); ours exists because a flight stack
  restarted while its vehicle is still falling or bouncing would otherwise arm in mid-air.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.autopilot import navigator as nv
from atdm_sitl.autopilot.interfaces import EstimatorOutput, ParamReader


def arming_check(
    est: EstimatorOutput | None, home: nv.HomePosition | None, at_rest_since_us: int | None, params: ParamReader
) -> tuple[bool, str]:
    """(ready, the first unmet condition) for the latest estimate; see the module docstring."""
    if est is None:
        return False, "no sensor data yet"
    if not est.converged:
        return False, est.reason or "estimator not converged"
    h = est.health
    for ok, what in (
        (h.gyro_ok, "gyro"),
        (h.accel_ok, "accelerometer"),
        (h.mag_ok, "magnetometer"),
        (h.attitude_ok, "attitude estimate"),
        (h.local_position_ok, "local position"),
        (h.global_position_ok, "global position"),
    ):
        if not ok:
            return False, f"{what} not ok"
    if home is None:
        return False, "no home position"
    roll_deg, pitch_deg = (math.degrees(a) for a in roll_pitch_rad(est.quat_ned_frd))
    for angle, name, axis in ((roll_deg, "FD_FAIL_R", "roll"), (pitch_deg, "FD_FAIL_P", "pitch")):
        limit = params.get(name)
        if limit > 0 and not abs(angle) <= limit:  # NaN counts as tilted
            return False, f"vehicle tilted, {axis} {angle:.0f} deg > {limit:.0f}"
    if at_rest_since_us is None or (est.time_us - at_rest_since_us) * 1e-6 < params.get("LNDMC_TRIG_TIME") / 3:
        return False, "vehicle not at rest"
    return True, ""


def roll_pitch_rad(quat_ned_frd: np.ndarray) -> tuple[float, float]:
    """Euler roll and pitch (ZYX, as PX4's matrix::Eulerf) of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(c) for c in quat_ned_frd)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return roll, pitch
