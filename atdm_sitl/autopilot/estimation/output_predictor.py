"""IMU down-sampling for the filter and the output predictor that serves the controllers at IMU rate
(PX4 EKF2 ``ImuDownSampler`` and ``OutputPredictor``).

:class:`ImuDownSampler`: sums the IMU samples into one delta angle and one delta velocity per filter
interval. The interval holds ``round(EKF2_PREDICT_US / imu_dt)`` samples (PX4 computes the count in
float32, where 10 ms / 4 ms comes out just under 2.5: two samples, an 8 ms = 125 Hz filter at a
250 Hz IMU), closed early only if the time exceeds the target. The accumulated delta velocity is kept
in the body frame of the LATEST sample: before adding a sample, the sum is rotated by that sample's
delta angle (first order: v - da x v; PX4 rotates by the exact quaternion, the difference is
O(|da|^3) for the 2-3 samples of an interval). The delta angle sum gets the first-order coning term
0.5 A x da.

:class:`OutputPredictor`: integrates every IMU sample with the filter's latest bias estimates
(strapdown: q (x) Exp(w dt), v += (R f + g) dt, trapezoidal position), and after each filter update
pulls its state toward the filter's (PX4 ``OutputPredictor::correctOutputStates`` with the filter at
the current time, i.e. no fusion-horizon delay): the attitude through a delta-angle correction of half
the error per IMU sample (PX4's gain 0.5 dt_imu / delay with delay = dt_imu), velocity and position
through PX4's PD-like feedback with time constants EKF2_TAU_VEL / EKF2_TAU_POS. So the controllers see
smooth states at 250 Hz, and fusion steps (10 Hz GPS) reach them filtered over ~0.25 s, as in PX4.

Both keep their state in one float64 array and run their per-sample arithmetic compiled
(:func:`.kernel.output_update`, :func:`.kernel.downsample_add`, :func:`.kernel.output_correct`): they
run every 4 ms frame, where scalar Python was a noticeable part of the autopilot's tick
(bench/bench_ap_core.py).
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.autopilot.estimation import kernel as kn


class ImuDownSampler:
    """See the module docstring."""

    def __init__(self, target_dt_s: float, nominal_imu_dt_s: float) -> None:
        self.target_dt_s = float(target_dt_s)
        self._d = np.zeros(kn.D_SIZE)
        # Compile (or load from numba's cache) now, on scratch state, not at the first aligned frame,
        # where it would stall the lockstep for up to seconds.
        self._d[kn.D_AVG_DT] = nominal_imu_dt_s
        kn.downsample_add(self._d, np.zeros(3), np.zeros(3), nominal_imu_dt_s, self.target_dt_s)
        self._d[:] = 0.0
        self._d[kn.D_AVG_DT] = nominal_imu_dt_s
        self.reset()

    def reset(self) -> None:
        """Start a new interval (the average sample interval is kept)."""
        self._d[: kn.D_AVG_DT] = 0.0

    @property
    def required_samples(self) -> int:
        return max(1, int(round(self.target_dt_s / float(self._d[kn.D_AVG_DT]))))

    def add(self, gyro, accel, dt_s: float) -> tuple | None:
        """Add one sample (rate rad/s, specific force m/s^2, FRD, as 3-sequences or float arrays;
        interval dt_s). Returns (delta_angle, delta_velocity, dt) when the filter interval is
        complete, else None."""
        if not kn.downsample_add(self._d, _vec3(gyro), _vec3(accel), float(dt_s), self.target_dt_s):
            return None
        d = self._d.tolist()
        out = (tuple(d[kn.D_ANGLE : kn.D_ANGLE + 3]), tuple(d[kn.D_VEL : kn.D_VEL + 3]), d[kn.D_DT])
        self.reset()
        return out


class OutputPredictor:
    """See the module docstring. ``gravity_m_s2`` points down (+z NED). ``state`` holds position,
    velocity, attitude, bias-corrected rate and kinematic acceleration (layout ``kernel.X_*``); the
    named properties return them as Python floats."""

    def __init__(self, gravity_m_s2: float, tau_vel_s: float, tau_pos_s: float) -> None:
        self.gravity_m_s2 = float(gravity_m_s2)
        self.tau_vel_s = float(tau_vel_s)
        self.tau_pos_s = float(tau_pos_s)
        self.state = np.zeros(kn.X_SIZE)
        self.reset((1.0, 0.0, 0.0, 0.0), [0.0] * 3, [0.0] * 3)
        # Compile (or load from the cache) now, as ImuDownSampler does; then start over.
        self.update(np.zeros(3), np.zeros(3), 0.004, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.correct((1.0, 0.0, 0.0, 0.0), [0.0] * 3, [0.0] * 3, 0.008)
        self.reset((1.0, 0.0, 0.0, 0.0), [0.0] * 3, [0.0] * 3)

    def reset(self, quat: tuple, vel: list, pos: list) -> None:
        """Take the filter's state as it is (after alignment and after state resets)."""
        x = self.state
        x[:] = 0.0
        x[kn.X_QUAT : kn.X_QUAT + 4] = quat
        x[kn.X_VEL : kn.X_VEL + 3] = vel
        x[kn.X_POS : kn.X_POS + 3] = pos

    @property
    def pos(self) -> list:
        return self.state[kn.X_POS : kn.X_POS + 3].tolist()

    @property
    def vel(self) -> list:
        return self.state[kn.X_VEL : kn.X_VEL + 3].tolist()

    @property
    def quat(self) -> tuple:
        return tuple(self.state[kn.X_QUAT : kn.X_QUAT + 4].tolist())

    @property
    def rate(self) -> tuple:
        return tuple(self.state[kn.X_RATE : kn.X_RATE + 3].tolist())

    @rate.setter
    def rate(self, value) -> None:
        self.state[kn.X_RATE : kn.X_RATE + 3] = value

    @property
    def accel_ned(self) -> tuple:
        return tuple(self.state[kn.X_ACCEL : kn.X_ACCEL + 3].tolist())

    def shift_position(self, dn: float, de: float, dd: float) -> None:
        """Apply a filter position reset to the output too (PX4 resets both together)."""
        x = self.state
        p = x[kn.X_POS : kn.X_POS + 3].tolist()
        x[kn.X_POS : kn.X_POS + 3] = (p[0] + dn, p[1] + de, p[2] + dd)

    def update(self, gyro, accel, dt_s: float, gyro_bias, accel_bias) -> None:
        """Integrate one IMU sample (bias-corrected with the filter's latest estimates)."""
        bg0, bg1, bg2 = gyro_bias
        ba0, ba1, ba2 = accel_bias
        kn.output_update(
            self.state, _vec3(gyro), _vec3(accel), float(dt_s), bg0, bg1, bg2, ba0, ba1, ba2, self.gravity_m_s2
        )

    def correct(self, quat: tuple, vel: list, pos: list, filter_dt_s: float) -> None:
        """Pull the output toward the filter state of the same instant (after a filter update)."""
        q0, q1, q2, q3 = quat
        v0, v1, v2 = vel
        p0, p1, p2 = pos
        kn.output_correct(
            self.state, q0, q1, q2, q3, v0, v1, v2, p0, p1, p2, float(filter_dt_s), self.tau_vel_s, self.tau_pos_s
        )

    def attitude_error_rad(self, quat: tuple) -> float:
        """Angle between the output attitude and ``quat`` (for tests)."""
        w = abs(sum(a * b for a, b in zip(self.quat, quat)))
        return 2.0 * math.acos(min(1.0, w))


def _vec3(v) -> np.ndarray:
    """A float64 array of a 3-vector (no copy if it is one already)."""
    return v if type(v) is np.ndarray and v.dtype == np.float64 else np.asarray(v, dtype=np.float64)
