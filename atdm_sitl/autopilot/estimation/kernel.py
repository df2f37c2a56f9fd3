"""The estimator's compiled covariance algebra: everything numba compiles for estimation lives here.

The filter (:mod:`.ekf`) keeps its nominal state in Python floats and its 15 x 15 covariance in a
numpy array; these functions do the covariance work of one prediction and of one scalar fusion in
place, one call each:

- :func:`predict_covariance`: P <- Phi P Phi^T + Q with the transition matrix Phi of one filter
  interval (its attitude-dependent entries written here from R, the delta velocity and the delta
  angle; the constant ones are the caller's). Phi is identity plus 36 entries (57 non-zeros), so
  both products run over its non-zeros only (~1300 multiply-adds instead of 2 x 3375).
- :func:`fuse_direct` / :func:`fuse_two`: the gated scalar update of a measurement whose Jacobian is
  one unit entry (a state measured directly) or two entries (the heading); the state correction
  K * innovation goes to ``dx`` for the caller to inject.

Why compiled: with numpy each of these was a dozen small-array calls per prediction or fusion, each
call's overhead larger than its arithmetic; compiled it is one call, most of it argument unboxing
(bench/bench_ap_core.py, figures in bench/RESULTS.md). The
fusions are the same element-wise arithmetic as numpy's ``outer`` / ``-=`` (equal to the bit); the
prediction's sums run in another order than BLAS (equal to rounding).

- :func:`output_update` / :func:`downsample_add`: one IMU sample into the output predictor and into
  the filter's down-sampler (every frame, 250 Hz), on their state arrays; :func:`output_correct`:
  the output predictor's pull toward the filter after a filter update.

``cache=True``: later processes load the machine code from numba's cache (:mod:`atdm_sitl._numba_cache`).
"""

from __future__ import annotations

from atdm_sitl import _numba_cache  # noqa: F401  (before numba: it reads its cache directory once)

# isort: split

import math

from atdm_sitl.jit import njit  # numba if installed (the [fast] extra), else plain Python


def sparsity(pattern):
    """CSR row pointers and column indices of the non-zeros of a square 0/1 ``pattern`` (numpy in,
    int64 arrays out), for :func:`predict_covariance`."""
    import numpy as np

    rows, cols = np.nonzero(pattern)
    ptr = np.zeros(pattern.shape[0] + 1, dtype=np.int64)
    np.add.at(ptr, rows + 1, 1)
    return np.cumsum(ptr), cols.astype(np.int64)


@njit(cache=True)
def predict_covariance(p, phi, nz_ptr, nz_col, q_diag, work, rot, fx, fy, fz, ax, ay, az, dt):
    """Write Phi's attitude-dependent entries (see :meth:`.ekf.ErrorStateKalmanFilter.predict`) and
    propagate ``p`` in place: P <- Phi P Phi^T + diag(q_diag), symmetric. Phi's non-zeros are row i's
    columns ``nz_col[nz_ptr[i]:nz_ptr[i + 1]]`` (:func:`sparsity`); ``work``: a 15 x 15 scratch."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    # dv/dtheta = -R [dv]x, with [dv]x = [[0, -fz, fy], [fz, 0, -fx], [-fy, fx, 0]]
    phi[3, 6], phi[3, 7], phi[3, 8] = r02 * fy - r01 * fz, r00 * fz - r02 * fx, r01 * fx - r00 * fy
    phi[4, 6], phi[4, 7], phi[4, 8] = r12 * fy - r11 * fz, r10 * fz - r12 * fx, r11 * fx - r10 * fy
    phi[5, 6], phi[5, 7], phi[5, 8] = r22 * fy - r21 * fz, r20 * fz - r22 * fx, r21 * fx - r20 * fy
    # dv/dba = -R dt
    phi[3, 12], phi[3, 13], phi[3, 14] = -r00 * dt, -r01 * dt, -r02 * dt
    phi[4, 12], phi[4, 13], phi[4, 14] = -r10 * dt, -r11 * dt, -r12 * dt
    phi[5, 12], phi[5, 13], phi[5, 14] = -r20 * dt, -r21 * dt, -r22 * dt
    # dtheta/dtheta = I - [da]x (off-diagonal part)
    phi[6, 7], phi[6, 8] = az, -ay
    phi[7, 6], phi[7, 8] = -az, ax
    phi[8, 6], phi[8, 7] = ay, -ax
    n = p.shape[0]
    # work = Phi P, row by row over Phi's non-zeros.
    for i in range(n):
        k0 = nz_col[nz_ptr[i]]
        a = phi[i, k0]
        for j in range(n):
            work[i, j] = a * p[k0, j]
        for m in range(nz_ptr[i] + 1, nz_ptr[i + 1]):
            k = nz_col[m]
            a = phi[i, k]
            for j in range(n):
                work[i, j] += a * p[k, j]
    # p = work Phi^T on and above the diagonal, mirrored below (the product is symmetric).
    for j in range(n):
        for i in range(j + 1):
            s = 0.0
            for m in range(nz_ptr[j], nz_ptr[j + 1]):
                k = nz_col[m]
                s += work[i, k] * phi[j, k]
            p[i, j] = s
    for i in range(n):
        p[i, i] += q_diag[i]
        for j in range(i + 1, n):
            p[j, i] = p[i, j]


@njit(cache=True)
def _update(p, ph, s, innovation, gate_sigma, dx):
    ratio = innovation * innovation / (s * gate_sigma * gate_sigma)
    if not ratio <= 1.0:
        return False, ratio
    n = p.shape[0]
    for a in range(n):
        ka = ph[a] / s
        dx[a] = ka * innovation
        for b in range(n):
            p[a, b] -= ka * ph[b]
    return True, ratio


@njit(cache=True)
def fuse_direct(p, ph, index, innovation, variance, gate_sigma, dx):
    """Gated scalar update of a direct measurement of error-state component ``index`` (H = e_index):
    (accepted, test ratio); when accepted, ``p`` is updated and ``dx`` holds the correction.
    ``ph``: a scratch vector of the state's length."""
    n = p.shape[0]
    for a in range(n):
        ph[a] = p[a, index]
    return _update(p, ph, ph[index] + variance, innovation, gate_sigma, dx)


