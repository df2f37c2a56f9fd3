"""The flight controller: PX4's multicopter cascade, plus optional disturbance observers.

One :meth:`Controller.update` (every sensor frame, 250 Hz)::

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
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.control.allocation import Allocator, effectiveness_matrix
from atdm_sitl.autopilot.control.model import VehicleModel
from atdm_sitl.autopilot.control.parameters import PARAMS
from atdm_sitl.autopilot.estimation import quaternion as quat
from atdm_sitl.autopilot.interfaces import AUX_COUNT, ControlOutput, EstimatorOutput, ParamReader, Setpoint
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


@dataclass(frozen=True, slots=True)
class _Gains:
    pos_p: np.ndarray
    vel_p: np.ndarray
    vel_i: np.ndarray
    vel_d: np.ndarray
    veld_lp_hz: float
    xy_vel_max: float
    z_vel_max_up: float
    z_vel_max_dn: float
    thr_hover: float
    thr_min: float
    thr_max: float
    tilt_max_rad: float
    att_p: np.ndarray  # roll, pitch, roll-pitch again for yaw (PX4), with yaw_weight separate
    yaw_weight: float
    rate_max: np.ndarray
    rate_p: np.ndarray
    rate_i: np.ndarray
    rate_d: np.ndarray
    dterm_hz: float
    idle: float
    eso: bool
    eso_att_w: float
    eso_pos_w: float

    @classmethod
    def read(cls, p: ParamReader) -> _Gains:
        g = p.get
        roll_p, pitch_p, yaw_p = g("MC_ROLL_P"), g("MC_PITCH_P"), g("MC_YAW_P")
        rp = 0.5 * (roll_p + pitch_p)
        return cls(
            pos_p=np.array([g("MPC_XY_P"), g("MPC_XY_P"), g("MPC_Z_P")]),
            vel_p=np.array([g("MPC_XY_VEL_P_ACC"), g("MPC_XY_VEL_P_ACC"), g("MPC_Z_VEL_P_ACC")]),
            vel_i=np.array([g("MPC_XY_VEL_I_ACC"), g("MPC_XY_VEL_I_ACC"), g("MPC_Z_VEL_I_ACC")]),
            vel_d=np.array([g("MPC_XY_VEL_D_ACC"), g("MPC_XY_VEL_D_ACC"), g("MPC_Z_VEL_D_ACC")]),
            veld_lp_hz=g("MPC_VELD_LP"),
            xy_vel_max=g("MPC_XY_VEL_MAX"), z_vel_max_up=g("MPC_Z_VEL_MAX_UP"), z_vel_max_dn=g("MPC_Z_VEL_MAX_DN"),
            thr_hover=g("MPC_THR_HOVER"), thr_min=g("MPC_THR_MIN"), thr_max=g("MPC_THR_MAX"),
            tilt_max_rad=math.radians(g("MPC_TILTMAX_AIR")),
            # PX4 AttitudeControl::setProportionalGain: yaw weight = yaw gain / roll-pitch gain, and
            # the yaw component of the gain vector becomes the roll-pitch gain.
            att_p=np.array([roll_p, pitch_p, rp]),
            yaw_weight=min(1.0, max(0.0, yaw_p / rp)) if rp > 0 else 0.0,
            rate_max=np.radians([g("MC_ROLLRATE_MAX"), g("MC_PITCHRATE_MAX"), g("MC_YAWRATE_MAX")]),
            rate_p=np.array([g("MC_ROLLRATE_P"), g("MC_PITCHRATE_P"), g("MC_YAWRATE_P")]),
            rate_i=np.array([g("MC_ROLLRATE_I"), g("MC_PITCHRATE_I"), g("MC_YAWRATE_I")]),
            rate_d=np.array([g("MC_ROLLRATE_D"), g("MC_PITCHRATE_D"), g("MC_YAWRATE_D")]),
            dterm_hz=g("MC_DTERM_CUTOFF"),
            idle=g("ATDM_MOT_IDLE"),
            eso=g("ATDM_ESO_EN") >= 0.5,
            eso_att_w=g("ATDM_ESO_ATT_W"),
            eso_pos_w=g("ATDM_ESO_POS_W"),
        )


def _lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def limit_tilt(body_z: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """PX4 ``ControlMath::limitTilt`` about world down (0, 0, 1): body z within max_angle of it."""
    dot = float(body_z[2])
    angle = math.acos(min(1.0, max(-1.0, dot)))
    if angle <= max_angle_rad:
        return body_z
    rejection = body_z - dot * np.array([0.0, 0.0, 1.0])
    norm = float(quat.norm(rejection))
    if norm < 1e-9:
        return np.array([0.0, 0.0, 1.0])
    return math.cos(max_angle_rad) * np.array([0.0, 0.0, 1.0]) + math.sin(max_angle_rad) * rejection / norm


def body_z_to_attitude(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4 ``ControlMath::bodyzToAttitude``: the attitude (quaternion) with this body z axis and yaw."""
    zx, zy, zz = body_z.tolist()
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cx, cy = -math.sin(yaw_rad), math.cos(yaw_rad)  # y_C = (-sin yaw, cos yaw, 0)
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx  # y_C x body_z
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # body_z x body_x
    return quat.from_matrix(np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]]))


