"""The cables of the atdm variant's tension-amplification tendon (TAT) transmission, simulated.

Four base capstans drive the arm through eight cables (docs/model.md §5.8):

========  ===========================  ============================================
DOF       cables                        joint-side path change (th = independent angles)
========  ===========================  ============================================
elbow     agonist / antagonist          -/+ N_e d_e sin(theta/2),  theta = 2 th1
pitch     pitch+ / pitch-               -/+ 2 N_w w cos(phi) sin(theta/2),  phi = th2, theta = 2 th3
yaw       yaw+ / yaw-                   -/+ 2 N_w w sin(phi) sin(theta/2)
roll      roll+ / roll-                 -/+ N_r R_roll th4
========  ===========================  ============================================

A capstan turned by psi reels in R_c psi of the "+" cable and pays out as much of the "-" cable, so
each cable's stretch is ``+/- (R_c psi - dL(th))`` and all stretches vanish together when the joint
sits where the capstan puts it. Tension = pretension + k stretch + c stretch_rate, never below zero
(a cable cannot push: it goes slack), and a cable whose tension exceeds the breaking load is cut for
good (latched: that cable carries nothing from then on, the joint loses that direction of actuation).

**Stiffness.** One cable model for every joint, the one :mod:`atdm_sitl.design.tendons` documents
and the design tool reports: k_cable = EA / free length of that tendon
(:func:`atdm_sitl.arm.transmission.cable_stiffness_n_m`). Wrist and roll
cables have the rate k_cable; an elbow cable's rate is inversely proportional to its length inside
the rolling joint, k_cable * 2R / (2R -/+ d_e sin(theta/2)). The small-deflection joint stiffness of
the simulation is then exactly the design module's formulas (tested within 3 % across the range).

The elbow rolling radius R = 45 mm enters only these tendon equations; the kinematics use the
80 mm axis spacing of the D-H table, as published (docs/paper-inconsistencies.md §2).

**Decoupling.** The wrist and roll cables pass the elbow over the figure-8 decoupling pulley, so
their path lengths do not depend on th1 at all: none of their geometry functions takes th1, and
:meth:`TendonGeometry.path_changes_m <atdm_sitl.arm.tendon_geometry.TendonGeometry.path_changes_m>`
makes that testable.

**Damping.** Steel cable has internal friction the paper does not give; our choice is a loss time
constant of 0.5 ms (c = k * 0.5 ms), a damping ratio of roughly 0.2 at the elbow's ~110 Hz cable mode.

Hot path: :func:`atdm_sitl.plant.step_kernel.tendon_forces` runs every physics step, compiled, on the
cables' parameter vector (:attr:`Cables.params`) and their latched break flags; the plant's per-step
kernel calls it directly and :meth:`Cables.forces` wraps it for everyone else. The geometry (path
changes, their partials, capstan <-> joint angles) is :mod:`atdm_sitl.arm.tendon_geometry`
(:attr:`Cables.geometry`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm.tendon_geometry import TendonGeometry
from atdm_sitl.arm.transmission import cable_stiffness_n_m
from atdm_sitl.plant.step_kernel import PARAM_NAMES, tendon_forces
from atdm_sitl.vehicle.config import VehicleConfig

CABLE_NAMES = ("elbow+", "elbow-", "pitch+", "pitch-", "yaw+", "yaw-", "roll+", "roll-")


class CableFlags(Sequence):
    """The latched break flags, a live list-like view (index, slice, iterate, compare with a list)
    of the bool array the compiled step writes; assigning an item cuts or mends a cable."""

    __slots__ = ("_flags",)

    def __init__(self, flags: np.ndarray) -> None:
        self._flags = flags

    def __len__(self) -> int:
        return len(self._flags)

    def __getitem__(self, index):
        v = self._flags[index]
        return v.tolist() if isinstance(index, slice) else bool(v)

    def __setitem__(self, index, value) -> None:
        self._flags[index] = value

    def __iter__(self):
        return iter(self._flags.tolist())

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and list(self) == list(other)

    def __repr__(self) -> str:
        return repr(list(self))


@dataclass(frozen=True, slots=True)
class TendonForces:
    """One evaluation: generalised forces on th (4, for the independent angles th1..th4, to be
    spread over the coupled hinges by the plant), reaction torques on the capstans (4), tensions (8)."""

    joint_n_m: tuple[float, float, float, float]
    capstan_n_m: tuple[float, float, float, float]
    tensions_n: tuple[float, ...]


class Cables:
    """The eight cables' parameters (from the vehicle file), latched break flags and forces."""

    def __init__(self, vehicle: VehicleConfig) -> None:
        t = vehicle.tendons
        c = vehicle.cable
        self.geometry = TendonGeometry.from_tendons(t)
        self.n_e, self.r_e, self.d_e, self.rc_e = (
            t.elbow.windings,
            t.elbow.rolling_radius_m,
            t.elbow.offset_m,
            t.elbow.capstan_radius_m,
        )
        self.n_w, self.w, self.rc_w = t.wrist.windings, t.wrist.offset_m, t.wrist.capstan_radius_m
        self.n_r, self.r_roll, self.rc_r = (
            t.roll.planetary_ratio,
            t.roll.capstan_radius_m,
            t.roll.drive_capstan_radius_m,
        )
        self.k_elbow_n_m = cable_stiffness_n_m(vehicle, "elbow")
        self.k_wrist_n_m = cable_stiffness_n_m(vehicle, "wrist")
        self.k_roll_n_m = cable_stiffness_n_m(vehicle, "roll")
        self.pretension_n = c.pretension_n
        self.breaking_load_n = c.breaking_load_n
        g = self.geometry
        values = {
            "elbow_m": g.elbow_m,
            "wrist_m": g.wrist_m,
            "roll_m": g.roll_m,
            "rc_e": self.rc_e,
            "rc_w": self.rc_w,
            "rc_r": self.rc_r,
            "rolling_radius_m": self.r_e,
            "d_e": self.d_e,
            "k_elbow_n_m": self.k_elbow_n_m,
            "k_wrist_n_m": self.k_wrist_n_m,
            "k_roll_n_m": self.k_roll_n_m,
            "pretension_n": self.pretension_n,
            "breaking_load_n": self.breaking_load_n,
        }
        #: What :func:`tendon_forces` reads (PARAM_NAMES order) and the flags it latches.
        self.params = np.array([values[name] for name in PARAM_NAMES])
        self.broken_flags = np.zeros(len(CABLE_NAMES), dtype=np.bool_)

    @property
    def broken(self) -> CableFlags:
        """Latched break flags in CABLE_NAMES order (live: reflects every later step)."""
        return CableFlags(self.broken_flags)

    @broken.setter
    def broken(self, flags: Sequence[bool]) -> None:
        self.broken_flags[:] = flags

    def forces(self, th, th_dot, psi, psi_dot, *, latch: bool = True) -> TendonForces:
        """Cable tensions and the generalised forces they exert, for joint state (th, th_dot) and
        capstan state (psi, psi_dot). Latches breaks as a side effect unless ``latch`` is False
        (a readout)."""
        flags = self.broken_flags if latch else self.broken_flags.copy()
        joint, capstan, tensions = tendon_forces(
            self.params, flags, *(np.asarray(v, dtype=float) for v in (th, th_dot, psi, psi_dot))
        )
        return TendonForces(tuple(joint.tolist()), tuple(capstan.tolist()), tuple(tensions.tolist()))

    def reset(self) -> None:
        self.broken_flags[:] = False
