"""The controller's compiled per-frame path: everything numba compiles for control lives in this module.

:func:`attitude_rate_step` runs, once per sensor frame (250 Hz, PX4's mc_att_control and
mc_rate_control run on every attitude / gyro update), what follows the position and velocity loops
in :meth:`atdm_sitl.autopilot.control.controller.Controller.update`:

    rotational observer   ESO on dw/dt = alpha + d_rot (Gao's bandwidth form, gains 2 w, w^2)
    attitude P            PX4 AttitudeControl::update (reduced attitude first, yaw weighted)
    rate PID              alpha = K_p e_w + int(K_i e_w) - K_d dw/dt [- d_rot]; tau = J alpha + w x J w
    allocation            pseudo-inverse with roll/pitch priority (:mod:`.allocation`'s algorithm)
    model input           the achieved torque / thrust of the allocated rotor thrusts, for the
                          observers at the next frame
    motors                u = sqrt(T_i / T_max)

Why compiled: in scalar Python this part was a tenth of the whole lockstep tick budget at 20x real
time; compiled it is one call, most of it numba's argument unboxing (bench/bench_ap_core.py, figures
in bench/RESULTS.md). The
arithmetic is written in the same order as the Python it replaced (commit history), so results agree
to rounding (bench/bench_ap_replay.py compares a recorded flight). The position and velocity loops
(125 Hz, branchy, cheap) stay in Python.

``cache=True``: later processes load the machine code from numba's cache (:mod:`atdm_sitl._numba_cache`).

Layouts (indices below): ``gains`` (read-only per parameter version), ``state`` (owned by the
controller, updated in place; zeros = reset), ``att_sp`` (the attitude setpoint the position loop
left) and ``out``.
"""

from __future__ import annotations

from atdm_sitl import _numba_cache  # noqa: F401  (before numba: it reads its cache directory once)

# isort: split

import math

from atdm_sitl.jit import njit  # numba if installed (the [fast] extra), else plain Python

# ---- gains[] ------------------------------------------------------------------------------------
G_ATT_P = 0  # 3: roll, pitch, roll-pitch (PX4's yaw slot)
G_YAW_WEIGHT = 3
G_RATE_MAX = 4  # 3, rad/s
G_RATE_P = 7  # 3
G_RATE_I = 10  # 3
G_RATE_D = 13  # 3
G_DTERM_HZ = 16
G_ESO_W = 17  # rotational observer bandwidth (rad/s)
G_T_MAX = 18  # one rotor's maximum thrust (N)
G_FULL_THRUST = 19  # all rotors' (N)
G_MASS = 20  # the mass the thrust mapping assumes (kg)
G_GRAVITY = 21
G_ESO_LIMIT = 22  # rad/s^2
G_RATE_INT_LIMIT = 23  # rad/s^2
GAINS_SIZE = 24

# ---- state[] ------------------------------------------------------------------------------------
S_ESO_X = 0  # 3: the observer's rate estimate
S_ESO_D = 3  # 3: its disturbance estimate (rad/s^2)
S_ESO_PRIMED = 6
S_PREV_RATE = 7  # 3
S_PREV_VALID = 10
S_RATE_DOT = 11  # 3: the filtered rate derivative
S_RATE_INT = 14  # 3: the rate integrator (rad/s^2)
S_ALPHA_APPLIED = 17  # 3: J^-1 (achieved torque - w x J w), the observer's model input
S_ACCEL_APPLIED = 20  # 3: R (0, 0, -T / m) + g, the translational observer's model input (NED)
S_ACCEL_VALID = 23
S_RP_SAT = 24  # the last allocation scaled roll/pitch down
S_YAW_SAT = 25  # ... or yaw
STATE_SIZE = 26

# ---- att_sp[] -----------------------------------------------------------------------------------
A_Q_SP = 0  # 4: attitude setpoint (w, x, y, z)
A_BODY_Z = 4  # 3: its body z axis in NED
A_THRUST_NORM = 7  # collective thrust / full thrust
ATT_SP_SIZE = 8

# ---- out[] --------------------------------------------------------------------------------------
O_RATE_SP = 0  # 3
O_TORQUE = 3  # 3
O_THRUST_N = 6
OUT_SIZE = 7


