"""Tension-amplification tendon (TAT) transmission of the atdm variant, simulated.

Four base capstans drive the arm through eight cables (reference §5):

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
and the design tool reports: k_cable = EA / free length of that tendon (vehicle file). Wrist and roll
cables have the rate k_cable; an elbow cable's rate is inversely proportional to its length inside
the rolling joint, k_cable * 2R / (2R -/+ d_e sin(theta/2)). The small-deflection joint stiffness of
the simulation is then exactly the design module's formulas (tested within 3 % across the range).

The elbow rolling radius R = 45 mm enters only these tendon equations; the kinematics use the
80 mm axis spacing of the D-H table, as published (reference §9).

**Decoupling.** The wrist and roll cables pass the elbow over the figure-8 decoupling pulley, so
their path lengths do not depend on th1 at all: none of their functions below takes th1, and
:meth:`TendonTransmission.path_changes_m` makes that testable.

**Damping.** Steel cable has internal friction the paper does not give; our choice is a loss time
constant of 0.5 ms (c = k * 0.5 ms), a damping ratio of roughly 0.2 at the elbow's ~110 Hz cable mode.

Hot path: called every physics step, so it is written in scalar ``math`` (numpy's per-call overhead
would dominate for eight cables).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.vehicle.config import TendonsConfig, VehicleConfig

CABLE_NAMES = ("elbow+", "elbow-", "pitch+", "pitch-", "yaw+", "yaw-", "roll+", "roll-")
_LOSS_TIME_CONSTANT_S = 5e-4


def capstan_ratios(tendons: TendonsConfig) -> tuple[float, float, float]:
    """(k_elbow, k_wrist, k_roll): capstan radians per unit of the joint functions that the cables follow,

    psi_elbow = k_elbow sin(th1), psi_pitch = k_wrist cos(th2) sin(th3), psi_yaw = k_wrist sin(th2) sin(th3),
    psi_roll = k_roll th4 — i.e. N_e d_e / r_e, 2 N_w w / r_w and N_r R_roll / r_drive (reference §5).
    Formed once, here, from the same factors :class:`TendonTransmission` simulates with, for the CAN arm
    controller and the studies (tested equal to ``capstan_angles_for``).
    """
    e, w, r = tendons.elbow, tendons.wrist, tendons.roll
    return (e.windings * e.offset_m / e.capstan_radius_m,
            2 * w.windings * w.offset_m / w.capstan_radius_m,
            r.planetary_ratio * r.capstan_radius_m / r.drive_capstan_radius_m)


@dataclass(frozen=True, slots=True)
class TendonForces:
    """One evaluation: generalised forces on th (4, for the independent angles th1..th4, to be
    spread over the coupled hinges by the plant), reaction torques on the capstans (4), tensions (8)."""

    joint_n_m: tuple[float, float, float, float]
    capstan_n_m: tuple[float, float, float, float]
    tensions_n: tuple[float, ...]


class TendonTransmission:
    def __init__(self, vehicle: VehicleConfig) -> None:
        t = vehicle.tendons
        c = vehicle.cable
        self.n_e, self.r_e, self.d_e, self.rc_e = t.elbow.windings, t.elbow.rolling_radius_m, t.elbow.offset_m, t.elbow.capstan_radius_m
        self.n_w, self.w, self.rc_w = t.wrist.windings, t.wrist.offset_m, t.wrist.capstan_radius_m
        self.n_r, self.r_roll, self.rc_r = t.roll.planetary_ratio, t.roll.capstan_radius_m, t.roll.drive_capstan_radius_m
        self.k_elbow_n_m = c.axial_rigidity_n / t.elbow.free_length_m
        self.k_wrist_n_m = c.axial_rigidity_n / t.wrist.free_length_m
        self.k_roll_n_m = c.axial_rigidity_n / t.roll.free_length_m
        self.pretension_n = c.pretension_n
        self.breaking_load_n = c.breaking_load_n
        self.capstan_radii_m = (self.rc_e, self.rc_w, self.rc_w, self.rc_r)
        self.broken = [False] * len(CABLE_NAMES)

    # ---- geometry (pure functions of the joint angles) -------------------------------------------

    def path_changes_m(self, th: np.ndarray) -> np.ndarray:
        """Joint-side path change dL of the four DOFs (elbow, pitch, yaw, roll) at th (m)."""
        th1, th2, th3, th4 = (float(x) for x in th)
        s3 = math.sin(th3)
        return np.array([
            self.n_e * self.d_e * math.sin(th1),
            2 * self.n_w * self.w * math.cos(th2) * s3,
            2 * self.n_w * self.w * math.sin(th2) * s3,
            self.n_r * self.r_roll * th4,
        ])

    def capstan_angles_for(self, th: np.ndarray) -> np.ndarray:
        """Capstan angles (rad) that leave every cable at pretension with the joint at th."""
        return self.path_changes_m(th) / np.array(self.capstan_radii_m)

    def joint_angles_for(self, psi: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`capstan_angles_for`: the joint angles the capstans put the arm at.

        Wrist: pitch/yaw path changes (p, y) are 2 N_w w sin(th3) (cos th2, sin th2); the bending
        direction th2 is then only defined up to the sign of sin(th3), and we take the branch with
        th2 in [-pi/2, pi/2] (the joint limit is +/- pi/4).
        """
        lp = np.asarray(psi, dtype=float) * np.array(self.capstan_radii_m)
        th1 = math.asin(max(-1.0, min(1.0, lp[0] / (self.n_e * self.d_e))))
        p, y = lp[1], lp[2]
        r = math.hypot(p, y) / (2 * self.n_w * self.w)
        if p < 0:
            th2, s3 = math.atan2(-y, -p), -r
        else:
            th2, s3 = math.atan2(y, p), r
        th3 = math.asin(max(-1.0, min(1.0, s3)))
        th4 = lp[3] / (self.n_r * self.r_roll)
        return np.array([th1, th2, th3, th4])

    # ---- forces (hot path) ------------------------------------------------------------------------

    def forces(self, th, th_dot, psi, psi_dot) -> TendonForces:
        """Cable tensions and the generalised forces they exert, for joint state (th, th_dot) and
        capstan state (psi, psi_dot). Latches breaks as a side effect."""
        th1, th2, th3, th4 = th
        w1, w2, w3, w4 = th_dot
        n_e_d_e = self.n_e * self.d_e
        s1, c1 = math.sin(th1), math.cos(th1)
        s2, c2 = math.sin(th2), math.cos(th2)
        s3, c3 = math.sin(th3), math.cos(th3)
        nw2 = 2 * self.n_w * self.w
        # dL of each DOF and its partial derivatives w.r.t. (th1..th4).
        dl_e, dle_d1 = n_e_d_e * s1, n_e_d_e * c1
        dl_p, dlp_d2, dlp_d3 = nw2 * c2 * s3, -nw2 * s2 * s3, nw2 * c2 * c3
        dl_y, dly_d2, dly_d3 = nw2 * s2 * s3, nw2 * c2 * s3, nw2 * s2 * c3
        dl_r, dlr_d4 = self.n_r * self.r_roll * th4, self.n_r * self.r_roll

        # Per-cable rates: elbow segments between the rolling pulleys shorten/lengthen with the bend.
        s_half = self.d_e * s1  # d_e sin(theta/2), theta = 2 th1
        two_r = 2 * self.r_e
        k_e_plus = self.k_elbow_n_m * two_r / (two_r - s_half)
        k_e_minus = self.k_elbow_n_m * two_r / (two_r + s_half)
        stretch = (
            self.rc_e * psi[0] - dl_e,
            self.rc_w * psi[1] - dl_p,
            self.rc_w * psi[2] - dl_y,
            self.rc_r * psi[3] - dl_r,
        )
        rate = (
            self.rc_e * psi_dot[0] - dle_d1 * w1,
            self.rc_w * psi_dot[1] - dlp_d2 * w2 - dlp_d3 * w3,
            self.rc_w * psi_dot[2] - dly_d2 * w2 - dly_d3 * w3,
            self.rc_r * psi_dot[3] - dlr_d4 * w4,
        )
        rates = ((k_e_plus, k_e_minus), (self.k_wrist_n_m,) * 2, (self.k_wrist_n_m,) * 2, (self.k_roll_n_m,) * 2)
        tensions = []
        diff = []
        pre, brk, broken = self.pretension_n, self.breaking_load_n, self.broken
        for dof in range(4):
            k_plus, k_minus = rates[dof]
            t_plus = pre + k_plus * (stretch[dof] + _LOSS_TIME_CONSTANT_S * rate[dof])
            t_minus = pre - k_minus * (stretch[dof] + _LOSS_TIME_CONSTANT_S * rate[dof])
            out = []
            for idx, t in ((2 * dof, t_plus), (2 * dof + 1, t_minus)):
                if broken[idx]:
                    t = 0.0
                elif t > brk:
                    broken[idx] = True
                    t = 0.0
                elif t < 0.0:
                    t = 0.0  # slack: a cable cannot push
                out.append(t)
            tensions.extend(out)
            diff.append(out[0] - out[1])
        d_e_, d_p, d_y, d_r = diff
        joint = (
            d_e_ * dle_d1,
            d_p * dlp_d2 + d_y * dly_d2,
            d_p * dlp_d3 + d_y * dly_d3,
            d_r * dlr_d4,
        )
        capstan = (-d_e_ * self.rc_e, -d_p * self.rc_w, -d_y * self.rc_w, -d_r * self.rc_r)
        return TendonForces(joint, capstan, tuple(tensions))

    def reset(self) -> None:
        self.broken = [False] * len(CABLE_NAMES)