@njit(cache=True)
def fuse_two(p, ph, i, j, hi, hj, innovation, variance, gate_sigma, dx):
    """:func:`fuse_direct` for a Jacobian with two non-zeros, ``hi`` at ``i`` and ``hj`` at ``j``."""
    n = p.shape[0]
    for a in range(n):
        ph[a] = p[a, i] * hi + p[a, j] * hj
    return _update(p, ph, 0 + hi * ph[i] + hj * ph[j] + variance, innovation, gate_sigma, dx)


# ---- the output predictor and the IMU down-sampler, per IMU sample -----------------------------------
# quat_exp_scalar lives here, not in :mod:`.ekf` (which uses it from Python too), so that this module's
# cache depends on this file alone (numba keys a cache on the compiled function's own file).

#: OutputPredictor state layout (one float64 array).
X_POS, X_VEL, X_QUAT, X_RATE, X_ACCEL, X_ATT_CORR, X_VEL_INT, X_POS_INT = 0, 3, 6, 10, 13, 16, 19, 22
X_SIZE = 25
#: ImuDownSampler state layout: delta angle, delta velocity, interval, samples, average sample dt.
D_ANGLE, D_VEL, D_DT, D_N, D_AVG_DT = 0, 3, 6, 7, 8
D_SIZE = 9


@njit(cache=True)
def quat_exp_scalar(x, y, z):
    """:func:`atdm_sitl.rotations.exp_map` in scalars: unit quaternion (w, x, y, z) of a rotation vector (rad)."""
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-9:
        n = math.sqrt(1.0 + 0.25 * angle * angle)
        return (1.0 / n, 0.5 * x / n, 0.5 * y / n, 0.5 * z / n)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * x, s * y, s * z)


@njit(cache=True)
def output_update(x, gyro, accel, dt, bg0, bg1, bg2, ba0, ba1, ba2, gravity):
    """One IMU sample into the output predictor's state ``x`` (:class:`.output_predictor.OutputPredictor`
    .update: strapdown with the filter's bias estimates ``bg``/``ba`` and the pending attitude
    correction)."""
    wx, wy, wz = gyro[0] - bg0, gyro[1] - bg1, gyro[2] - bg2
    cx, cy, cz = x[X_ATT_CORR], x[X_ATT_CORR + 1], x[X_ATT_CORR + 2]
    pw, px, py, pz = x[X_QUAT], x[X_QUAT + 1], x[X_QUAT + 2], x[X_QUAT + 3]
    qw, qx, qy, qz = quat_exp_scalar(wx * dt + cx, wy * dt + cy, wz * dt + cz)
    # ekf._quat_normalise_scalar(ekf._quat_mul_scalar(p, q))
    w = pw * qw - px * qx - py * qy - pz * qz
    i = pw * qx + px * qw + py * qz - pz * qy
    j = pw * qy - px * qz + py * qw + pz * qx
    k = pw * qz + px * qy - py * qx + pz * qw
    n = math.sqrt(w * w + i * i + j * j + k * k)
    w, i, j, k = w / n, i / n, j / n, k / n
    # ekf._quat_rows_scalar
    r00, r01, r02 = 1 - 2 * (j * j + k * k), 2 * (i * j - w * k), 2 * (i * k + w * j)
    r10, r11, r12 = 2 * (i * j + w * k), 1 - 2 * (i * i + k * k), 2 * (j * k - w * i)
    r20, r21, r22 = 2 * (i * k - w * j), 2 * (j * k + w * i), 1 - 2 * (i * i + j * j)
    fx, fy, fz = accel[0] - ba0, accel[1] - ba1, accel[2] - ba2
    an = r00 * fx + r01 * fy + r02 * fz
    ae = r10 * fx + r11 * fy + r12 * fz
    ad = r20 * fx + r21 * fy + r22 * fz + gravity
    v0n, v0e, v0d = x[X_VEL], x[X_VEL + 1], x[X_VEL + 2]
    v1n, v1e, v1d = v0n + an * dt, v0e + ae * dt, v0d + ad * dt
    h = 0.5 * dt
    x[X_POS] = x[X_POS] + (v0n + v1n) * h
    x[X_POS + 1] = x[X_POS + 1] + (v0e + v1e) * h
    x[X_POS + 2] = x[X_POS + 2] + (v0d + v1d) * h
    x[X_VEL], x[X_VEL + 1], x[X_VEL + 2] = v1n, v1e, v1d
    x[X_QUAT], x[X_QUAT + 1], x[X_QUAT + 2], x[X_QUAT + 3] = w, i, j, k
    x[X_RATE], x[X_RATE + 1], x[X_RATE + 2] = wx, wy, wz
    x[X_ACCEL], x[X_ACCEL + 1], x[X_ACCEL + 2] = an, ae, ad