@njit(cache=True)
def _quat_mul_scalar(p0, p1, p2, p3, q0, q1, q2, q3):
    """Hamilton product of (w, x, y, z) quaternions given as scalars (rotations.multiply)."""
    return (
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    )


@njit(cache=True)
def _from_two_vectors_scalar(ax, ay, az, bx, by, bz):
    """The shortest rotation taking unit vector a onto unit vector b (PX4 ``Quatf(src, dst)``)."""
    dot = ax * bx + ay * by + az * bz
    if dot < -1.0 + 1e-9:
        # Opposite (or nearly): rotations.from_two_vectors' path, on the normalised vectors.
        na = math.sqrt(ax * ax + ay * ay + az * az)
        nb = math.sqrt(bx * bx + by * by + bz * bz)
        ax, ay, az = ax / na, ay / na, az / na
        bx, by, bz = bx / nb, by / nb, bz / nb
        dot = ax * bx + ay * by + az * bz
        if dot < -1.0 + 1e-9:
            # Half a turn about an axis perpendicular to a: a x (1, 0, 0), else a x (0, 1, 0).
            cx, cy, cz = 0.0, az, -ay
            if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6:
                cx, cy, cz = -az, 0.0, ax
            n = math.sqrt(cx * cx + cy * cy + cz * cz)
            return (0.0, cx / n, cy / n, cz / n)
    qw, qx, qy, qz = 1.0 + dot, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw / n, qx / n, qy / n, qz / n)


@njit(cache=True)
def attitude_rate_setpoint(
    q0, q1, q2, q3, s0, s1, s2, s3, ez_x, ez_y, ez_z, ezd_x, ezd_y, ezd_z, g0, g1, g2, yaw_weight
):
    """PX4 ``AttitudeControl::update``: body rate setpoint (rad/s) from attitude q to setpoint s,
    correcting the thrust direction (body z ``ez`` -> ``ezd``) first and the heading with weight
    ``yaw_weight``; gains ``g``."""
    r0, r1, r2, r3 = _from_two_vectors_scalar(ez_x, ez_y, ez_z, ezd_x, ezd_y, ezd_z)
    if abs(r1) > 1.0 - 1e-5 or abs(r2) > 1.0 - 1e-5:
        # Thrust directions exactly opposite: the reduced attitude is ill-defined; use the full one.
        r0, r1, r2, r3 = s0, s1, s2, s3
    else:
        r0, r1, r2, r3 = _quat_mul_scalar(r0, r1, r2, r3, q0, q1, q2, q3)
    mw, _, _, mz = _quat_mul_scalar(r0, -r1, -r2, -r3, s0, s1, s2, s3)
    if mw < 0.0:
        mw, mz = -mw, -mz
    w = min(1.0, max(-1.0, mw))
    z = min(1.0, max(-1.0, mz))
    d0, d1, d2, d3 = _quat_mul_scalar(
        r0, r1, r2, r3, math.cos(yaw_weight * math.acos(w)), 0.0, 0.0, math.sin(yaw_weight * math.asin(z))
    )
    ew, ex, ey, ez = _quat_mul_scalar(q0, -q1, -q2, -q3, d0, d1, d2, d3)
    if ew < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    return 2.0 * ex * g0, 2.0 * ey * g1, 2.0 * ez * g2