def attitude_rate_setpoint(q: np.ndarray, q_sp: np.ndarray, gains: np.ndarray, yaw_weight: float,
                           e_z: np.ndarray | None = None, e_z_d: np.ndarray | None = None) -> np.ndarray:
    """PX4 ``AttitudeControl::update``: body rate setpoint (rad/s) from the attitude error, correcting
    the thrust direction first and the heading with weight ``yaw_weight``. ``e_z``/``e_z_d`` (the body
    z axes of q and q_sp in NED) may be passed when the caller has them."""
    if e_z is None:
        e_z = quat.to_matrix(q)[:, 2]
    if e_z_d is None:
        e_z_d = quat.to_matrix(q_sp)[:, 2]
    qd_red = quat.from_two_vectors(e_z, e_z_d)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        # Thrust directions exactly opposite: the reduced attitude is ill-defined; use the full one.
        qd_red = q_sp
    else:
        qd_red = quat.multiply(qd_red, q)
    q_mix = quat.canonical(quat.multiply(quat.conjugate(qd_red), q_sp))
    w = min(1.0, max(-1.0, float(q_mix[0])))
    z = min(1.0, max(-1.0, float(q_mix[3])))
    qd = quat.multiply(qd_red, np.array([math.cos(yaw_weight * math.acos(w)), 0.0, 0.0,
                                         math.sin(yaw_weight * math.asin(z))]))
    qe = quat.canonical(quat.multiply(quat.conjugate(q), qd))
    return 2.0 * qe[1:] * gains


class _Eso:
    """Per-axis linear extended state observer on dx/dt = u + d (bandwidth w: gains 2w, w^2)."""

    def __init__(self) -> None:
        self.x = np.zeros(3)
        self.d = np.zeros(3)
        self.primed = False

    def reset(self) -> None:
        self.x = np.zeros(3)
        self.d = np.zeros(3)
        self.primed = False

    def track(self, measured: np.ndarray) -> None:
        """Follow the measurement without estimating a disturbance (on the ground)."""
        self.x = measured.copy()
        self.d = np.zeros(3)
        self.primed = True

    def update(self, measured: np.ndarray, model_input: np.ndarray, w: float, dt: float, limit: float,
               frozen: np.ndarray | None = None) -> None:
        if not self.primed:
            self.track(measured)
            return
        e = measured - self.x
        self.x = self.x + dt * (model_input + self.d + 2.0 * w * e)
        d_new = np.minimum(np.maximum(self.d + dt * w * w * e, -limit), limit)
        if frozen is not None:
            d_new = np.where(frozen, self.d, d_new)
        self.d = d_new


