"""The flight controller: PX4's multicopter cascade, plus optional disturbance observers.

One :meth:`Controller.update` per sensor frame (250 Hz), or its two halves: :meth:`~Controller.update_position`
and :meth:`~Controller.update_attitude`, which the app runs on either side of its reply. The position
and velocity loops (down to the attitude setpoint) run only on frames where the estimator's filter
updated (``EstimatorOutput.local_position_updated``, 125 Hz), as PX4's mc_pos_control runs on
vehicle_local_position updates; attitude, rate, observers and allocation run on every frame (PX4's
mc_att_control and mc_rate_control run on every vehicle_attitude / gyro update, toward the latest
attitude setpoint)::

    position P            v_sp = MPC_*_P (p_sp - p) + v_ff            (per axis; NaN rules below)
    velocity PID          a_sp = K_p e_v + int(K_i e_v) - K_d a_filtered  [- d_trans]
    acceleration->thrust  PX4 _accelerationControl: body z from (-a_x, -a_y, g), tilt limit,
                          collective from MPC_THR_HOVER, vertical-first thrust saturation
    thrust + yaw->attitude PX4 bodyzToAttitude
    attitude P            PX4 AttitudeControl (reduced attitude first, yaw weighted by MC_YAW_P)
    rate PID              alpha = K_p e_w + int(K_i e_w) - K_d dw/dt   [- d_rot]; tau = J alpha + w x J w
    allocation            pseudo-inverse with roll/pitch priority (:mod:`.allocation`)
    motors                u = sqrt(T_i / T_max): the plant's thrust is k_f omega^2 with omega linear
                          in u (PX4's THR_MDL_FAC = 1 does the same inversion)

Setpoint semantics (:class:`~atdm_sitl.autopilot.interfaces.Setpoint`): on an axis with a finite
position the velocity setpoint is P on the position error plus the velocity feed-forward (if
finite); NaN position and finite velocity is velocity control; both NaN holds zero velocity.
``yaw_rad`` NaN holds the heading latched when it became NaN. ``idle_on_ground``: motors at
ATDM_MOT_IDLE and every integrator/observer reset. ``landing``: the vertical integrator and
vertical disturbance estimate are frozen (no wind-up against the ground).

Integrators and observers only run once the vehicle is AIRBORNE (risen 0.2 m above where it was
when the controller last idled, or climbing faster than 0.3 m/s), and stop again at touchdown
(landing, descending at under 30 % of the commanded speed for 0.5 s): on the ground the ground's
reaction would wind them up (PX4 freezes them while its land detector says "maybe landed").

Disturbance observers (ATDM_ESO_EN = 1, the default): linear extended state observers (Han's ADRC;
Gao 2003's bandwidth parameterisation: both observer poles at -w, gains 2 w and w^2) on the two
first-order layers the cascade closes, each extended by a disturbance state:

    rotational:    dw/dt = J^-1 (tau - w x J w) + d_rot      (tau: the allocated torque)
    translational: dv/dt = R (0, 0, -T / m) + g + d_trans     (T: the allocated collective thrust)

The estimates d_rot and d_trans are subtracted from the rate and velocity loops' outputs (and replace
the loops' integrators, which are off while the observers run); the arm's reaction wrench on the
UAV is exactly such a disturbance. The observers use the commanded (allocated) rotor thrusts, so
the 12.5 ms motor lag appears to them as a small transient disturbance.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.autopilot.control import kernel as kn
from atdm_sitl.autopilot.control.allocation import Allocator, effectiveness_matrix
from atdm_sitl.autopilot.control.control_math import body_z_to_attitude_components, limit_tilt_components, lowpass_alpha
from atdm_sitl.autopilot.control.eso import ExtendedStateObserver
from atdm_sitl.autopilot.control.gains import ControllerGains
from atdm_sitl.autopilot.control.model import VehicleModel
from atdm_sitl.autopilot.control.parameters import PARAMS
from atdm_sitl.autopilot.interfaces import (
    AUX_COUNT,
    ControlOutput,
    EstimatorOutput,
    ParamReader,
    Setpoint,
    require_params,
)
from atdm_sitl.vehicle.config import VehicleConfig

#: Read from the navigation parameters (declared there; PX4 names).
NAVIGATION_LIMITS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")
#: Airborne detection (see the module docstring).
AIRBORNE_RISE_M = 0.2
AIRBORNE_CLIMB_M_S = 0.3
#: Touchdown while landing: descending at under 30 % of the commanded speed for 0.5 s means the
#: ground holds the vehicle (PX4's land detector "ground contact" stage); integrators and observers
#: then stop, as before take-off, so they do not wind up during the commander's landing detection.
GROUND_CONTACT_SPEED_FRACTION = 0.3
GROUND_CONTACT_TIME_S = 0.5
#: PX4 MPC_THR_XY_MARG: horizontal thrust kept in reserve when the vertical axis saturates.
THR_XY_MARGIN = 0.3
#: Rate integrator limit (rad/s^2): about a third of the roll authority of the hexa
#: (3 rotors x 20 N x 0.35 m / 0.2 kg m^2 ~ 100 rad/s^2), like PX4's MC_RR_INT_LIM = 0.3.
RATE_INTEGRATOR_LIMIT = 30.0
#: Velocity integrator limits (m/s^2): PX4 limits the vertical one to g; ours also the horizontal
#: one to the acceleration of a 17 deg tilt, ample for wind and the arm's COM offset.
VEL_INTEGRATOR_LIMIT_XY = 3.0
#: Observer output limits: rotational (rad/s^2) as the integrator; translational (m/s^2) as above.
ESO_ROT_LIMIT = 30.0
ESO_TRANS_LIMIT = 3.0
#: The step used when the caller's dt is not usable (the app's first frame reports 0) and the cap for
#: stalls (s): one IMU period, and the estimator's own cap.
NOMINAL_DT_S = 0.004
MAX_DT_S = 0.05


class _KernelVector:
    """A read-only attribute: a copy of the 3-vector at ``start`` of one of the compiled loops' flat
    arrays (the instance attribute ``array``)."""

    def __init__(self, array: str, start: int, doc: str) -> None:
        self.array, self.start, self.__doc__ = array, start, doc

    @staticmethod
    def read(values: np.ndarray, start: int) -> np.ndarray:
        return values[start : start + 3].copy()

    def __get__(self, obj: object, owner: type | None = None) -> np.ndarray:
        return self.read(getattr(obj, self.array), self.start)


def _frame_dt_s(dt_s: float) -> float:
    """A frame's dt as the loops use it: the nominal IMU period for a first or bad one, at most MAX_DT_S."""
    return NOMINAL_DT_S if not dt_s > 0.0 else min(dt_s, MAX_DT_S)