@njit(cache=True)
def downsample_add(d, gyro, accel, dt, target_dt):
    """One IMU sample into the down-sampler's state ``d`` (:class:`.output_predictor.ImuDownSampler`
    .add); True when the filter interval is complete (the caller reads and resets it)."""
    d[D_AVG_DT] = 0.9 * d[D_AVG_DT] + 0.1 * dt
    dax, day, daz = gyro[0] * dt, gyro[1] * dt, gyro[2] * dt
    ax, ay, az = d[D_ANGLE], d[D_ANGLE + 1], d[D_ANGLE + 2]
    vx, vy, vz = d[D_VEL], d[D_VEL + 1], d[D_VEL + 2]
    # Rotate the accumulated velocity into this sample's frame (v - da x v), then add the sample.
    d[D_VEL] = vx - (day * vz - daz * vy) + accel[0] * dt
    d[D_VEL + 1] = vy - (daz * vx - dax * vz) + accel[1] * dt
    d[D_VEL + 2] = vz - (dax * vy - day * vx) + accel[2] * dt
    d[D_ANGLE] = ax + dax + 0.5 * (ay * daz - az * day)
    d[D_ANGLE + 1] = ay + day + 0.5 * (az * dax - ax * daz)
    d[D_ANGLE + 2] = az + daz + 0.5 * (ax * day - ay * dax)
    d[D_DT] += dt
    d[D_N] += 1.0
    required = max(1, int(round(target_dt / d[D_AVG_DT])))
    return (d[D_N] >= required and d[D_DT] > 0.5 * target_dt) or d[D_DT] > target_dt


@njit(cache=True)
def output_correct(x, q0, q1, q2, q3, v0, v1, v2, p0, p1, p2, filter_dt, tau_vel, tau_pos):
    """Pull the output state ``x`` toward the filter's (quaternion q, velocity v, position p) after a
    filter update (:meth:`.output_predictor.OutputPredictor.correct`; PX4
    OutputPredictor::correctOutputStates: proportional plus integral weight 0.1 on velocity and
    position, the attitude through a body-side delta-angle correction)."""
    # Attitude: the body-side rotation from output to filter, as a rotation vector.
    a0, a1, a2, a3 = x[X_QUAT], -x[X_QUAT + 1], -x[X_QUAT + 2], -x[X_QUAT + 3]
    w = a0 * q0 - a1 * q1 - a2 * q2 - a3 * q3
    i = a0 * q1 + a1 * q0 + a2 * q3 - a3 * q2
    j = a0 * q2 - a1 * q3 + a2 * q0 + a3 * q1
    k = a0 * q3 + a1 * q2 - a2 * q1 + a3 * q0
    scale = 1.0 if w >= 0.0 else -1.0  # the short way round
    # 2 * vec is the small-angle rotation vector; half of it per IMU sample (PX4's att_gain 0.5).
    x[X_ATT_CORR], x[X_ATT_CORR + 1], x[X_ATT_CORR + 2] = scale * i, scale * j, scale * k
    vel_gain = filter_dt / min(max(tau_vel, filter_dt), 10.0)
    pos_gain = filter_dt / min(max(tau_pos, filter_dt), 10.0)
    for n in range(3):
        target_v = v0 if n == 0 else (v1 if n == 1 else v2)
        target_p = p0 if n == 0 else (p1 if n == 1 else p2)
        v = x[X_VEL + n]
        p = x[X_POS + n]
        ev = target_v - v
        ep = target_p - p
        vi = x[X_VEL_INT + n] + ev
        pi = x[X_POS_INT + n] + ep
        x[X_VEL_INT + n] = vi
        x[X_POS_INT + n] = pi
        x[X_VEL + n] = v + ev * vel_gain + vi * vel_gain * vel_gain * 0.1
        x[X_POS + n] = p + ep * pos_gain + pi * pos_gain * pos_gain * 0.1
