"""The arm controller API: joint targets in radians -> motor setpoints through the tendons; joint states back.

It runs on the host, over the host drivers (so over any python-can bus, or the real hardware):
elbow, wrist pitch and wrist yaw on INNFOS drives (position mode, motor revolutions), roll and
gripper on XM430 servos (extended position mode, ticks) through a
:class:`atdm_sitl.can.drivers.dynamixel.DynamixelDriver` when one is given.

Refusals are errors (:class:`atdm_sitl.errors.LimitError`), never silent clips: a target outside
the reachable range (:meth:`Transmission.check_reachable`), or one whose motor position is more
than :data:`MAX_STEP_R` from the present one (the drive would ignore it and alarm 0x0200: send a
trajectory, not a jump). :meth:`ArmController.approach` is that trajectory for a far target: it
steps each drive from its PRESENT position, so it also brings back an arm that sagged or hung
outside its last command while the drives were off.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm.transmission import ROLES, Transmission
from atdm_sitl.can.drivers.innfos import InnfosDriver, MotorState, TensionLimit
from atdm_sitl.can.dynamixel_codec import MODE_CURRENT_POSITION, TICKS_PER_REV
from atdm_sitl.can.innfos_commands import Alarm, Mode
from atdm_sitl.errors import LimitError

#: Largest position step the controller sends to an INNFOS drive in position mode (the drive's rule
#: is 1 R; our margin 0.9 R).
MAX_STEP_R = 0.9
#: ... and the margin approach() keeps (R): an arm in contact is pushed between a reply and the next
#: setpoint, and a 0.9 R step then ended > 1 R away (alarm 0x0200, measured in flight).
APPROACH_WINDOW_R = 0.6
#: Step of :meth:`ArmController.approach` (R): ahead of the present position by at most this, so a
#: drive that moved a little between the reply and the setpoint is still well inside the 1 R rule.
APPROACH_STEP_R = 0.45
#: The gripper servo's Goal Current as a fraction of its Current Limit (see ArmController.configure).
GRIPPER_STALL_CURRENT = 0.6
INNFOS_ROLES = ("elbow", "wrist_pitch", "wrist_yaw")
SERVO_ROLES = ("wrist_roll", "gripper")


class ArmBlockedError(LimitError):
    """The drives did not bring the arm to its target in time: something holds it (a contact, a
    load beyond the current limit)."""


@dataclass(frozen=True, slots=True)
class ArmJointState:
    """q = (th1..th4) in rad, gripper opening in [0, 1], rates, generalised forces, and the bus time."""

    time_s: float
    angles_rad: np.ndarray
    rates_rad_s: np.ndarray
    gripper_opening: float
    joint_forces: np.ndarray  # J^T tau_shaft over the five coordinates
    strand_tension_n: np.ndarray  # per actuator, in ROLES order


def tension_limits(vehicle, transmission: Transmission) -> dict[str, TensionLimit]:
    kt = vehicle.qdd.torque_constant_n_m_a
    return {
        role: TensionLimit(transmission.capstan_radius_m[ROLES.index(role)], vehicle.cable.working_load_n, kt)
        for role in INNFOS_ROLES
    }


class ArmController:
    def __init__(self, vehicle, innfos: dict[str, InnfosDriver], dynamixel=None, *, transmission=None) -> None:
        """``innfos``: role -> the driver of the bus that role's drive is on (several roles may share one).
        ``transmission``: joint space <-> drive shafts, the ATDM's tendons unless given (the serial
        arm's joint drives: :class:`atdm_sitl.arm.serial_shafts.SerialShafts`)."""
        self.tr = transmission or Transmission.from_vehicle(vehicle)
        self.gear = vehicle.qdd.gear_ratio
        self.ids = {a.role: a.device_id for a in vehicle.actuators}
        self.innfos = innfos
        self.dynamixel = dynamixel
        limits = tension_limits(vehicle, self.tr)
        for role in INNFOS_ROLES:
            innfos[role].tension_limits[self.ids[role]] = limits[role]
        self._last: dict[str, MotorState] = {}
        self._sent: dict[str, float] = {}  # the last position setpoint per drive (R)
        self._servo_ticks: dict[str, int] = {}

    def _buses(self) -> dict[int, tuple[InnfosDriver, list[str]]]:
        out: dict[int, tuple[InnfosDriver, list[str]]] = {}
        for role in INNFOS_ROLES:
            drv = self.innfos[role]
            out.setdefault(id(drv), (drv, []))[1].append(role)
        return out

    def configure(self) -> None:
        self._sent.clear()  # the drives start from where they are
        for role in INNFOS_ROLES:
            self.innfos[role].configure(self.ids[role], Mode.POSITION)
        if self.dynamixel is not None:
            self.dynamixel.configure([self.ids["wrist_roll"]])
            # The gripper in current-based position mode (Robotis' mode for grippers): closed on an
            # object it stalls at the object's width with at most GRIPPER_STALL_CURRENT of its
            # current limit, below the XM430's overload threshold (current at the limit, stalled for
            # 1 s), so it can hold for a whole carry and still open afterwards.
            gid = self.ids["gripper"]
            self.dynamixel.configure([gid], mode=MODE_CURRENT_POSITION)
            limit = self.dynamixel.read(gid, "current_limit")
            self.dynamixel.write(gid, "goal_current", max(1, math.floor(GRIPPER_STALL_CURRENT * limit)))
        self.read()

    # ------------------------------------------------------------------ units
    def motor_r(self, phi_rad: float) -> float:
        return phi_rad * self.gear / (2 * math.pi)

    def _phi_from_motor(self, s: MotorState) -> tuple[float, float]:
        k = 2 * math.pi / self.gear
        return s.position_r * k, s.velocity_rpm / 60.0 * k

    # ------------------------------------------------------------------ commands
    def command(self, q) -> ArmJointState:
        """Send joint targets (th1..th4, gripper opening) and return the joint state read in the same cycle."""
        q = np.asarray(q, dtype=float)
        targets, phi = self._targets(q)
        for role, r in targets.items():
            last = self._last.get(role)
            if last is not None and abs(r - last.position_r) > MAX_STEP_R:
                raise LimitError(
                    f"arm target refused: {role} would step {r - last.position_r:+.2f} motor "
                    f"revolutions (> {MAX_STEP_R} R; the drive ignores steps > 1 R): send a trajectory"
                )
        self._set_servos(phi)
        self._cycle(targets)
        return self._state()

    def approach(self, q, *, timeout_s: float, step_r: float = APPROACH_STEP_R) -> ArmJointState:
        """Bring the arm to q however far its drives are from it; the joint state at the end.

        The servos (roll, gripper) get their target at once (they have no step rule). Each INNFOS
        drive is sent at most ``step_r`` ahead of its PRESENT position (from the previous cycle's
        reply; read first when none), cycle after cycle (the CAN round trip paces them), until every
        drive's target is safe; then the target itself. So a far target (a recovered, sagged arm; a
        branch change) is a trajectory, never a refused jump.

        Safe: between the reply and the setpoint's arrival the drive keeps moving towards its
        previous setpoint, so it may be anywhere between its reported position and that setpoint. A
        setpoint counts as safe only within APPROACH_WINDOW_R of both ends; a setpoint 0.9 R from the
        reported position but against the motion ended > 1 R away, the drive latched alarm 0x0200
        and went limp (measured in flight: the arm sagged onto the object).
        :class:`ArmBlockedError` when that takes longer than ``timeout_s`` (wall clock: something
        holds the arm); LimitError for an unreachable target."""
        if not 0 < step_r <= MAX_STEP_R:
            raise ValueError(f"step_r must be in (0, {MAX_STEP_R}], got {step_r}")
        q = np.asarray(q, dtype=float)
        targets, phi = self._targets(q)
        self._set_servos(phi)
        if any(r not in self._last for r in INNFOS_ROLES):
            self.read()
        deadline = time.monotonic() + timeout_s
        cleared = False
        while True:
            window = {r: self._safe_window(r) for r in INNFOS_ROLES}
            if all(lo <= targets[r] <= hi for r, (lo, hi) in window.items()):
                break
            if time.monotonic() > deadline and not cleared:
                # A drive that latched "step too big" (it was pushed away from its setpoint between a
                # reply and the next setpoint: an arm in contact, measured in flight) is limp: clear
                # the alarm once (the drive then holds where it is) and go on from there.
                cleared = True
                stepped = [r for r in INNFOS_ROLES if self.innfos[r].read_alarms(self.ids[r]) == Alarm.POSITION_STEP]
                for r in stepped:
                    self.innfos[r].clear_alarms(self.ids[r])
                    self._sent.pop(r, None)
                if stepped:
                    self.read()
                    deadline = time.monotonic() + timeout_s
                    continue
            if time.monotonic() > deadline:
                # Name the alarms of the drives still outside their window: a blocked drive has none,
                # one that alarmed (and so went limp) says why.
                alarms = {
                    r: self.innfos[r].read_alarms(self.ids[r])
                    for r, (lo, hi) in window.items()
                    if not lo <= targets[r] <= hi
                }
                raise ArmBlockedError(
                    f"the arm did not reach {np.round(q, 3).tolist()} within {timeout_s:g} s (motors at "
                    f"{[round(self._last[r].position_r, 2) for r in INNFOS_ROLES]} R, targets "
                    f"{[round(targets[r], 2) for r in INNFOS_ROLES]} R; alarms "
                    f"{ {r: repr(a) for r, a in alarms.items()} })"
                )
            steps = {}
            for r, (lo, hi) in window.items():
                present = self._last[r].position_r
                step = present + max(-step_r, min(step_r, targets[r] - present))
                steps[r] = max(lo, min(hi, step))
            self._cycle(steps)
        self._cycle(targets)
        return self._state()

    def _safe_window(self, role: str) -> tuple[float, float]:
        """Setpoints (R) within APPROACH_WINDOW_R of the drive's reported position AND of its last setpoint
        (it is somewhere between the two when the next setpoint arrives)."""
        present = self._last[role].position_r
        sent = self._sent.get(role, present)
        return max(present, sent) - APPROACH_WINDOW_R, min(present, sent) + APPROACH_WINDOW_R

    def lag_r(self, q) -> float:
        """How far (motor R) the INNFOS drive furthest from q's motor positions is, per the last replies."""
        targets, _ = self._targets(np.asarray(q, dtype=float))
        return max(abs(targets[r] - self._last[r].position_r) for r in INNFOS_ROLES)

    def _targets(self, q: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        why = self.tr.check_reachable(q)
        if why is not None:
            raise LimitError(f"arm target refused: {why}")
        phi = self.tr.capstan_angles(q)
        return {role: self.motor_r(phi[ROLES.index(role)]) for role in INNFOS_ROLES}, phi

    def _set_servos(self, phi: np.ndarray) -> None:
        if self.dynamixel is not None:
            ticks = {self.ids[r]: round(phi[ROLES.index(r)] * TICKS_PER_REV / (2 * math.pi)) for r in SERVO_ROLES}
            self.dynamixel.set_positions(ticks)

    def _cycle(self, targets: dict[str, float]) -> None:
        # Start every bus's cycle before waiting on any, so the buses run in parallel.
        started = [
            (drv, roles, drv.cycle_begin({self.ids[r]: targets[r] for r in roles}))
            for drv, roles in self._buses().values()
        ]
        for drv, roles, pending in started:
            states = drv.cycle_finish(pending)
            for r in roles:
                self._last[r] = states[self.ids[r]]
                self._sent[r] = targets[r]

    def read(self) -> ArmJointState:
        for drv, roles in self._buses().values():
            states = drv.read_cvps([self.ids[r] for r in roles])
            for r in roles:
                self._last[r] = states[self.ids[r]]
        return self._state()

    def _state(self) -> ArmJointState:
        phi = np.zeros(5)
        phi_dot = np.zeros(5)
        tau = np.zeros(5)
        t = 0.0
        kt = None
        for role in INNFOS_ROLES:
            s = self._last[role]
            i = ROLES.index(role)
            phi[i], phi_dot[i] = self._phi_from_motor(s)
            drv = self.innfos[role]
            kt = drv.tension_limits[self.ids[role]].torque_constant_n_m_a
            tau[i] = s.current_a * kt
            t = max(t, s.time_s)
        if self.dynamixel is not None:
            servo = self.dynamixel.read_states([self.ids[r] for r in SERVO_ROLES])
            for r in SERVO_ROLES:
                i = ROLES.index(r)
                st = servo[self.ids[r]]
                phi[i] = st.position_ticks * 2 * math.pi / TICKS_PER_REV
                phi_dot[i] = st.velocity_rad_s
                tau[i] = st.torque_n_m
        else:
            phi[3:] = -np.asarray(self.tr.zero_offset_rad)[3:]
        q = self.tr.joint_angles(phi)
        qd = self.tr.joint_rates(q, phi_dot)
        return ArmJointState(t, q[:4], qd[:4], float(q[4]), self.tr.joint_forces(q, tau), self.tr.strand_tension_n(tau))