@njit(cache=True)
def allocate(alloc, t_max, tx, ty, tz, thrust_n, thrusts):
    """Rotor thrusts (into ``thrusts``) for a torque and a collective thrust with the rows of the
    pseudo-inverse ``alloc`` (rotors x [roll, pitch, yaw, thrust]): roll/pitch scaled into the
    thrust range first, the collective shifted to fit, yaw scaled to what every rotor can still
    take (PX4's airmode-free sequential desaturation). Returns (roll_pitch_scale, yaw_scale, shift)."""
    n = alloc.shape[0]
    rp_max = -math.inf
    rp_min = math.inf
    for i in range(n):
        v = alloc[i, 0] * tx + alloc[i, 1] * ty
        thrusts[i] = v
        rp_max = max(rp_max, v)
        rp_min = min(rp_min, v)
    spread = rp_max - rp_min
    rp_scale = 1.0 if spread <= t_max else t_max / spread
    lo = math.inf
    hi = -math.inf
    for i in range(n):
        b = alloc[i, 3] * thrust_n + rp_scale * thrusts[i]
        thrusts[i] = b
        lo = min(lo, b)
        hi = max(hi, b)
    shift = 0.0
    if lo < 0.0:
        shift = -lo
    elif hi > t_max:
        shift = t_max - hi
    yaw_scale = 1.0
    for i in range(n):
        b = thrusts[i] + shift
        thrusts[i] = b
        y = alloc[i, 2] * tz
        if y > 0.0:
            yaw_scale = min(yaw_scale, (t_max - b) / y)
        elif y < 0.0:
            yaw_scale = min(yaw_scale, -b / y)
    yaw_scale = max(0.0, yaw_scale)
    for i in range(n):
        thrusts[i] = min(max(thrusts[i] + yaw_scale * (alloc[i, 2] * tz), 0.0), t_max)
    return rp_scale, yaw_scale, shift


@njit(cache=True)
def _lowpass_alpha(cutoff_hz, dt_s):
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


