"""Arm motions of the paper's working conditions (docs/model.md §8.1), mapped onto the virtual joints.

This is the ONE place that says what "amplitude pi/2" means for the four independent angles
th = (th1, th2, th3, th4) of the plant:

=========  =====================================  ===============  ====================
angle      physical meaning                       amplitude (rad)  why
=========  =====================================  ===============  ====================
th1        half the elbow angle (elbow = 2 th1)   pi/4             elbow swings pi/2 = 2 x pi/4; = the joint limit
th2        wrist bending direction phi            pi/4             pi/2 is outside its +/- pi/4 limit: the limit
th3        half the wrist bend (bend = 2 th3)     pi/4             bend swings pi/2 = 2 x pi/4; = the joint limit
th4        forearm roll                           pi/2             the physical angle itself
=========  =====================================  ===============  ====================

Each rolling joint (elbow pair, wrist pair) carries its physical angle split over two virtual
joints, so a physical amplitude of pi/2 is pi/4 per virtual joint — exactly the joint limits of
docs/model.md §3.2. The bending direction th2 is not a rolling pair; the paper's pi/2 cannot be reached
within its +/- pi/4 limit, so it swings to its limit.

Periods: working condition 1 (and 3) swings the elbow with a 5 s period and the three wrist angles
(th2, th3, th4) with a 10 s period, all in phase, starting from zero: ``th_k(t) = A_k sin(2 pi t / T_k)``.
Working condition 2 swings only the three wrist angles (10 s) and holds the elbow at zero.

**Smooth start (our choice).** ``A sin(w t)`` from rest would ask for a step in velocity (A w) at
t = 0, and the servo transient would dominate the first second. Instead each angle first rests
at ``th0 = -A w T / 2`` for ``settle_s`` (0.5 s: the servos' integrators take up gravity), then a
lead-in of T = ``lead_in_s`` (1 s) brings it to the sinusoid's state at t = 0 with a smooth
velocity ramp: th_dot = A w s(u), u = (t + T) / T, s(u) = 10u^3 - 15u^4 + 6u^5 (zero slope at both
ends), so th = th0 + A w T (2.5u^4 - 3u^5 + u^6). At t = 0 angle (0), rate (A w) and acceleration (0)
equal the sinusoid's: the motion is C2, and from t = 0 on it is exactly the paper's sinusoid. The
lead-in's peak acceleration is 1.875 A w / T (elbow: 1.5 x the sinusoid's peak), and th0 stays within
the joint limits (elbow -0.49 rad, wrist -0.25 rad, roll -0.49 rad). Studies simulate from
-(lead_in_s + settle_s) and evaluate their metrics on t in [0, duration) only, i.e. over whole
periods of the pure sinusoid. Angles, rates and accelerations are analytic (no differencing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The paper's amplitude of the physical joint angles (docs/model.md §8.1).
PHYSICAL_AMPLITUDE_RAD = math.pi / 2
#: Physical angle = this x independent angle (elbow = 2 th1, wrist bend = 2 th3; docs/model.md §3.2).
PHYSICAL_PER_VIRTUAL = (2.0, 1.0, 2.0, 1.0)
#: Lead-in of the smooth start (s): our choice, long against the 20 Hz servo, short against the
#: periods, and short enough that the start pose -A w T / 2 stays within the joint limits.
DEFAULT_LEAD_IN_S = 1.0
#: Rest at the start pose before the lead-in (s): the servo integrators settle in ~0.1 s.
DEFAULT_SETTLE_S = 0.5


@dataclass(frozen=True, slots=True)
class MotionSample:
    """Independent angles (n x 4, rad), rates (rad/s) and accelerations (rad/s^2) at times ``time_s``."""

    time_s: np.ndarray
    angles_rad: np.ndarray
    rates_rad_s: np.ndarray
    accelerations_rad_s2: np.ndarray


@dataclass(frozen=True, slots=True)
class ArmMotion:
    """``th_k(t) = A_k sin(2 pi t / T_k)`` per independent angle for t >= 0, after the smooth start.

    An amplitude of 0 holds that angle at zero (its period is then ignored). Times are motion
    time: the rest at the start pose runs over [-(lead_in_s + settle_s), -lead_in_s], the lead-in
    over [-lead_in_s, 0].
    """

    name: str
    amplitudes_rad: tuple[float, float, float, float]
    periods_s: tuple[float, float, float, float]
    lead_in_s: float = DEFAULT_LEAD_IN_S
    settle_s: float = DEFAULT_SETTLE_S

    def __post_init__(self) -> None:
        if len(self.amplitudes_rad) != 4 or len(self.periods_s) != 4:
            raise ValueError("a motion needs four amplitudes and four periods (th1..th4)")
        if any(a != 0 and not p > 0 for a, p in zip(self.amplitudes_rad, self.periods_s)):
            raise ValueError(f"every swinging angle needs a positive period, got {self.periods_s}")
        if not self.lead_in_s > 0 or self.settle_s < 0:
            raise ValueError(f"need lead_in_s > 0 and settle_s >= 0, got {self.lead_in_s}, {self.settle_s}")

    @property
    def start_time_s(self) -> float:
        """Motion time at which a study starts (the arm at rest in :meth:`start_angles_rad`)."""
        return -(self.lead_in_s + self.settle_s)

    def _omega(self) -> np.ndarray:
        return np.array([2 * math.pi / p if a != 0 else 0.0 for a, p in zip(self.amplitudes_rad, self.periods_s)])

    def start_angles_rad(self) -> np.ndarray:
        """The rest pose before the lead-in: -A w T / 2 per angle."""
        return -np.asarray(self.amplitudes_rad) * self._omega() * self.lead_in_s / 2

    def sample(self, time_s: np.ndarray | float) -> MotionSample:
        """Angles, rates and accelerations at motion times ``time_s`` (scalar or 1-D array)."""
        t = np.atleast_1d(np.asarray(time_s, dtype=float))
        a = np.asarray(self.amplitudes_rad, dtype=float)
        w = self._omega()
        tt = t[:, None]
        sin, cos = np.sin(tt * w), np.cos(tt * w)
        th, th_dot, th_ddot = a * sin, a * w * cos, -a * w**2 * sin
        lead = (t < 0)[:, None]
        u = np.clip((tt + self.lead_in_s) / self.lead_in_s, 0.0, 1.0)
        aw = a * w
        th_lead = self.start_angles_rad() + aw * self.lead_in_s * (2.5 * u**4 - 3 * u**5 + u**6)
        rate_lead = aw * u**3 * (10 - 15 * u + 6 * u**2)
        acc_lead = aw * 30 * u**2 * (1 - u) ** 2 / self.lead_in_s
        return MotionSample(
            t, np.where(lead, th_lead, th), np.where(lead, rate_lead, th_dot), np.where(lead, acc_lead, th_ddot)
        )

    def angles_rad(self, time_s: float) -> np.ndarray:
        """The four independent angles at one motion time (the servo targets)."""
        return self.sample(time_s).angles_rad[0]

    def physical_amplitudes_rad(self) -> tuple[float, ...]:
        """Amplitudes of the physical angles (elbow, bending direction, bend, roll)."""
        return tuple(a * f for a, f in zip(self.amplitudes_rad, PHYSICAL_PER_VIRTUAL))


def _amplitudes(elbow: bool, wrist: bool) -> tuple[float, float, float, float]:
    quarter = PHYSICAL_AMPLITUDE_RAD / 2  # pi/4 per virtual joint of a rolling pair
    return (
        quarter if elbow else 0.0,
        # th2: the paper's pi/2 clipped to the bending direction's +/- pi/4 limit.
        min(PHYSICAL_AMPLITUDE_RAD, math.pi / 4) if wrist else 0.0,
        quarter if wrist else 0.0,
        PHYSICAL_AMPLITUDE_RAD if wrist else 0.0,
    )


def working_condition_1(lead_in_s: float = DEFAULT_LEAD_IN_S, settle_s: float = DEFAULT_SETTLE_S) -> ArmMotion:
    """Elbow (period 5 s) and the three wrist angles (period 10 s), all at the paper's amplitude."""
    return ArmMotion("wc1", _amplitudes(True, True), (5.0, 10.0, 10.0, 10.0), lead_in_s, settle_s)


def working_condition_2(lead_in_s: float = DEFAULT_LEAD_IN_S, settle_s: float = DEFAULT_SETTLE_S) -> ArmMotion:
    """The three wrist angles only (period 10 s); the elbow holds zero."""
    return ArmMotion("wc2", _amplitudes(False, True), (5.0, 10.0, 10.0, 10.0), lead_in_s, settle_s)


def working_condition_3(lead_in_s: float = DEFAULT_LEAD_IN_S, settle_s: float = DEFAULT_SETTLE_S) -> ArmMotion:
    """Working condition 3 moves the arm as in working condition 1 (with the UAV hovering)."""
    m = working_condition_1(lead_in_s, settle_s)
    return ArmMotion("wc3", m.amplitudes_rad, m.periods_s, lead_in_s, settle_s)
