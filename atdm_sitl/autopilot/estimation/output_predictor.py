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
"""

from __future__ import annotations

import math

from atdm_sitl.autopilot.estimation.ekf import quat_exp, quat_multiply, quat_normalise, quat_to_rows


class ImuDownSampler:
    """See the module docstring."""

    def __init__(self, target_dt_s: float, nominal_imu_dt_s: float) -> None:
        self.target_dt_s = target_dt_s
        self._avg_dt_s = nominal_imu_dt_s
        self.reset()

    def reset(self) -> None:
        self._a = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._dt = 0.0
        self._n = 0

    @property
    def required_samples(self) -> int:
        return max(1, int(round(self.target_dt_s / self._avg_dt_s)))

    def add(self, gyro: tuple, accel: tuple, dt_s: float) -> tuple | None:
        """Add one sample (rate rad/s, specific force m/s^2, FRD; interval dt_s). Returns
        (delta_angle, delta_velocity, dt) when the filter interval is complete, else None."""
        self._avg_dt_s = 0.9 * self._avg_dt_s + 0.1 * dt_s
        dax, day, daz = gyro[0] * dt_s, gyro[1] * dt_s, gyro[2] * dt_s
        ax, ay, az = self._a
        vx, vy, vz = self._v
        # Rotate the accumulated velocity into this sample's frame (v - da x v), then add the sample.
        self._v = [vx - (day * vz - daz * vy) + accel[0] * dt_s,
                   vy - (daz * vx - dax * vz) + accel[1] * dt_s,
                   vz - (dax * vy - day * vx) + accel[2] * dt_s]
        self._a = [ax + dax + 0.5 * (ay * daz - az * day),
                   ay + day + 0.5 * (az * dax - ax * daz),
                   az + daz + 0.5 * (ax * day - ay * dax)]
        self._dt += dt_s
        self._n += 1
        if (self._n >= self.required_samples and self._dt > 0.5 * self.target_dt_s) or self._dt > self.target_dt_s:
            out = (tuple(self._a), tuple(self._v), self._dt)
            self.reset()
            return out
        return None


class OutputPredictor:
    """See the module docstring. ``gravity_m_s2`` points down (+z NED)."""

    def __init__(self, gravity_m_s2: float, tau_vel_s: float, tau_pos_s: float) -> None:
        self.gravity_m_s2 = gravity_m_s2
        self.tau_vel_s = tau_vel_s
        self.tau_pos_s = tau_pos_s
        self.reset((1.0, 0.0, 0.0, 0.0), [0.0] * 3, [0.0] * 3)

    def reset(self, quat: tuple, vel: list, pos: list) -> None:
        """Take the filter's state as it is (after alignment and after state resets)."""
        self.quat = tuple(quat)
        self.vel = list(vel)
        self.pos = list(pos)
        self.rate = (0.0, 0.0, 0.0)
        self.accel_ned = (0.0, 0.0, 0.0)
        self._att_corr = (0.0, 0.0, 0.0)
        self._vel_integ = [0.0, 0.0, 0.0]
        self._pos_integ = [0.0, 0.0, 0.0]

    def shift_position(self, dn: float, de: float, dd: float) -> None:
        """Apply a filter position reset to the output too (PX4 resets both together)."""
        p = self.pos
        self.pos = [p[0] + dn, p[1] + de, p[2] + dd]

    def update(self, gyro: tuple, accel: tuple, dt_s: float, gyro_bias: list, accel_bias: list) -> None:
        """Integrate one IMU sample (bias-corrected with the filter's latest estimates)."""
        wx, wy, wz = gyro[0] - gyro_bias[0], gyro[1] - gyro_bias[1], gyro[2] - gyro_bias[2]
        cx, cy, cz = self._att_corr
        q = quat_normalise(quat_multiply(self.quat, quat_exp(wx * dt_s + cx, wy * dt_s + cy, wz * dt_s + cz)))
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_rows(q)
        fx, fy, fz = accel[0] - accel_bias[0], accel[1] - accel_bias[1], accel[2] - accel_bias[2]
        an = r00 * fx + r01 * fy + r02 * fz
        ae = r10 * fx + r11 * fy + r12 * fz
        ad = r20 * fx + r21 * fy + r22 * fz + self.gravity_m_s2
        v0 = self.vel
        v1 = [v0[0] + an * dt_s, v0[1] + ae * dt_s, v0[2] + ad * dt_s]
        h = 0.5 * dt_s
        p = self.pos
        self.pos = [p[0] + (v0[0] + v1[0]) * h, p[1] + (v0[1] + v1[1]) * h, p[2] + (v0[2] + v1[2]) * h]
        self.vel = v1
        self.quat = q
        self.rate = (wx, wy, wz)
        self.accel_ned = (an, ae, ad)

    def correct(self, quat: tuple, vel: list, pos: list, filter_dt_s: float) -> None:
        """Pull the output toward the filter state of the same instant (after a filter update)."""
        # Attitude: the body-side rotation from output to filter, as a rotation vector.
        w, x, y, z = quat_multiply((self.quat[0], -self.quat[1], -self.quat[2], -self.quat[3]), quat)
        scale = 1.0 if w >= 0.0 else -1.0  # the short way round
        # 2 * vec is the small-angle rotation vector; half of it per IMU sample (PX4's att_gain 0.5).
        self._att_corr = (scale * x, scale * y, scale * z)
        vel_gain = filter_dt_s / min(max(self.tau_vel_s, filter_dt_s), 10.0)
        pos_gain = filter_dt_s / min(max(self.tau_pos_s, filter_dt_s), 10.0)
        vi, pi_ = self._vel_integ, self._pos_integ
        v, p = self.vel, self.pos
        new_v, new_p = [0.0] * 3, [0.0] * 3
        for i in range(3):
            ev = vel[i] - v[i]
            ep = pos[i] - p[i]
            vi[i] += ev
            pi_[i] += ep
            # PX4 OutputPredictor::correctOutputStates: proportional plus integral weight 0.1 on both
            # (the 1.1 in PX4 belongs to its separate vertical-velocity-integral loop, not here).
            new_v[i] = v[i] + ev * vel_gain + vi[i] * vel_gain * vel_gain * 0.1
            new_p[i] = p[i] + ep * pos_gain + pi_[i] * pos_gain * pos_gain * 0.1
        self.vel, self.pos = new_v, new_p

    def attitude_error_rad(self, quat: tuple) -> float:
        """Angle between the output attitude and ``quat`` (for tests)."""
        w = abs(sum(a * b for a, b in zip(self.quat, quat)))
        return 2.0 * math.acos(min(1.0, w))