class Controller:
    """Implements :class:`atdm_sitl.autopilot.interfaces.Controller`. ``params`` must hold
    :data:`atdm_sitl.autopilot.control.PARAMS` and the navigation limits (MPC_XY_VEL_MAX, ...).

    The hot path (every frame) is scalar Python arithmetic on floats and tuples: the 3-vectors and the
    6 x 4 allocation are too small for numpy's per-call overhead to pay off."""

    def __init__(self, vehicle: VehicleConfig, params: ParamReader) -> None:
        require_params(params, (*(s.name for s in PARAMS), *NAVIGATION_LIMITS), "controller")
        self._params = params
        self._version = params.version
        self.model = VehicleModel.from_vehicle(vehicle)
        m = self.model
        self.allocator = Allocator(
            effectiveness_matrix(m.rotor_positions_frd_m, m.rotor_directions, m.moment_coefficient_m), m.max_thrust_n
        )
        self._inertia = m.inertia_frd_kg_m2
        self._inertia_inv = np.linalg.inv(m.inertia_frd_kg_m2)
        self._full_thrust_n = m.rotor_count * m.max_thrust_n
        self._gravity = m.gravity_m_s2
        # The compiled per-frame path's constant arrays (:mod:`.kernel`), C-contiguous float64.
        self._k_j = np.ascontiguousarray(self._inertia, dtype=float)
        self._k_j_inv = np.ascontiguousarray(self._inertia_inv, dtype=float)
        self._k_alloc = np.ascontiguousarray(self.allocator.allocation, dtype=float)
        self._k_eff = np.ascontiguousarray(self.allocator.effectiveness, dtype=float)
        self._k_state = np.zeros(kn.STATE_SIZE)
        self._k_att_sp = np.zeros(kn.ATT_SP_SIZE)
        self._k_out = np.zeros(kn.OUT_SIZE)
        self._k_thrusts = np.zeros(m.rotor_count)
        self._read_gains()
        self._eso_trans = ExtendedStateObserver()
        self._no_aux = np.zeros(AUX_COUNT)
        self._no_aux.flags.writeable = False  # shared by every output
        # Compile (or load from numba's cache) now, not at the first armed frame, where it would
        # stall the lockstep for up to seconds.
        kn.attitude_rate_step(
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            NOMINAL_DT_S,
            self._k_att_sp,
            self._k_gains,
            self._k_j,
            self._k_j_inv,
            self._k_alloc,
            self._k_eff,
            False,
            False,
            False,
            self._k_state,
            self._k_thrusts,
            np.empty(m.rotor_count),
            self._k_out,
        )
        self.reset()

    def _read_gains(self) -> None:
        g = self._g = ControllerGains.read(self._params)
        # Scalar copies for the hot path.
        self._pos_p = tuple(g.pos_p.tolist())
        self._vel_p = tuple(g.vel_p.tolist())
        self._vel_i = tuple(g.vel_i.tolist())
        self._vel_d = tuple(g.vel_d.tolist())
        k = np.zeros(kn.GAINS_SIZE)
        k[kn.G_ATT_P : kn.G_ATT_P + 3] = g.att_p
        k[kn.G_YAW_WEIGHT] = g.yaw_weight
        k[kn.G_RATE_MAX : kn.G_RATE_MAX + 3] = g.rate_max
        k[kn.G_RATE_P : kn.G_RATE_P + 3] = g.rate_p
        k[kn.G_RATE_I : kn.G_RATE_I + 3] = g.rate_i
        k[kn.G_RATE_D : kn.G_RATE_D + 3] = g.rate_d
        k[kn.G_DTERM_HZ] = g.dterm_hz
        k[kn.G_ESO_W] = g.eso_att_w
        k[kn.G_T_MAX] = self.model.max_thrust_n
        k[kn.G_FULL_THRUST] = self._full_thrust_n
        k[kn.G_MASS] = g.thr_hover * self._full_thrust_n / self._gravity  # the mass the thrust mapping assumes
        k[kn.G_GRAVITY] = self._gravity
        k[kn.G_ESO_LIMIT] = ESO_ROT_LIMIT
        k[kn.G_RATE_INT_LIMIT] = RATE_INTEGRATOR_LIMIT
        self._k_gains = k

    # ------------------------------------------------------------------------------------ readouts
    # Read by tests and logs: the loops' internals, copies of the latest values.
    rate_integrator = _KernelVector("_k_state", kn.S_RATE_INT, "The rate loop's integral term (rad/s^2, FRD).")
    last_rate_setpoint = _KernelVector("_k_out", kn.O_RATE_SP, "The rate setpoint (rad/s, FRD).")
    last_torque_frd_n_m = _KernelVector("_k_out", kn.O_TORQUE, "The torque demand (N m, FRD).")

    @property
    def velocity_integrator(self) -> np.ndarray:
        """The velocity loop's integral term (m/s^2, NED)."""
        return np.array(self._vel_int)

    @property
    def disturbance_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """The observers' (rotational rad/s^2 FRD, translational m/s^2 NED) estimates; zero when off."""
        return _KernelVector.read(self._k_state, kn.S_ESO_D), np.array(self._eso_trans.d)

    @property
    def last_attitude_setpoint(self) -> np.ndarray:
        return np.array(self._q_sp)

    @property
    def last_thrust_n(self) -> float:
        return float(self._k_out[kn.O_THRUST_N])

    # ------------------------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._acc_filtered: list | None = None
        self._yaw_hold: float | None = None
        self._ground_z: float | None = None
        self._airborne = False
        self._contact_s = 0.0
        self._eso_trans.reset()
        # The per-frame path's state (rotational observer, rate loop, the observers' model inputs,
        # the last allocation's saturation), zero = reset; see :mod:`.kernel`.
        self._k_state[:] = 0.0
        self._k_out[:] = 0.0
        # The position loop's output, held between its updates, and when it last ran (us).
        self._thr_sp: tuple | None = None
        self._q_sp: tuple = (1.0, 0.0, 0.0, 0.0)
        self._body_z_sp = (0.0, 0.0, 1.0)
        self._pos_dt_s = 0.0
        self._idle = False  # the last update_position's setpoint was idle_on_ground

    def update(self, est: EstimatorOutput, setpoint: Setpoint, dt_s: float) -> ControlOutput:
        """One frame of the whole cascade: :meth:`update_position` then :meth:`update_attitude`."""
        self.update_position(est, setpoint, dt_s)
        return self.update_attitude(est, dt_s)

    def update_position(self, est: EstimatorOutput, setpoint: Setpoint, dt_s: float) -> None:
        """The frame's outer part: idle/airborne logic and, on local-position updates, the position and
        velocity loops down to the attitude and thrust setpoint that :meth:`update_attitude` tracks
        (PX4 mc_pos_control publishing vehicle_attitude_setpoint). Call once per frame."""
        self._refresh_gains()
        dt_s = _frame_dt_s(dt_s)
        sp_yaw = setpoint.yaw_rad
        yaw_changed = False
        if math.isfinite(sp_yaw):
            yaw_changed = sp_yaw != self._yaw_hold
            self._yaw_hold = float(sp_yaw)
        elif self._yaw_hold is None:
            self._yaw_hold = est.yaw_rad
        pos = est.position_ned_m.tolist()
        if setpoint.idle_on_ground:
            self.reset()
            self._yaw_hold = float(sp_yaw) if math.isfinite(sp_yaw) else est.yaw_rad
            self._ground_z = pos[2]
            self._idle = True
            return
        self._idle = False
        if self._ground_z is None:
            self._ground_z = pos[2]
        vel = est.velocity_ned_m_s.tolist()
        if not self._airborne and (pos[2] < self._ground_z - AIRBORNE_RISE_M or vel[2] < -AIRBORNE_CLIMB_M_S):
            self._airborne = True

        # Position and velocity loops: on the estimator's local-position updates (PX4 mc_pos_control).
        # The loop's step is the sum of the frames' dt since it last ran (the callers' clock).
        self._pos_dt_s = min(self._pos_dt_s + dt_s, MAX_DT_S)
        if est.local_position_updated or self._thr_sp is None:
            pos_dt = self._pos_dt_s
            self._pos_dt_s = 0.0
            vel_sp = self._velocity_setpoint(pos, setpoint)
            self._ground_contact(pos, vel, vel_sp, setpoint.landing, pos_dt)
            self._update_trans_observer(vel, pos_dt, setpoint.landing)
            self._thr_sp = self._velocity_control(
                vel, vel_sp, est.acceleration_ned_m_s2.tolist(), pos_dt, setpoint.landing
            )
            yaw_changed = True
        if yaw_changed:
            tx, ty, tz = self._thr_sp
            n = math.sqrt(tx * tx + ty * ty + tz * tz)
            self._body_z_sp = (-tx / n, -ty / n, -tz / n) if n > 1e-6 else (0.0, 0.0, 1.0)
            self._q_sp = body_z_to_attitude_components(*self._body_z_sp, self._yaw_hold)
            self._k_att_sp[:] = (*self._q_sp, *self._body_z_sp, n)

    def update_attitude(self, est: EstimatorOutput, dt_s: float) -> ControlOutput:
        """The frame's inner part, on the gyro sample: attitude and rate loops, rotational observer,
        allocation and motors, toward the last :meth:`update_position`'s setpoint (PX4 mc_att_control
        and mc_rate_control). Idle motors before the first :meth:`update_position` after a reset."""
        self._refresh_gains()
        g = self._g
        if self._idle or self._thr_sp is None:
            return ControlOutput(np.full(self.model.rotor_count, g.idle), np.zeros(AUX_COUNT))
        dt_s = _frame_dt_s(dt_s)
        # Attitude and rate loops, observer, allocation, motors: compiled (:mod:`.kernel`).
        airborne = self._airborne
        state = self._k_state
        motors = np.empty(self.model.rotor_count)
        kn.attitude_rate_step(
            est.quat_ned_frd,
            est.angular_velocity_frd_rad_s,
            dt_s,
            self._k_att_sp,
            self._k_gains,
            self._k_j,
            self._k_j_inv,
            self._k_alloc,
            self._k_eff,
            g.eso and airborne and state[kn.S_ACCEL_VALID] != 0.0,
            g.eso and airborne,
            airborne and not g.eso,
            state,
            self._k_thrusts,
            motors,
            self._k_out,
        )
        return ControlOutput(motors, self._no_aux)

    def _refresh_gains(self) -> None:
        if self._params.version != self._version:
            self._version = self._params.version
            self._read_gains()

    # ------------------------------------------------------------------------------------ loops
    def _ground_contact(self, pos: list, vel: list, vel_sp: list, landing: bool, dt: float) -> None:
        if landing and self._airborne and vel_sp[2] > 0.0 and vel[2] < GROUND_CONTACT_SPEED_FRACTION * vel_sp[2]:
            self._contact_s += dt
        else:
            self._contact_s = 0.0
        if self._contact_s >= GROUND_CONTACT_TIME_S:
            self._airborne = False
            self._ground_z = pos[2]
            self._vel_int = [0.0, 0.0, 0.0]
            self._k_state[kn.S_RATE_INT : kn.S_RATE_INT + 3] = 0.0
            self._contact_s = 0.0

    def _update_trans_observer(self, vel: list, dt: float, landing: bool) -> None:
        state = self._k_state
        if not (self._g.eso and self._airborne and state[kn.S_ACCEL_VALID] != 0.0):
            self._eso_trans.track(vel)
            return
        accel_applied = state[kn.S_ACCEL_APPLIED : kn.S_ACCEL_APPLIED + 3].tolist()
        self._eso_trans.update(vel, accel_applied, self._g.eso_pos_w, dt, ESO_TRANS_LIMIT, (False, False, landing))

    def _velocity_setpoint(self, pos: list, sp: Setpoint) -> list:
        g = self._g
        out = []
        for p_sp, v_ff, p, k in zip(sp.position_ned_m.tolist(), sp.velocity_ned_m_s.tolist(), pos, self._pos_p):
            v = k * (p_sp - p) if math.isfinite(p_sp) else 0.0
            out.append(v + v_ff if math.isfinite(v_ff) else v)
        speed_xy = math.hypot(out[0], out[1])
        if speed_xy > g.xy_vel_max:
            out[0] *= g.xy_vel_max / speed_xy
            out[1] *= g.xy_vel_max / speed_xy
        out[2] = min(max(out[2], -g.z_vel_max_up), g.z_vel_max_dn)
        return out

    def _velocity_control(self, vel: list, vel_sp: list, acc_est: list, dt: float, landing: bool) -> tuple:
        """PX4 PositionControl::_velocityControl + _accelerationControl; returns the normalised thrust
        vector in NED (|.| = collective thrust / full thrust)."""
        g = self._g
        a_lp = lowpass_alpha(g.veld_lp_hz, dt)
        if self._acc_filtered is None:
            self._acc_filtered = list(acc_est)
        else:
            af = self._acc_filtered
            self._acc_filtered = [af[i] + a_lp * (acc_est[i] - af[i]) for i in range(3)]
        af = self._acc_filtered
        vel_err = [vel_sp[i] - vel[i] for i in range(3)]
        acc_sp = [self._vel_p[i] * vel_err[i] + self._vel_int[i] - self._vel_d[i] * af[i] for i in range(3)]
        if g.eso and self._airborne:
            d = self._eso_trans.d
            acc_sp = [acc_sp[i] - d[i] for i in range(3)]
        # _accelerationControl
        bx, by, bz = -acc_sp[0], -acc_sp[1], self._gravity
        n = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = limit_tilt_components(bx / n, by / n, bz / n, g.tilt_max_rad)
        collective = acc_sp[2] * (g.thr_hover / self._gravity) - g.thr_hover
        collective /= bz
        collective = min(collective, -g.thr_min)
        tx, ty, tz = bx * collective, by * collective, bz * collective
        # Saturation: vertical first, keeping THR_XY_MARGIN of horizontal thrust (PX4).
        xy_norm = math.hypot(tx, ty)
        allocated_xy = min(xy_norm, THR_XY_MARGIN)
        z_max = math.sqrt(max(0.0, g.thr_max**2 - allocated_xy**2))
        sat_z = 0
        if tz < -z_max:
            tz = -z_max
            sat_z = 1
        elif -tz <= g.thr_min + 1e-9:
            sat_z = -1
        xy_max = math.sqrt(max(0.0, g.thr_max**2 - tz**2))
        xy_limited = False
        if xy_norm > xy_max:
            tx, ty = tx * (xy_max / xy_norm), ty * (xy_max / xy_norm)
            xy_limited = True
        # Integrators (PX4: stop the vertical one while its output saturates in the error's direction).
        # With the observers on, their disturbance estimate is the integral action (ADRC); a second
        # integrator would only wind up during manoeuvres and unwind slowly afterwards.
        if self._airborne and not g.eso:
            e = list(vel_err)
            if (sat_z == 1 and e[2] <= 0.0) or (sat_z == -1 and e[2] >= 0.0) or landing:
                e[2] = 0.0
            if xy_limited or bz < math.cos(g.tilt_max_rad) + 1e-9:
                e[0] = e[1] = 0.0
            vi = [self._vel_int[i] + e[i] * self._vel_i[i] * dt for i in range(3)]
            lim = VEL_INTEGRATOR_LIMIT_XY
            self._vel_int = [
                min(max(vi[0], -lim), lim),
                min(max(vi[1], -lim), lim),
                min(max(vi[2], -self._gravity), self._gravity),
            ]
        return (tx, ty, tz)
