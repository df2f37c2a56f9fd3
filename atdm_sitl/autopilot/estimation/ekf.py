"""An error-state (multiplicative) Kalman filter on down-sampled IMU data, PX4 EKF2's structure:
the covariance is predicted and measurements fused at the FILTER rate (EKF2_PREDICT_US, 10 ms
target) from accumulated delta angles and delta velocities; :mod:`.output_predictor` carries the
state to every IMU sample for the controllers.

Nominal state: position and velocity (NED, m and m/s), attitude quaternion q (FRD -> NED), gyro bias
(rad/s) and accelerometer bias (m/s^2, FRD). The 15-element error state is [dp, dv, dtheta, dbg, dba]
with the attitude error on the BODY side, q_true = q (x) Exp(dtheta) (Sola, "Quaternion kinematics
for the error-state Kalman filter", 2017, sections 5 and 7, "local" angular error). After every
update the error is injected into the nominal state and reset to zero.

Prediction over one filter interval dt with the accumulated, bias-corrected delta angle da and delta
velocity dv (dv expressed in the body frame at the END of the interval, as PX4's ImuDownSampler
delivers it)::

    q+ = q (x) Exp(da)         v+ = v + R(q+) dv + g dt        p+ = p + (v + v+) dt / 2

Error transition (Sola eq. 269, local error, first order in dt; R = R(q+))::

    dp+ = dp + dv dt
    dv+ = dv - R [dv]x dtheta - R dt dba
    dth+ = (I - [da]x) dtheta - dt dbg

Process noise: the white accelerometer/gyro noise of every IMU sample (EKF2_ACC_NOISE,
EKF2_GYR_NOISE, sigma per sample as PX4 EKF2 applies them) summed over the samples of the interval,
so the covariance grows at the same rate per second whatever the down-sampling; bias random walks
likewise.

Measurements are fused one scalar at a time (PX4 EKF2's sequential fusion) with sparse Jacobians,
so an update costs a few vector operations instead of m x 15 matrix algebra.

Pure numpy/math, no clock, no sensors: :mod:`estimator` decides what to fuse and when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.estimation import kernel as kn
from atdm_sitl.autopilot.estimation.kernel import quat_exp_scalar

N_STATES = 15
#: Indices of the error state, for building measurement Jacobians.
IDX_POS, IDX_VEL, IDX_ATT, IDX_BG, IDX_BA = 0, 3, 6, 9, 12


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """Noise sigmas: accelerometer (m/s^2) and gyro (rad/s) white noise per IMU sample as PX4 EKF2
    takes them (EKF2_ACC_NOISE, EKF2_GYR_NOISE), bias random walks (m/s^3, rad/s^2), and the IMU
    sample interval (s) they are per."""

    accel_m_s2: float
    gyro_rad_s: float
    accel_bias_m_s3: float
    gyro_bias_rad_s2: float
    imu_dt_s: float = 0.004


@dataclass(frozen=True, slots=True)
class FusionResult:
    """What one measurement update did: ``accepted`` False if the innovation failed its gate
    (nothing was changed); ``test_ratio`` = normalised innovation squared / gate^2 (max over axes)."""

    accepted: bool
    test_ratio: float


def _quat_mul_scalar(p: tuple, q: tuple) -> tuple:
    """:func:`atdm_sitl.rotations.multiply` on (w, x, y, z) tuples (the filter keeps its state in floats)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _quat_normalise_scalar(q: tuple) -> tuple:
    """q / |q| on a (w, x, y, z) tuple."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _quat_rows_scalar(q: tuple) -> tuple:
    """:func:`atdm_sitl.rotations.to_matrix` of a unit quaternion (not normalised again) as a flat
    9-tuple, row-major."""
    w, x, y, z = q
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def _phi_pattern() -> np.ndarray:
    """Where the transition matrix can be non-zero: identity, dp/dv = I dt, dv/dtheta, dv/dba,
    dtheta/dtheta, dtheta/dbg = -I dt (see the module docstring)."""
    m = np.eye(N_STATES)
    m[IDX_POS : IDX_POS + 3, IDX_VEL : IDX_VEL + 3] = np.eye(3)
    m[IDX_VEL : IDX_VEL + 3, IDX_ATT : IDX_ATT + 3] = 1.0
    m[IDX_VEL : IDX_VEL + 3, IDX_BA : IDX_BA + 3] = 1.0
    m[IDX_ATT : IDX_ATT + 3, IDX_ATT : IDX_ATT + 3] = 1.0
    m[IDX_ATT : IDX_ATT + 3, IDX_BG : IDX_BG + 3] = np.eye(3)
    return m


_PHI_PATTERN = _phi_pattern()


class ErrorStateKalmanFilter:
    """See the module docstring. ``gravity_m_s2`` points down (+z NED).

    The nominal state is kept in Python floats (``pos``, ``vel``, ``quat`` tuples; ``gyro_bias``,
    ``accel_bias`` lists); the covariance is a preallocated 15 x 15 numpy array."""

    def __init__(self, gravity_m_s2: float) -> None:
        self.gravity_m_s2 = float(gravity_m_s2)
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.quat = (1.0, 0.0, 0.0, 0.0)
        self.rot = _quat_rows_scalar(self.quat)
        self.gyro_bias = [0.0, 0.0, 0.0]
        self.accel_bias = [0.0, 0.0, 0.0]
        self.covariance = np.eye(N_STATES)
        self._phi = np.eye(N_STATES)
        self._q_diag = np.zeros(N_STATES)
        self._q_key: tuple | None = None
        # Scratch for the compiled covariance algebra (:mod:`.kernel`), and Phi's non-zero pattern.
        self._work = np.zeros((N_STATES, N_STATES))
        self._nz_ptr, self._nz_col = kn.sparsity(_PHI_PATTERN)
        self._ph = np.zeros(N_STATES)
        self._dx = np.zeros(N_STATES)
        # Compile (or load from numba's cache) now, on scratch arrays, not at the first filter
        # update, where it would stall the lockstep for up to seconds.
        p, phi = np.eye(N_STATES), np.eye(N_STATES)
        kn.predict_covariance(
            p,
            phi,
            self._nz_ptr,
            self._nz_col,
            self._q_diag,
            self._work,
            _quat_rows_scalar(self.quat),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        kn.fuse_direct(p, self._ph, 0, 0.0, 1.0, 1.0, self._dx)
        kn.fuse_two(p, self._ph, 7, 8, 1.0, 1.0, 0.0, 1.0, 1.0, self._dx)

    # ---- numpy views, for tests and logs ----------------------------------------------------------
    @property
    def position_ned_m(self) -> np.ndarray:
        return np.array(self.pos)

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return np.array(self.vel)

    @property
    def quat_ned_frd(self) -> np.ndarray:
        return np.array(self.quat)

    @property
    def rotation_ned_frd(self) -> np.ndarray:
        return np.array(self.rot).reshape(3, 3)

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        return np.array(self.gyro_bias)

    @property
    def accel_bias_m_s2(self) -> np.ndarray:
        return np.array(self.accel_bias)

    def initialise(self, quat_ned_frd, sigmas) -> None:
        """Start at rest at the origin with attitude ``quat_ned_frd`` and a diagonal covariance of the
        15 standard deviations ``sigmas``."""
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.quat = _quat_normalise_scalar(tuple(float(c) for c in quat_ned_frd))
        self.rot = _quat_rows_scalar(self.quat)
        self.gyro_bias = [0.0, 0.0, 0.0]
        self.accel_bias = [0.0, 0.0, 0.0]
        self.covariance = np.ascontiguousarray(np.diag(np.square(np.asarray(sigmas, dtype=float))))

    def predict(self, delta_angle: tuple, delta_velocity: tuple, dt_s: float, noise: ProcessNoise) -> None:
        """Propagate the nominal state and the covariance over one filter interval of ``dt_s`` with
        the RAW accumulated delta angle (rad) and delta velocity (m/s, body frame at the interval's
        end); the bias estimates are removed here."""
        bg, ba = self.gyro_bias, self.accel_bias
        ax, ay, az = (delta_angle[0] - bg[0] * dt_s, delta_angle[1] - bg[1] * dt_s, delta_angle[2] - bg[2] * dt_s)
        fx, fy, fz = (
            delta_velocity[0] - ba[0] * dt_s,
            delta_velocity[1] - ba[1] * dt_s,
            delta_velocity[2] - ba[2] * dt_s,
        )
        q = _quat_normalise_scalar(_quat_mul_scalar(self.quat, quat_exp_scalar(ax, ay, az)))
        r = _quat_rows_scalar(q)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        dvn = r00 * fx + r01 * fy + r02 * fz
        dve = r10 * fx + r11 * fy + r12 * fz
        dvd = r20 * fx + r21 * fy + r22 * fz + self.gravity_m_s2 * dt_s
        v0 = self.vel
        v1 = [v0[0] + dvn, v0[1] + dve, v0[2] + dvd]
        p = self.pos
        h = 0.5 * dt_s
        self.pos = [p[0] + (v0[0] + v1[0]) * h, p[1] + (v0[1] + v1[1]) * h, p[2] + (v0[2] + v1[2]) * h]
        self.vel = v1
        self.quat = q
        self.rot = r

        # The transition matrix's 27 attitude-dependent entries (dv/dtheta = -R [dv]x, dv/dba = -R dt,
        # the off-diagonal of dtheta/dtheta = I - [da]x) and P <- Phi P Phi^T + Q, in one compiled call;
        # the constant I dt blocks are set when dt changes, in _process_noise.
        q_diag = self._process_noise(dt_s, noise)
        kn.predict_covariance(
            self.covariance, self._phi, self._nz_ptr, self._nz_col, q_diag, self._work, r, fx, fy, fz, ax, ay, az, dt_s
        )

    def _process_noise(self, dt_s: float, noise: ProcessNoise) -> np.ndarray:
        """Variance added over ``dt_s``: per-IMU-sample variances times the number of samples
        (cached: the filter interval is constant in lockstep)."""
        key = (dt_s, noise)
        if key != self._q_key:
            phi = self._phi
            for i in range(3):
                phi[i, 3 + i] = dt_s
                phi[6 + i, 9 + i] = -dt_s
            samples = dt_s / noise.imu_dt_s
            t = noise.imu_dt_s
            q = np.zeros(N_STATES)
            q[3:6] = samples * (noise.accel_m_s2 * t) ** 2
            q[6:9] = samples * (noise.gyro_rad_s * t) ** 2
            q[9:12] = samples * (noise.gyro_bias_rad_s2 * t) ** 2
            q[12:15] = samples * (noise.accel_bias_m_s3 * t) ** 2
            self._q_diag = q
            self._q_key = key
        return self._q_diag

    # ---- fusion ---------------------------------------------------------------------------------
    def innovation_variance(self, index: int, variance: float) -> float:
        """H P H^T + R for a measurement of one state component."""
        return float(self.covariance[index, index]) + variance

    def fuse_state(self, index: int, innovation: float, variance: float, gate_sigma: float) -> FusionResult:
        """Scalar update of a direct measurement of error-state component ``index`` (H = e_index)."""
        # P - K H P (H P = ph^T): symmetric by construction; predict() re-symmetrises. The Joseph form
        # costs three 15x15 products more per update for no difference we could measure in float64.
        accepted, ratio = kn.fuse_direct(
            self.covariance, self._ph, int(index), float(innovation), float(variance), float(gate_sigma), self._dx
        )
        return self._accepted(accepted, ratio)

    def fuse_sparse(
        self, indices: tuple[int, ...], h: tuple[float, ...], innovation: float, variance: float, gate_sigma: float
    ) -> FusionResult:
        """Scalar update with a Jacobian whose only non-zero entries are ``h`` at ``indices`` (two of
        them, as the heading's; a direct measurement is :meth:`fuse_state`)."""
        if len(indices) != 2 or len(h) != 2:
            raise ValueError(f"fuse_sparse takes two Jacobian entries, got {len(indices)} indices, {len(h)} values")
        (i, j), (hi, hj) = indices, h
        accepted, ratio = kn.fuse_two(
            self.covariance,
            self._ph,
            int(i),
            int(j),
            float(hi),
            float(hj),
            float(innovation),
            float(variance),
            float(gate_sigma),
            self._dx,
        )
        return self._accepted(accepted, ratio)

    def _accepted(self, accepted: bool, ratio: float) -> FusionResult:
        if accepted:
            self._inject(self._dx.tolist())
        return FusionResult(accepted, ratio)

    def _inject(self, dx: list[float]) -> None:
        p, v, bg, ba = self.pos, self.vel, self.gyro_bias, self.accel_bias
        self.pos = [p[0] + dx[0], p[1] + dx[1], p[2] + dx[2]]
        self.vel = [v[0] + dx[3], v[1] + dx[4], v[2] + dx[5]]
        self.quat = _quat_normalise_scalar(_quat_mul_scalar(self.quat, quat_exp_scalar(dx[6], dx[7], dx[8])))
        self.rot = _quat_rows_scalar(self.quat)
        self.gyro_bias = [bg[0] + dx[9], bg[1] + dx[10], bg[2] + dx[11]]
        self.accel_bias = [ba[0] + dx[12], ba[1] + dx[13], ba[2] + dx[14]]
        # The reset Jacobian I - [dtheta/2]x is within 1e-3 of identity for the corrections seen
        # after alignment; PX4's EKF2 also leaves it out.

    def yaw_jacobian(self) -> tuple[tuple[int, int], tuple[float, float]]:
        """d(yaw)/d(dtheta) for the body-side attitude error, exact for any tilt short of vertical:
        yaw = atan2(R10, R00) and dR = R [dtheta]x; (indices, values) of its two non-zeros."""
        r00, r01, r02, r10, r11, r12 = self.rot[:6]
        den = r00 * r00 + r10 * r10
        return (IDX_ATT + 1, IDX_ATT + 2), ((r10 * r02 - r00 * r12) / den, (r00 * r11 - r10 * r01) / den)

    def reset_horizontal_position(self, north_m: float, east_m: float, sigma_m: float) -> None:
        """Jump the horizontal position (EKF2's position reset when GPS starts being used)."""
        self.pos = [north_m, east_m, self.pos[2]]
        self.covariance[0:2, :] = 0.0
        self.covariance[:, 0:2] = 0.0
        self.covariance[0, 0] = self.covariance[1, 1] = sigma_m**2

    def tilt_sigma_rad(self) -> float:
        """Standard deviation of the tilt (roll/pitch) error, world-frame horizontal axes."""
        r = self.rotation_ned_frd
        p_world = r @ self.covariance[6:9, 6:9] @ r.T
        return math.sqrt(max(p_world[0, 0], p_world[1, 1]))

    def yaw_sigma_rad(self) -> float:
        (i, j), (hi, hj) = self.yaw_jacobian()
        p = self.covariance
        return math.sqrt(max(0.0, hi * hi * p[i, i] + 2.0 * hi * hj * p[i, j] + hj * hj * p[j, j]))