class Controller:
    """Implements :class:`atdm_sitl.autopilot.interfaces.Controller`. ``params`` must hold
    :data:`atdm_sitl.autopilot.control.PARAMS` and the navigation limits (MPC_XY_VEL_MAX, ...)."""

    def __init__(self, vehicle: VehicleConfig, params: ParamReader) -> None:
        missing = []
        for name in (*(s.name for s in PARAMS), *NAVIGATION_LIMITS):
            try:
                params.get(name)
            except KeyError:
                missing.append(name)
        if missing:
            raise KeyError(f"controller parameters missing from the store: {', '.join(missing)}")
        self._params = params
        self._version = params.version
        self._g = _Gains.read(params)
        self.model = VehicleModel.from_vehicle(vehicle)
        m = self.model
        self.allocator = Allocator(effectiveness_matrix(m.rotor_positions_frd_m, m.rotor_directions,
                                                        m.moment_coefficient_m), m.max_thrust_n)
        self._inertia = m.inertia_frd_kg_m2
        self._inertia_inv = np.linalg.inv(m.inertia_frd_kg_m2)
        self._full_thrust_n = m.rotor_count * m.max_thrust_n
        self._gravity = m.gravity_m_s2
        self._eso_rot = _Eso()
        self._eso_trans = _Eso()
        self.reset()

    # ------------------------------------------------------------------------------------ readouts
    @property
    def velocity_integrator(self) -> np.ndarray:
        """The velocity loop's integral term (m/s^2, NED)."""
        return self._vel_int.copy()

    @property
    def rate_integrator(self) -> np.ndarray:
        """The rate loop's integral term (rad/s^2, FRD)."""
        return self._rate_int.copy()

    @property
    def disturbance_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """The observers' (rotational rad/s^2 FRD, translational m/s^2 NED) estimates; zero when off."""
        return self._eso_rot.d.copy(), self._eso_trans.d.copy()

    # ------------------------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self._vel_int = np.zeros(3)
        self._rate_int = np.zeros(3)
        self._prev_rate: np.ndarray | None = None
        self._rate_dot = np.zeros(3)
        self._acc_filtered: np.ndarray | None = None
        self._yaw_hold: float | None = None
        self._ground_z: float | None = None
        self._airborne = False
        self._contact_s = 0.0
        self._eso_rot.reset()
        self._eso_trans.reset()
        self._last_alpha_applied = np.zeros(3)
        self._last_accel_applied: np.ndarray | None = None
        self._last_thr_saturated_z = 0  # +1 at max wanting more, -1 at min wanting less
        self._last_xy_limited = False
        self._last_alloc_rp_sat = False
        self._last_alloc_yaw_sat = False
        # Read by tests and logs: the latest internals.
        self.last_attitude_setpoint = np.array([1.0, 0.0, 0.0, 0.0])
        self.last_rate_setpoint = np.zeros(3)
        self.last_torque_frd_n_m = np.zeros(3)
        self.last_thrust_n = 0.0

    def update(self, est: EstimatorOutput, setpoint: Setpoint, dt_s: float) -> ControlOutput:
        if self._params.version != self._version:
            self._version = self._params.version
            self._g = _Gains.read(self._params)
        g = self._g
        dt_s = NOMINAL_DT_S if not dt_s > 0.0 else min(dt_s, MAX_DT_S)
        yaw = est.yaw_rad
        if math.isfinite(setpoint.yaw_rad):
            self._yaw_hold = float(setpoint.yaw_rad)
        elif self._yaw_hold is None:
            self._yaw_hold = yaw
        pos = np.asarray(est.position_ned_m, dtype=float)
        if setpoint.idle_on_ground:
            self.reset()
            self._yaw_hold = float(setpoint.yaw_rad) if math.isfinite(setpoint.yaw_rad) else yaw
            self._ground_z = float(pos[2])
            return ControlOutput(np.full(self.model.rotor_count, g.idle), np.zeros(AUX_COUNT))
        if self._ground_z is None:
            self._ground_z = float(pos[2])
        vel = np.asarray(est.velocity_ned_m_s, dtype=float)
        if not self._airborne and (pos[2] < self._ground_z - AIRBORNE_RISE_M or vel[2] < -AIRBORNE_CLIMB_M_S):
            self._airborne = True
        rate = np.asarray(est.angular_velocity_frd_rad_s, dtype=float)
        rot = quat.to_matrix(est.quat_ned_frd)

        vel_sp = self._velocity_setpoint(pos, setpoint)
        self._ground_contact(pos, vel, vel_sp, setpoint.landing, dt_s)
        self._update_observers(vel, rate, rot, dt_s, setpoint.landing)
        thr_sp = self._velocity_control(vel, vel_sp, np.asarray(est.acceleration_ned_m_s2, dtype=float),
                                        dt_s, setpoint.landing)
        thrust_norm = float(quat.norm(thr_sp))
        body_z = -thr_sp / thrust_norm if thrust_norm > 1e-6 else np.array([0.0, 0.0, 1.0])
        q_sp = body_z_to_attitude(body_z, self._yaw_hold)
        rate_sp = np.minimum(np.maximum(attitude_rate_setpoint(np.asarray(est.quat_ned_frd, dtype=float), q_sp,
                                                               g.att_p, g.yaw_weight, rot[:, 2], body_z),
                                        -g.rate_max), g.rate_max)
        torque = self._rate_control(rate, rate_sp, dt_s)
        thrust_n = thrust_norm * self._full_thrust_n
        alloc = self.allocator.allocate(torque, thrust_n)
        self._last_alloc_rp_sat = alloc.roll_pitch_scale < 1.0
        self._last_alloc_yaw_sat = alloc.yaw_scale < 1.0
        achieved = self.allocator.effectiveness @ alloc.thrusts_n
        # What the observers will see as the model input until the next update.
        self._last_alpha_applied = self._inertia_inv @ (achieved[0:3] - quat.cross(rate, self._inertia @ rate))
        mass = g.thr_hover * self._full_thrust_n / self._gravity  # the mass the thrust mapping assumes
        self._last_accel_applied = rot @ np.array([0.0, 0.0, -achieved[3] / mass]) + np.array([0.0, 0.0, self._gravity])
        self.last_attitude_setpoint = q_sp
        self.last_rate_setpoint = rate_sp
        self.last_torque_frd_n_m = torque
        self.last_thrust_n = thrust_n
        motors = np.sqrt(np.clip(alloc.thrusts_n / self.model.max_thrust_n, 0.0, 1.0))
        return ControlOutput(motors, np.zeros(AUX_COUNT))

    # ------------------------------------------------------------------------------------ loops
    def _ground_contact(self, pos: np.ndarray, vel: np.ndarray, vel_sp: np.ndarray, landing: bool, dt: float) -> None:
        if landing and self._airborne and vel_sp[2] > 0.0 and vel[2] < GROUND_CONTACT_SPEED_FRACTION * vel_sp[2]:
            self._contact_s += dt
        else:
            self._contact_s = 0.0
        if self._contact_s >= GROUND_CONTACT_TIME_S:
            self._airborne = False
            self._ground_z = float(pos[2])
            self._vel_int = np.zeros(3)
            self._rate_int = np.zeros(3)
            self._contact_s = 0.0

    def _update_observers(self, vel: np.ndarray, rate: np.ndarray, rot: np.ndarray, dt: float, landing: bool) -> None:
        g = self._g
        if not (g.eso and self._airborne) or self._last_accel_applied is None:
            self._eso_rot.track(rate)
            self._eso_trans.track(vel)
            return
        self._eso_rot.update(rate, self._last_alpha_applied, g.eso_att_w, dt, ESO_ROT_LIMIT)
        frozen = np.array([False, False, landing])
        self._eso_trans.update(vel, self._last_accel_applied, g.eso_pos_w, dt, ESO_TRANS_LIMIT, frozen)

    def _velocity_setpoint(self, pos: np.ndarray, sp: Setpoint) -> np.ndarray:
        g = self._g
        out = []
        for p_sp, v_ff, p, k in zip(sp.position_ned_m.tolist(), sp.velocity_ned_m_s.tolist(), pos.tolist(),
                                    g.pos_p.tolist()):
            v = k * (p_sp - p) if math.isfinite(p_sp) else 0.0
            out.append(v + v_ff if math.isfinite(v_ff) else v)
        speed_xy = math.hypot(out[0], out[1])
        if speed_xy > g.xy_vel_max:
            out[0] *= g.xy_vel_max / speed_xy
            out[1] *= g.xy_vel_max / speed_xy
        out[2] = min(max(out[2], -g.z_vel_max_up), g.z_vel_max_dn)
        return np.array(out)

    def _velocity_control(self, vel: np.ndarray, vel_sp: np.ndarray, acc_est: np.ndarray, dt: float,
                          landing: bool) -> np.ndarray:
        """PX4 PositionControl::_velocityControl + _accelerationControl; returns the normalised thrust
        vector in NED (|.| = collective thrust / full thrust)."""
        g = self._g
        a_lp = _lowpass_alpha(g.veld_lp_hz, dt)
        self._acc_filtered = acc_est.copy() if self._acc_filtered is None else \
            self._acc_filtered + a_lp * (acc_est - self._acc_filtered)
        vel_err = vel_sp - vel
        acc_sp = g.vel_p * vel_err + self._vel_int - g.vel_d * self._acc_filtered
        if g.eso and self._airborne:
            acc_sp = acc_sp - self._eso_trans.d
        # _accelerationControl
        body_z = np.array([-acc_sp[0], -acc_sp[1], self._gravity])
        body_z /= quat.norm(body_z)
        body_z = limit_tilt(body_z, g.tilt_max_rad)
        collective = acc_sp[2] * (g.thr_hover / self._gravity) - g.thr_hover
        collective /= float(body_z[2])
        collective = min(collective, -g.thr_min)
        thr_sp = body_z * collective
        # Saturation: vertical first, keeping THR_XY_MARGIN of horizontal thrust (PX4).
        thr_xy = thr_sp[0:2].copy()
        xy_norm = float(quat.norm(thr_xy))
        allocated_xy = min(xy_norm, THR_XY_MARGIN)
        z_max = math.sqrt(max(0.0, g.thr_max**2 - allocated_xy**2))
        sat_z = 0
        if thr_sp[2] < -z_max:
            thr_sp[2] = -z_max
            sat_z = 1
        elif -thr_sp[2] <= g.thr_min + 1e-9:
            sat_z = -1
        xy_max = math.sqrt(max(0.0, g.thr_max**2 - thr_sp[2] ** 2))
        xy_limited = False
        if xy_norm > xy_max:
            thr_sp[0:2] = thr_xy * (xy_max / xy_norm)
            xy_limited = True
        # Integrators (PX4: stop the vertical one while its output saturates in the error's direction).
        # With the observers on, their disturbance estimate is the integral action (ADRC); a second
        # integrator would only wind up during manoeuvres and unwind slowly afterwards.
        if self._airborne and not g.eso:
            e = vel_err.copy()
            if (sat_z == 1 and e[2] <= 0.0) or (sat_z == -1 and e[2] >= 0.0) or landing:
                e[2] = 0.0
            if xy_limited or body_z[2] < math.cos(g.tilt_max_rad) + 1e-9:
                e[0:2] = 0.0
            self._vel_int = self._vel_int + e * g.vel_i * dt
            self._vel_int[0:2] = np.clip(self._vel_int[0:2], -VEL_INTEGRATOR_LIMIT_XY, VEL_INTEGRATOR_LIMIT_XY)
            self._vel_int[2] = min(max(self._vel_int[2], -self._gravity), self._gravity)
        return thr_sp

    def _rate_control(self, rate: np.ndarray, rate_sp: np.ndarray, dt: float) -> np.ndarray:
        g = self._g
        if self._prev_rate is None:
            self._prev_rate = rate.copy()
        raw_dot = (rate - self._prev_rate) / dt
        self._prev_rate = rate.copy()
        self._rate_dot = self._rate_dot + _lowpass_alpha(g.dterm_hz, dt) * (raw_dot - self._rate_dot)
        err = rate_sp - rate
        alpha = g.rate_p * err + self._rate_int - g.rate_d * self._rate_dot
        if g.eso and self._airborne:
            alpha = alpha - self._eso_rot.d
        if self._airborne and not g.eso:
            e = err.copy()
            if self._last_alloc_rp_sat:
                e[0:2] = 0.0
            if self._last_alloc_yaw_sat:
                e[2] = 0.0
            self._rate_int = np.clip(self._rate_int + g.rate_i * e * dt, -RATE_INTEGRATOR_LIMIT, RATE_INTEGRATOR_LIMIT)
        return self._inertia @ alpha + quat.cross(rate, self._inertia @ rate)