@njit(cache=True)
def attitude_rate_step(
    q, rate, dt, att_sp, gains, j, j_inv, alloc, eff, observers_on, eso_airborne, integrate, state, thrusts, motors, out
):
    """One frame of observer, attitude, rate control and allocation (see the module docstring).

    ``q`` (4) attitude and ``rate`` (3) body rates of the estimate; ``observers_on``: the
    rotational observer estimates (else it tracks the rate with no disturbance); ``eso_airborne``:
    its estimate is subtracted; ``integrate``: the rate integrator runs (airborne, observers off).
    Writes ``thrusts`` (N per rotor), ``motors`` (commands in [0, 1]), ``out`` and the ``state``.
    """
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    wx, wy, wz = rate[0], rate[1], rate[2]
    # Body z of the estimate in NED (the third column of R(q), rotations.to_matrix).
    ez_x = 2 * (qx * qz + qw * qy)
    ez_y = 2 * (qy * qz - qw * qx)
    ez_z = 1 - 2 * (qx * qx + qy * qy)

    # Rotational observer, on the model input the previous frame's allocation achieved.
    w = gains[G_ESO_W]
    limit = gains[G_ESO_LIMIT]
    if not observers_on or state[S_ESO_PRIMED] == 0.0:
        state[S_ESO_X], state[S_ESO_X + 1], state[S_ESO_X + 2] = wx, wy, wz
        state[S_ESO_D] = state[S_ESO_D + 1] = state[S_ESO_D + 2] = 0.0
        state[S_ESO_PRIMED] = 1.0
    else:
        for i in range(3):
            x = state[S_ESO_X + i]
            d = state[S_ESO_D + i]
            e = rate[i] - x
            state[S_ESO_X + i] = x + dt * (state[S_ALPHA_APPLIED + i] + d + 2.0 * w * e)
            state[S_ESO_D + i] = min(max(d + dt * w * w * e, -limit), limit)

    # Attitude P -> rate setpoint, limited.
    rsp = attitude_rate_setpoint(
        qw,
        qx,
        qy,
        qz,
        att_sp[A_Q_SP],
        att_sp[A_Q_SP + 1],
        att_sp[A_Q_SP + 2],
        att_sp[A_Q_SP + 3],
        ez_x,
        ez_y,
        ez_z,
        att_sp[A_BODY_Z],
        att_sp[A_BODY_Z + 1],
        att_sp[A_BODY_Z + 2],
        gains[G_ATT_P],
        gains[G_ATT_P + 1],
        gains[G_ATT_P + 2],
        gains[G_YAW_WEIGHT],
    )
    for i in range(3):
        rm = gains[G_RATE_MAX + i]
        out[O_RATE_SP + i] = min(max(rsp[i], -rm), rm)

    # Rate PID (the derivative on the filtered measured rate) -> angular acceleration -> torque.
    if state[S_PREV_VALID] == 0.0:
        for i in range(3):
            state[S_PREV_RATE + i] = rate[i]
        state[S_PREV_VALID] = 1.0
    a = _lowpass_alpha(gains[G_DTERM_HZ], dt)
    al0 = al1 = al2 = 0.0
    rp_sat = state[S_RP_SAT] != 0.0
    yaw_sat = state[S_YAW_SAT] != 0.0
    lim = gains[G_RATE_INT_LIMIT]
    for i in range(3):
        rd = state[S_RATE_DOT + i]
        rd = rd + a * ((rate[i] - state[S_PREV_RATE + i]) / dt - rd)
        state[S_RATE_DOT + i] = rd
        state[S_PREV_RATE + i] = rate[i]
        err = out[O_RATE_SP + i] - rate[i]
        ri = state[S_RATE_INT + i]
        alpha = gains[G_RATE_P + i] * err + ri - gains[G_RATE_D + i] * rd
        if eso_airborne:
            alpha = alpha - state[S_ESO_D + i]
        if integrate:
            e = err
            if (rp_sat and i < 2) or (yaw_sat and i == 2):
                e = 0.0
            state[S_RATE_INT + i] = min(max(ri + gains[G_RATE_I + i] * e * dt, -lim), lim)
        if i == 0:
            al0 = alpha
        elif i == 1:
            al1 = alpha
        else:
            al2 = alpha
    ja0 = j[0, 0] * al0 + j[0, 1] * al1 + j[0, 2] * al2
    ja1 = j[1, 0] * al0 + j[1, 1] * al1 + j[1, 2] * al2
    ja2 = j[2, 0] * al0 + j[2, 1] * al1 + j[2, 2] * al2
    jw0 = j[0, 0] * wx + j[0, 1] * wy + j[0, 2] * wz
    jw1 = j[1, 0] * wx + j[1, 1] * wy + j[1, 2] * wz
    jw2 = j[2, 0] * wx + j[2, 1] * wy + j[2, 2] * wz
    gt0 = wy * jw2 - wz * jw1  # w x J w
    gt1 = wz * jw0 - wx * jw2
    gt2 = wx * jw1 - wy * jw0
    tx = ja0 + wy * jw2 - wz * jw1
    ty = ja1 + wz * jw0 - wx * jw2
    tz = ja2 + wx * jw1 - wy * jw0
    out[O_TORQUE], out[O_TORQUE + 1], out[O_TORQUE + 2] = tx, ty, tz

    # Allocation.
    t_max = gains[G_T_MAX]
    thrust_n = att_sp[A_THRUST_NORM] * gains[G_FULL_THRUST]
    out[O_THRUST_N] = thrust_n
    rp_scale, yaw_scale, _ = allocate(alloc, t_max, tx, ty, tz, thrust_n, thrusts)
    state[S_RP_SAT] = 1.0 if rp_scale < 1.0 else 0.0
    state[S_YAW_SAT] = 1.0 if yaw_scale < 1.0 else 0.0

    # What the observers see as the model input until the next frame: the achieved wrench.
    n = thrusts.shape[0]
    ach = [0.0, 0.0, 0.0, 0.0]
    for r in range(4):
        s = eff[r, 0] * thrusts[0]
        for i in range(1, n):
            s = s + eff[r, i] * thrusts[i]
        ach[r] = s
    b0, b1, b2 = ach[0] - gt0, ach[1] - gt1, ach[2] - gt2
    state[S_ALPHA_APPLIED] = j_inv[0, 0] * b0 + j_inv[0, 1] * b1 + j_inv[0, 2] * b2
    state[S_ALPHA_APPLIED + 1] = j_inv[1, 0] * b0 + j_inv[1, 1] * b1 + j_inv[1, 2] * b2
    state[S_ALPHA_APPLIED + 2] = j_inv[2, 0] * b0 + j_inv[2, 1] * b1 + j_inv[2, 2] * b2
    a_thrust = -ach[3] / gains[G_MASS]
    state[S_ACCEL_APPLIED] = ez_x * a_thrust
    state[S_ACCEL_APPLIED + 1] = ez_y * a_thrust
    state[S_ACCEL_APPLIED + 2] = ez_z * a_thrust + gains[G_GRAVITY]
    state[S_ACCEL_VALID] = 1.0
    for i in range(n):
        motors[i] = math.sqrt(min(1.0, max(0.0, thrusts[i] / t_max)))
