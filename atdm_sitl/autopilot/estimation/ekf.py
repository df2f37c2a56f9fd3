"""An error-state (multiplicative) Kalman filter: inertial navigation driven by the IMU, corrected by
position, velocity, height and heading measurements.

Nominal state: position and velocity (NED, m and m/s), attitude quaternion q (FRD -> NED), gyro bias
and accelerometer bias (FRD). The 15-element error state is [dp, dv, dtheta, dbg, dba] with the
attitude error on the BODY side, q_true = q (x) Exp(dtheta) (Sola, "Quaternion kinematics for the
error-state Kalman filter", 2017, sections 5 and 7, "local" angular error). After every update the
error is injected into the nominal state and reset to zero.

Error dynamics (Sola eq. 269, local error; f and w are bias-corrected IMU readings, R = R(q))::

    dp' = dv
    dv' = -R [f]x dtheta - R dba + w_a
    dth' = -[w]x dtheta - dbg + w_g
    dbg' = w_bg,  dba' = w_ba

discretised to first order (Phi = I + F dt) at the IMU rate: 250 Hz, where the neglected terms
(|w| dt)^2 stay below 1e-4 for rates under 2.5 rad/s.

Pure numpy, no clock, no sensors: :mod:`estimator` decides what to fuse and when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.estimation import quaternion as quat
from atdm_sitl.frames import skew

N_STATES = 15
P_, V_, TH_, BG_, BA_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
#: Indices of the error state, for building measurement Jacobians.
IDX_POS, IDX_VEL, IDX_ATT, IDX_BG, IDX_BA = 0, 3, 6, 9, 12


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """Continuous-time noise sigmas: accelerometer (m/s^2) and gyro (rad/s) white noise taken per
    IMU sample as PX4 EKF2 does (EKF2_ACC_NOISE, EKF2_GYR_NOISE), bias random walks (m/s^3, rad/s^2)."""

    accel_m_s2: float
    gyro_rad_s: float
    accel_bias_m_s3: float
    gyro_bias_rad_s2: float


@dataclass(frozen=True, slots=True)
class FusionResult:
    """What one measurement update did: ``accepted`` False if the innovation failed its gate
    (nothing was changed); ``test_ratio`` = normalised innovation squared / gate^2 (max over axes)."""

    accepted: bool
    test_ratio: float


class ErrorStateKalmanFilter:
    """See the module docstring. ``gravity_m_s2`` points down (+z NED)."""

    def __init__(self, gravity_m_s2: float) -> None:
        self.gravity_ned_m_s2 = np.array([0.0, 0.0, gravity_m_s2])
        self.position_ned_m = np.zeros(3)
        self.velocity_ned_m_s = np.zeros(3)
        self.quat_ned_frd = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias_rad_s = np.zeros(3)
        self.accel_bias_m_s2 = np.zeros(3)
        self.covariance = np.eye(N_STATES)
        self.rotation_ned_frd = np.eye(3)
        self.acceleration_ned_m_s2 = np.zeros(3)
        self.angular_velocity_frd_rad_s = np.zeros(3)
        self._eye = np.eye(N_STATES)
        self._phi_key: tuple | None = None
        self._phi = np.eye(N_STATES)
        self._q_diag = np.zeros(N_STATES)

    def initialise(self, quat_ned_frd: np.ndarray, sigmas: np.ndarray) -> None:
        """Start at rest at the origin with attitude ``quat_ned_frd`` and a diagonal covariance of the
        15 standard deviations ``sigmas``."""
        self.position_ned_m = np.zeros(3)
        self.velocity_ned_m_s = np.zeros(3)
        self.quat_ned_frd = np.asarray(quat_ned_frd, dtype=float) / np.linalg.norm(quat_ned_frd)
        self.rotation_ned_frd = quat.to_matrix(self.quat_ned_frd)
        self.gyro_bias_rad_s = np.zeros(3)
        self.accel_bias_m_s2 = np.zeros(3)
        self.covariance = np.diag(np.square(np.asarray(sigmas, dtype=float)))

    def predict(self, accel_frd_m_s2: np.ndarray, gyro_frd_rad_s: np.ndarray, dt_s: float,
                noise: ProcessNoise) -> None:
        """Propagate the nominal state and the covariance over one IMU interval."""
        f = accel_frd_m_s2 - self.accel_bias_m_s2
        w = gyro_frd_rad_s - self.gyro_bias_rad_s
        r = self.rotation_ned_frd
        acc = r @ f + self.gravity_ned_m_s2
        self.position_ned_m = self.position_ned_m + self.velocity_ned_m_s * dt_s + 0.5 * acc * dt_s * dt_s
        self.velocity_ned_m_s = self.velocity_ned_m_s + acc * dt_s
        self.quat_ned_frd = quat.multiply(self.quat_ned_frd, quat.exp_map(w * dt_s))
        self.quat_ned_frd /= math.sqrt(float(self.quat_ned_frd @ self.quat_ned_frd))
        self.rotation_ned_frd = quat.to_matrix(self.quat_ned_frd)
        self.acceleration_ned_m_s2 = acc
        self.angular_velocity_frd_rad_s = w

        phi, q_diag = self._transition(dt_s, noise)
        # The attitude-dependent blocks; the constant ones (I dt) are cached per dt.
        phi[V_, TH_] = -(r @ skew(f)) * dt_s
        phi[V_, BA_] = -r * dt_s
        wx, wy, wz = w * dt_s
        phi[6, 7], phi[6, 8], phi[7, 6], phi[7, 8], phi[8, 6], phi[8, 7] = wz, -wy, -wz, wx, wy, -wx
        p = phi @ self.covariance @ phi.T
        p.flat[:: N_STATES + 1] += q_diag
        self.covariance = 0.5 * (p + p.T)

    def _transition(self, dt_s: float, noise: ProcessNoise) -> tuple[np.ndarray, np.ndarray]:
        """The transition matrix with its constant blocks for this dt, and the process noise diagonal
        (cached: the IMU interval is constant in lockstep)."""
        key = (dt_s, noise)
        if key != self._phi_key:
            phi = np.eye(N_STATES)
            phi[P_, V_] = np.eye(3) * dt_s
            phi[TH_, BG_] = -np.eye(3) * dt_s
            self._phi = phi
            q = np.zeros(N_STATES)
            q[V_] = (noise.accel_m_s2 * dt_s) ** 2
            q[TH_] = (noise.gyro_rad_s * dt_s) ** 2
            q[BG_] = (noise.gyro_bias_rad_s2 * dt_s) ** 2
            q[BA_] = (noise.accel_bias_m_s3 * dt_s) ** 2
            self._q_diag = q
            self._phi_key = key
        return self._phi, self._q_diag

    def fuse(self, h: np.ndarray, innovation: np.ndarray, variance: np.ndarray, gate_sigma: float) -> FusionResult:
        """Kalman update with measurement Jacobian ``h`` (m x 15), innovation z - h(x) (m) and
        measurement variances (m). Rejected (no change) if any axis's innovation exceeds
        ``gate_sigma`` standard deviations of its innovation variance."""
        p = self.covariance
        ph_t = p @ h.T
        s = h @ ph_t + np.diag(variance)
        ratio = float(np.max(innovation * innovation / (np.diag(s) * gate_sigma * gate_sigma)))
        if ratio > 1.0:
            return FusionResult(False, ratio)
        k = ph_t / s[0, 0] if len(innovation) == 1 else np.linalg.solve(s, ph_t.T).T
        dx = k @ innovation
        # P - K H P (H P = ph_t^T), re-symmetrised; the Joseph form costs three 15x15 products more
        # per update for no difference we could measure in float64 at these update rates.
        p = p - k @ ph_t.T
        self.covariance = 0.5 * (p + p.T)
        self._inject(dx)
        return FusionResult(True, ratio)

    def _inject(self, dx: np.ndarray) -> None:
        self.position_ned_m = self.position_ned_m + dx[P_]
        self.velocity_ned_m_s = self.velocity_ned_m_s + dx[V_]
        self.quat_ned_frd = quat.multiply(self.quat_ned_frd, quat.exp_map(dx[TH_]))
        self.quat_ned_frd /= math.sqrt(float(self.quat_ned_frd @ self.quat_ned_frd))
        self.rotation_ned_frd = quat.to_matrix(self.quat_ned_frd)
        self.gyro_bias_rad_s = self.gyro_bias_rad_s + dx[BG_]
        self.accel_bias_m_s2 = self.accel_bias_m_s2 + dx[BA_]
        # The reset Jacobian I - [dtheta/2]x is within 1e-3 of identity for the corrections seen
        # after alignment; PX4's EKF2 also leaves it out.

    def yaw_jacobian(self) -> np.ndarray:
        """d(yaw)/d(dtheta) for the body-side attitude error (1 x 15), exact for any tilt short of
        vertical: yaw = atan2(R10, R00) and dR = R [dtheta]x."""
        r = self.rotation_ned_frd
        den = r[0, 0] ** 2 + r[1, 0] ** 2
        h = np.zeros((1, N_STATES))
        h[0, IDX_ATT + 1] = (r[1, 0] * r[0, 2] - r[0, 0] * r[1, 2]) / den
        h[0, IDX_ATT + 2] = (r[0, 0] * r[1, 1] - r[1, 0] * r[0, 1]) / den
        return h

    def reset_horizontal_position(self, position_ne_m: np.ndarray, sigma_m: float) -> None:
        """Jump the horizontal position (EKF2's position reset when GPS starts being used)."""
        self.position_ned_m = np.array([position_ne_m[0], position_ne_m[1], self.position_ned_m[2]])
        self.covariance[0:2, :] = 0.0
        self.covariance[:, 0:2] = 0.0
        self.covariance[0, 0] = self.covariance[1, 1] = sigma_m**2

    def tilt_sigma_rad(self) -> float:
        """Standard deviation of the tilt (roll/pitch) error, world-frame horizontal axes."""
        r = self.rotation_ned_frd
        p_world = r @ self.covariance[TH_, TH_] @ r.T
        return math.sqrt(max(p_world[0, 0], p_world[1, 1]))

    def yaw_sigma_rad(self) -> float:
        h = self.yaw_jacobian()
        return math.sqrt(float((h @ self.covariance @ h.T)[0, 0]))
