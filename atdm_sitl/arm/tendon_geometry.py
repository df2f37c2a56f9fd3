"""Joint angles <-> cable path changes <-> capstan angles of the ATDM's tendon transmission. Pure.

The one place these formulas are written (docs/model.md §5, ``[tendons.*]`` of the vehicle file): the
plant's cable simulation (:mod:`atdm_sitl.plant.cables`, also inside its compiled per-step kernel),
the joint <-> actuator map of the CAN arm (:mod:`atdm_sitl.arm.transmission`) and the design tool's
tendon lengths (:mod:`atdm_sitl.design.tendons`) all call them.

With ``th`` the four independent angles of the kinematics (elbow angle 2 th1, wrist bending direction
th2 and bending angle 2 th3, roll th4), the joint-side path change dL of each driven DOF is

========  ==========================  ==============================
DOF       dL (m)                      factor (m)
========  ==========================  ==============================
elbow     E sin(th1)                  E = N_e d_e   (``elbow_m``)
pitch     W cos(th2) sin(th3)         W = 2 N_w w   (``wrist_m``)
yaw       W sin(th2) sin(th3)
roll      R th4                       R = N_r R_roll (``roll_m``)
========  ==========================  ==============================

A positive dL shortens the DOF's '+' cable and lengthens its '-' cable by as much. The capstan
(output-shaft) angle that reels exactly that in is ``psi = dL / r_capstan`` (elbow and wrist: their
base capstans; roll: the XM430's drive capstan).

The elementwise functions take floats or numpy arrays (the design tool evaluates them over grids) and
use only what numba compiles too: the plant's per-step kernel (:mod:`atdm_sitl.plant.step_kernel`)
compiles these very functions, so this module itself needs no numba (the CAN host side and the design
tool import it without paying numba's start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.vehicle.config import (
    ElbowTendonConfig,
    RollTendonConfig,
    TendonsConfig,
    WristTendonConfig,
)


def elbow_factor_m(tendon: ElbowTendonConfig) -> float:
    """E = N_e d_e: N_e windings on the rolling pair, offset d_e of the cable from the rolling line."""
    return tendon.windings * tendon.offset_m


def wrist_factor_m(tendon: WristTendonConfig) -> float:
    """W = 2 N_w w: N_w windings, cable offset w from the wrist's centre line, both sides of the bend."""
    return 2 * tendon.windings * tendon.offset_m


def roll_factor_m(tendon: RollTendonConfig) -> float:
    """R = N_r R_roll: the roll capstan (radius R_roll) turns N_r times the joint (planetary stage)."""
    return tendon.planetary_ratio * tendon.capstan_radius_m


def elbow_path_change_m(elbow_m, th1):
    """dL_elbow = E sin(th1)."""
    return elbow_m * np.sin(th1)


def elbow_path_partial_m(elbow_m, th1):
    """d(dL_elbow)/d(th1) = E cos(th1)."""
    return elbow_m * np.cos(th1)


def wrist_path_changes_m(wrist_m, th2, th3):
    """(dL_pitch, dL_yaw) = W sin(th3) (cos th2, sin th2)."""
    s3 = np.sin(th3)
    return wrist_m * np.cos(th2) * s3, wrist_m * np.sin(th2) * s3


def wrist_path_partials_m(wrist_m, th2, th3):
    """(dpitch/dth2, dpitch/dth3, dyaw/dth2, dyaw/dth3) of :func:`wrist_path_changes_m`."""
    s2, c2, s3, c3 = np.sin(th2), np.cos(th2), np.sin(th3), np.cos(th3)
    return -wrist_m * s2 * s3, wrist_m * c2 * c3, wrist_m * c2 * s3, wrist_m * s2 * c3


def roll_path_change_m(roll_m, th4):
    """dL_roll = R th4 (its partial is the constant R)."""
    return roll_m * th4


@dataclass(frozen=True, slots=True)
class TendonGeometry:
    """The transmission's factors, formed once from the vehicle file (see the module docstring)."""

    elbow_m: float
    wrist_m: float
    roll_m: float
    capstan_radii_m: tuple[float, float, float, float]  # elbow, pitch, yaw capstans; roll drive capstan

    @classmethod
    def from_tendons(cls, t: TendonsConfig) -> TendonGeometry:
        return cls(
            elbow_factor_m(t.elbow),
            wrist_factor_m(t.wrist),
            roll_factor_m(t.roll),
            (
                t.elbow.capstan_radius_m,
                t.wrist.capstan_radius_m,
                t.wrist.capstan_radius_m,
                t.roll.drive_capstan_radius_m,
            ),
        )

    @property
    def capstan_ratios(self) -> tuple[float, float, float]:
        """(k_elbow, k_wrist, k_roll): capstan radians per unit of sin(th1), of cos(th2) sin(th3) (and
        sin(th2) sin(th3)), of th4: E / r_elbow, W / r_wrist, R / r_drive."""
        r = self.capstan_radii_m
        return self.elbow_m / r[0], self.wrist_m / r[1], self.roll_m / r[3]

    def path_changes_m(self, th) -> np.ndarray:
        """dL of the four DOFs (elbow, pitch, yaw, roll) at th (m)."""
        th1, th2, th3, th4 = (float(x) for x in th)
        return np.array(
            [
                elbow_path_change_m(self.elbow_m, th1),
                *wrist_path_changes_m(self.wrist_m, th2, th3),
                roll_path_change_m(self.roll_m, th4),
            ]
        )

    def path_change_jacobian_m(self, th) -> np.ndarray:
        """d(dL)/d(th) (4 x 4, rows elbow/pitch/yaw/roll, columns th1..th4)."""
        th1, th2, th3, _ = (float(x) for x in th)
        J = np.zeros((4, 4))
        J[0, 0] = elbow_path_partial_m(self.elbow_m, th1)
        J[1, 1], J[1, 2], J[2, 1], J[2, 2] = wrist_path_partials_m(self.wrist_m, th2, th3)
        J[3, 3] = self.roll_m
        return J

    def capstan_angles(self, th) -> np.ndarray:
        """Capstan angles (rad) that reel in exactly dL(th): every cable at pretension with the joint at th."""
        return self.path_changes_m(th) / np.array(self.capstan_radii_m)

    def joint_angles(self, psi) -> np.ndarray:
        """Inverse of :meth:`capstan_angles`: the joint angles the capstans put the arm at.

        Wrist: the pitch/yaw path changes are W sin(th3) (cos th2, sin th2), so the bending direction
        th2 is defined only up to the sign of sin(th3): we take the branch th2 in [-pi/2, pi/2] (the
        joint limit is +/- pi/4), and th2 = th3 = 0 when the wrist is straight (the direction is
        undefined there). Arguments of asin beyond +/-1 (capstans past the geometry) clip.
        """
        lp = np.asarray(psi, dtype=float) * np.array(self.capstan_radii_m)
        th1 = math.asin(max(-1.0, min(1.0, lp[0] / self.elbow_m)))
        p, y = lp[1] / self.wrist_m, lp[2] / self.wrist_m
        s = math.hypot(p, y)
        if s < 1e-12:
            th2, th3 = 0.0, 0.0
        else:
            th2, th3 = math.atan2(y, p), math.asin(min(1.0, s))
            if th2 > math.pi / 2:
                th2, th3 = th2 - math.pi, -th3
            elif th2 < -math.pi / 2:
                th2, th3 = th2 + math.pi, -th3
        return np.array([th1, th2, th3, lp[3] / self.roll_m])
