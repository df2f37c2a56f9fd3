"""``CanArmDrive``: the plant's arm drive backed by the byte-faithful device models on their buses.

It implements :class:`atdm_sitl.plant.drives.ArmDrive`. Every physics step the plant calls
:meth:`CanArmDrive.output_torques_n_m` with its four shafts (the base capstans in the atdm variant;
the joint shafts 2 th1, th2, 2 th3, th4 in the serial variant), and the drive, in this order:

1. latches tendon breaks of the plant (``plant.transmission.broken``, atdm) into the devices
   (``set_load_lost``), so the host sees them as alarms (INNFOS alarm word / XM430 hardware error);
2. advances every bus to the end of the step (:meth:`ActuatorRig.advance_buses`): the host's
   requests reach the drives and the replies come back at their exact wire times;
3. steps every device model on its shaft (:meth:`ActuatorRig.step_devices`) and returns the four
   output torques, which the plant applies to the shafts for this step;
4. moves the gripper: the gripper XM430 turns a virtual capstan (rotor through 353.5:1 plus the
   fingers, seen at an 11 mm capstan — our model, the plant's fingers are a MuJoCo position
   actuator), and the plant's finger actuator is commanded to that capstan's opening
   (``phi / k_gripper``, :class:`atdm_sitl.arm.transmission.Transmission`). The servo's shaft
   reading is the fingers' actual opening (``k_gripper * opening``: servo and fingers are one cable
   drive), so an object between the fingers is felt: the servo reads the opening the object leaves
   and stalls there (what a host checks a grasp by); the squeeze itself comes from the finger
   actuator (force-limited to the grip force). Without it the servo read its own free capstan, the
   opening it had driven, and a host could not tell a held object from an empty hand.

Device zero: the INNFOS counter spans +-22.2 rad of capstan, the elbow needs 26.2 rad; the elbow
drive's zero is shifted by ``Transmission.zero_offset_rad`` (see :mod:`atdm_sitl.arm.transmission`). The drive
hands each device ``shaft - zero_offset``; the plant's capstans keep their own zero.

Time: the rig's clock is the drive's; each call advances it by the step's ``dt_s`` (the plant's
physics step), so CAN timestamps are the plant's simulation time as long as the plant is not
reset (a reset restarts the plant's clock, not the buses').

Lockstep with an in-process host (tests, benches): with ``lockstep=True`` every medium's
``advance`` hook steps the plant, so a host driver blocked in ``bus.recv(timeout)`` on a
``can.Bus(interface="atdm_sim", network=drive.rig.network, ...)`` handle lets physics, buses and
devices run until its reply arrives — single-threaded. When something else steps the plant (the
runner, with hosts across socketcand or the ptys), use ``lockstep=False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from atdm_sitl.arm.transmission import GRIPPER_CAPSTAN_RADIUS_M, ROLES, Transmission
from atdm_sitl.can.devices.qdd_ne30 import QddParams
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.errors import UsageError

#: Our choice: viscous loss of the gripper's cable and finger slides seen at its capstan (N m s/rad),
#: the stand-in rig's figure; the fingers' mass at the 11 mm capstan adds m r^2 (~1e-5 kg m^2).
GRIPPER_DAMPING_N_M_S_RAD = 2e-3


#: Serial variant: the link inertia each INNFOS joint drive carries at its shaft (kg m^2), the
#: figures the plant's ideal serial servo assumes (elbow conservative 0.1, wrist 0.01).
SERIAL_LOAD_INERTIA_KG_M2 = {"elbow": 0.1, "wrist_pitch": 0.01, "wrist_yaw": 0.01}
#: Serial variant: velocity-loop bandwidth of a drive tuned for its joint (rad/s). Our choice: a
#: tenth of the 1 kHz loop rate (the capstan-tuned ~600 rad/s loop is unstable on a 60x inertia).
SERIAL_VELOCITY_BANDWIDTH_RAD_S = 100.0


def serial_qdd_params(vehicle) -> dict[str, QddParams]:
    """INNFOS drives retuned for the serial arm's joints (a real drive's P/I registers would be set so).

    The capstan tuning (:class:`QddParams`) expects ~1.6e-3 kg m^2 at the output; a joint drive
    carries the link too. Velocity loop K_p = J w / K_t, K_i = K_p w / 4, position loop w / 4."""
    base = QddParams.from_config(vehicle.qdd)
    out = {}
    for role, load in SERIAL_LOAD_INERTIA_KG_M2.items():
        j = vehicle.reflected_inertia_kg_m2(role) + load
        w = SERIAL_VELOCITY_BANDWIDTH_RAD_S
        kp = j * w / base.torque_constant_n_m_a
        out[role] = replace(base, velocity_kp_a_s_rad=kp, velocity_ki_a_rad=kp * w / 4, position_kp_1_s=w / 4)
    return out


class CanArmDrive:
    """The ATDM arm driven through the CAN/TTL device models (see the module docstring)."""

    def __init__(self, plant, rig: ActuatorRig, *, lockstep: bool = True) -> None:
        """Attach to ``plant`` (sets ``plant.drive``). For the serial variant, build the rig with
        ``qdd_params=serial_qdd_params(vehicle)``."""
        if plant.variant not in ("atdm", "serial"):
            raise UsageError(f"CanArmDrive: unknown plant variant {plant.variant!r}")
        self.plant = plant
        self.rig = rig
        vehicle = plant.vehicle
        self.tr = Transmission.from_vehicle(vehicle)
        # Device zero per shaft: the tendon transmission's motor zero (atdm); the serial joints fit
        # the counters as they are (+-pi/2 of elbow at most).
        self._zero = list(self.tr.zero_offset_rad[:4]) if plant.variant == "atdm" else [0.0] * 4
        self._devices = [rig.devices[r] for r in ROLES]
        self._broken_seen = [False] * 4
        # Gripper: finger actuator and joint, resolved once by name on the plant's public model.
        model = plant.model
        self._grip_act = model.actuator("gripper").id
        self._finger_qpos = int(model.joint("finger_left").qposadr[0])
        self._finger_dof = int(model.joint("finger_left").dofadr[0])
        # The plant's MjData lives as long as the plant (its step kernel keeps the same views).
        self._qpos, self._qvel, self._ctrl = plant.data.qpos, plant.data.qvel, plant.data.ctrl
        self._finger_travel_m = vehicle.gripper.finger_travel_m / 2  # per finger (the plant's convention)
        finger_mass = vehicle.gripper.finger_mass_kg
        self._grip_inertia = (
            vehicle.xm430.rotor_inertia_kg_m2 * vehicle.xm430.gear_ratio**2
            + 2 * finger_mass * GRIPPER_CAPSTAN_RADIUS_M**2
        )
        # The gripper servo reads the fingers (see the module docstring, step 4): capstan rad per metre.
        self._k_grip = self.tr.k_gripper / self._finger_travel_m
        self._grip_phi = self.tr.k_gripper * self.finger_opening()
        self._grip_phi_dot = 0.0
        self.requested_shaft_targets_rad: np.ndarray | None = None
        self.steps = 0
        if lockstep:
            for medium in rig.network.media.values():
                medium.advance = self._advance_plant
        plant.drive = self

    # ------------------------------------------------------------------ ArmDrive
    def set_shaft_targets(self, shaft_angles_rad: np.ndarray) -> None:
        """Recorded only: this drive's targets come over the buses from the host (the plant calls this
        on reset with the start pose, and ``plant.set_arm_targets`` would; neither moves the arm)."""
        self.requested_shaft_targets_rad = np.array(shaft_angles_rad, dtype=float)

    def output_torques_n_m(
        self, dt_s: float, shaft_angles_rad: Sequence[float], shaft_rates_rad_s: Sequence[float]
    ) -> list[float]:
        rig = self.rig
        self._latch_breaks()
        t_ns = rig.now_ns + round(dt_s * 1e9)
        rig.advance_buses(t_ns)
        z = self._zero
        k_grip = self._k_grip
        phi = [
            shaft_angles_rad[0] - z[0],
            shaft_angles_rad[1] - z[1],
            shaft_angles_rad[2] - z[2],
            shaft_angles_rad[3] - z[3],
            k_grip * float(self._qpos[self._finger_qpos]),
        ]
        rates = [
            shaft_rates_rad_s[0],
            shaft_rates_rad_s[1],
            shaft_rates_rad_s[2],
            shaft_rates_rad_s[3],
            k_grip * float(self._qvel[self._finger_dof]),
        ]
        tau = rig.step_devices(dt_s, phi, rates)
        rig.now_ns = t_ns
        self._move_gripper(dt_s, tau[4])
        self.steps += 1
        return tau[:4]

    # ------------------------------------------------------------------ pieces
    def _advance_plant(self, deadline_ns: int) -> None:
        """A medium's hook while an in-process host waits: one physics step of the whole plant."""
        self.plant.step()

    def _latch_breaks(self) -> None:
        tr = self.plant.transmission
        if tr is None:
            return
        b = tr.broken_flags.tolist()  # one read of the latched flags (the CableFlags view reads per item)
        for k in range(4):
            lost = b[2 * k] or b[2 * k + 1]
            if lost != self._broken_seen[k]:
                self._broken_seen[k] = lost
                self._devices[k].set_load_lost(lost)

    def finger_opening(self) -> float:
        """The plant's finger opening in [0, 1] (what the fingers actually do)."""
        return float(self.plant.data.qpos[self._finger_qpos]) / self._finger_travel_m

    def _move_gripper(self, dt_s: float, torque_n_m: float) -> None:
        # Semi-implicit Euler on the virtual gripper capstan (no spring: the fingers slide freely).
        acc = (torque_n_m - GRIPPER_DAMPING_N_M_S_RAD * self._grip_phi_dot) / self._grip_inertia
        self._grip_phi_dot += acc * dt_s
        self._grip_phi += self._grip_phi_dot * dt_s
        k = self.tr.k_gripper
        lo, hi = 0.0, k  # the capstan's travel: opening 0..1 (hard stops of the finger slides)
        if self._grip_phi < lo or self._grip_phi > hi:
            self._grip_phi = min(max(self._grip_phi, lo), hi)
            self._grip_phi_dot = 0.0
        self._ctrl[self._grip_act] = self._grip_phi / k * self._finger_travel_m

    @property
    def gripper_capstan_rad(self) -> float:
        return self._grip_phi

    def device_shaft_rad(self, role: str) -> float:
        """The shaft angle ``role``'s device sees (its zero applied), from the plant's present state."""
        k = ROLES.index(role)
        if k == 4:
            return self.tr.k_gripper * self.finger_opening()
        angles, _ = self.plant.shaft_state()
        return float(angles[k]) - self._zero[k]

    def close(self) -> None:
        for medium in self.rig.network.media.values():
            if medium.advance == self._advance_plant:
                medium.advance = None
