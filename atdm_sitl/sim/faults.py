"""Loud faults: what goes wrong in a session is said in run.log, to the ground station, in the
recording and in summary.json, never only in the physics.

:class:`FaultMonitor` is one :class:`~atdm_sitl.sim.session.SessionObserver`. Each fault it finds is
a WARNING line in ``run.log`` (``fault <kind>: ...``), a STATUSTEXT to the vehicle's ground ports
(:mod:`atdm_sitl.sim.status_text`; CRITICAL for a broken cable, WARNING for the rest), an event in
the recording when there is one, and one more in ``summary.json``'s ``faults`` count of its kind.
The kinds (docs/faults.md has the numbers behind them):

- ``cable_broken``: a cable's latched break flag came up (the plant cuts a cable whose tension
  exceeds the breaking load, :mod:`atdm_sitl.plant.cables`). Once per cable: a break is for good.
- ``cable_slack``: an intact cable read below :data:`SLACK_BELOW_N` at every check over at least
  :data:`HOLD_US` of simulation time (two checks in a row). Every intact cable of the pretensioned transmission carries
  its pretension at rest, so a cable at zero has been unloaded by a tension difference beyond
  twice the pretension (a drive or a contact overpowering the pair) or by its antagonist breaking.
  It counts again only after its tension came back above half the pretension (hysteresis).
- ``joint_limit``: an independent joint angle beyond its limit by more than
  :data:`JOINT_LIMIT_MARGIN_RAD`, at every check for at least :data:`HOLD_US`; again only after it
  came back within half that margin.
- ``drive_alarm``: a CAN run's drive raised an alarm bit it did not have (INNFOS alarm word,
  Dynamixel hardware error status).
- ``lockstep_timeout``, ``peer_lost``: the lockstep loop's own counters, which already log their
  WARNING / ERROR lines; STATUSTEXT and recording events follow its logging policy (the first ten
  timeouts, then every hundredth).

Cost: the link counters are two integer compares per tick; everything else is read every
:data:`CHECK_PERIOD_US` of simulation time (a countdown per tick in between), so the per-tick
loop keeps its pace. A break is latched by the plant and so is never missed between checks.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from atdm_sitl.sim.status_text import SEVERITY_CRITICAL, SEVERITY_WARNING, StatusTextSender

FAULT_KINDS = ("cable_broken", "cable_slack", "joint_limit", "drive_alarm", "lockstep_timeout", "peer_lost")

#: How often the plant-side conditions are read: every 100 ms of simulation time (25 ticks of the
#: 250 Hz loop), soon enough for a person at a ground station, rare enough to cost the loop nothing.
CHECK_PERIOD_US = 100_000
#: How long a slack cable or a joint past its limit must persist to be a fault: seen at two checks
#: in a row, so a single noisy step (a contact impulse, one saturated drive step) is not one.
HOLD_US = CHECK_PERIOD_US
#: "Zero" tension: the plant clips a cable that would push to exactly 0 N; 1 N leaves room for the
#: damping term of a cable just going slack.
SLACK_BELOW_N = 1.0
#: MuJoCo's joint limits are soft: a joint at its stop under the arm's own loads sits within a few
#: milliradians of it (the stowed elbow rests on its upper limit). 0.05 rad (about 3 degrees) past
#: the limit is a joint pushed through its stop.
JOINT_LIMIT_MARGIN_RAD = 0.05
#: The lockstep loop logs its timeouts like this (sim/lockstep.py): notices follow the same policy.
_TIMEOUT_NOTICES_FIRST = 10
_TIMEOUT_NOTICES_EVERY = 100


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault as it was reported."""

    kind: str
    time_us: int
    text: str  # the short form (STATUSTEXT, recording event)
    critical: bool = False


class _Held:
    """A condition that becomes a fault after holding for HOLD_US and is re-armed by hysteresis."""

    __slots__ = ("active", "since_us")

    def __init__(self) -> None:
        self.since_us = -1
        self.active = False

    def update(self, t_us: int, on: bool, off: bool) -> bool:
        """``on``: the condition holds now; ``off``: it is clearly gone. True when it became a fault."""
        if self.active:
            if off:
                self.active = False
                self.since_us = -1
            return False
        if not on:
            self.since_us = -1
            return False
        if self.since_us < 0:
            self.since_us = t_us
        if t_us - self.since_us >= HOLD_US:
            self.active = True
            return True
        return False


class FaultMonitor:
    """Watches a session for the faults of the module docstring; ``counts`` for summary.json.

    A session observer (``on_start``, ``on_tick``); :meth:`check` runs one full check at once (the
    session calls it when its loop ends, so a fault of the last ticks is not lost)."""

    def __init__(self, log: logging.Logger, notices: StatusTextSender | None = None) -> None:
        self.log, self.notices = log, notices
        self.counts: dict[str, int] = dict.fromkeys(FAULT_KINDS, 0)
        self.faults: list[Fault] = []
        # Set by on_start; the hooks that read them run only after it.
        self._plant: Any = None
        self._loop: Any = None
        self._recorder: Any = None
        self._ticks_per_check = 1
        self._countdown = 1
        self._timeouts = 0
        self._peers_lost = 0

    # -- observer hooks ---------------------------------------------------------------------------

    def on_start(self, session) -> None:
        # The plant's modules load with the plant (numba), not with this module.
        from atdm_sitl.arm.transmission import ROLES
        from atdm_sitl.plant.cables import CABLE_NAMES
        from atdm_sitl.plant.step_kernel import tendon_forces

        self._roles, self._cable_names, self._tendon_forces = ROLES, CABLE_NAMES, tendon_forces
        plant, loop = session.plant, session.loop
        self._plant, self._loop, self._recorder = plant, loop, session.recorder
        self._ticks_per_check = max(1, CHECK_PERIOD_US // loop.tick_us)
        self._countdown = self._ticks_per_check
        self._timeouts = loop.counters.lockstep_timeouts
        self._peers_lost = loop.counters.peers_lost
        joints = plant.vehicle.arm.joints
        self._lower_rad = np.asarray(joints.lower_rad[:4], dtype=float)
        self._upper_rad = np.asarray(joints.upper_rad[:4], dtype=float)
        # |th - mid| > half + margin: past a limit by more than the margin, one vector test per check.
        self._mid_rad = 0.5 * (self._lower_rad + self._upper_rad)
        self._reach_rad = 0.5 * (self._upper_rad - self._lower_rad) + JOINT_LIMIT_MARGIN_RAD
        self._joints = [_Held() for _ in range(4)]
        tr = plant.transmission
        if tr is not None:
            # What the tension readout works in (the break flags copied in: a readout latches nothing).
            self._flags_scratch = tr.broken_flags.copy()
        # Slack cables are followed only on the tendon arm (the serial arm has none).
        self._cables: list[_Held] = [] if tr is None else [_Held() for _ in range(len(tr.broken_flags))]
        self._broken = [] if tr is None else [bool(b) for b in tr.broken_flags]  # a cable cut before: not news
        self._broken_seen = sum(self._broken)
        self._pretension_n = 0.0 if tr is None else float(tr.pretension_n)
        self._breaking_load_n = 0.0 if tr is None else float(tr.breaking_load_n)
        devices = {} if session.can is None else session.can.rig.devices
        self._drives = [(role, dev) for role, dev in devices.items()]
        self._alarms = [_alarm_word(dev) for _, dev in self._drives]

    def on_tick(self, plant) -> None:
        c = self._loop.counters
        if c.lockstep_timeouts != self._timeouts or c.peers_lost != self._peers_lost:
            self._link(c)
        self._countdown -= 1
        if self._countdown <= 0:
            self._countdown = self._ticks_per_check
            self._check_plant()

    def check(self) -> None:
        """One full check now (link counters, cables, joints, drives)."""
        if self._loop is None:
            return
        self._link(self._loop.counters)
        self._check_plant()

    # -- the checks -------------------------------------------------------------------------------

    def _link(self, c) -> None:
        t = self._plant.time_us
        for n in range(self._timeouts + 1, c.lockstep_timeouts + 1):
            self.counts["lockstep_timeout"] += 1
            if n <= _TIMEOUT_NOTICES_FIRST or n % _TIMEOUT_NOTICES_EVERY == 0:
                self._tell(Fault("lockstep_timeout", t, f"SIM: lockstep timeout #{n}"))
        self._timeouts = c.lockstep_timeouts
        for _ in range(self._peers_lost, c.peers_lost):
            self.counts["peer_lost"] += 1
            self._tell(Fault("peer_lost", t, "SIM: flight stack lost (silent in lockstep)"))
        self._peers_lost = c.peers_lost

    def _check_plant(self) -> None:
        plant = self._plant
        t = plant.time_us
        tr = plant.transmission
        arm = plant.arm_state()
        if tr is not None:
            flags = tr.broken_flags
            if flags.sum() != self._broken_seen:
                self._breaks(t, plant)
            self._slack(t, plant, arm)
        th = arm.angles_rad
        if (
            any(h.since_us >= 0 or h.active for h in self._joints)
            or (np.abs(th - self._mid_rad) > self._reach_rad).any()
        ):
            self._joint_limits(t, th)
        if self._drives:
            self._drive_alarms(t)

    def _breaks(self, t: int, plant) -> None:
        flags = plant.transmission.broken_flags
        for i, name in enumerate(self._cable_names):
            if flags[i] and not self._broken[i]:
                self._broken[i] = True  # latched: never reported again, never slack
                self._report(
                    Fault("cable_broken", t, f"SIM: cable {name} broken", critical=True),
                    f"cable {name} broken at sim time {t * 1e-6:.3f} s (the plant cuts a cable pulled past its "
                    f"{self._breaking_load_n:g} N breaking load); that joint direction is no longer actuated",
                )
        self._broken_seen = int(flags.sum())

    def _slack(self, t: int, plant, arm) -> None:
        tr = plant.transmission
        psi, psi_dot = plant.shaft_state()
        np.copyto(self._flags_scratch, tr.broken_flags)
        tensions = self._tendon_forces(tr.params, self._flags_scratch, arm.angles_rad, arm.rates_rad_s, psi, psi_dot)[2]
        if tensions.min() >= SLACK_BELOW_N and not any(h.since_us >= 0 or h.active for h in self._cables):
            return  # every cable carries load and none was slack: nothing to follow
        tensions = tensions.tolist()
        rearm = 0.5 * self._pretension_n
        for i, held in enumerate(self._cables):
            if self._broken[i]:
                continue
            tension = tensions[i]
            if held.update(t, tension < SLACK_BELOW_N, tension > rearm):
                self._report(
                    Fault("cable_slack", t, f"SIM: cable {self._cable_names[i]} slack"),
                    f"cable {self._cable_names[i]} slack at sim time {t * 1e-6:.3f} s (below {SLACK_BELOW_N:g} N for "
                    f"{HOLD_US / 1000:g} ms; pretension {self._pretension_n:g} N)",
                )

    def _joint_limits(self, t: int, angles_rad: np.ndarray) -> None:
        margin = JOINT_LIMIT_MARGIN_RAD
        angles = angles_rad.tolist()
        for k, held in enumerate(self._joints):
            a, lo, hi = angles[k], float(self._lower_rad[k]), float(self._upper_rad[k])
            past = a > hi + margin or a < lo - margin
            back = lo - 0.5 * margin <= a <= hi + 0.5 * margin
            if held.update(t, past, back):
                limit = hi if a > hi else lo
                self._report(
                    Fault("joint_limit", t, f"SIM: {self._roles[k]} past limit {a:.2f} rad"),
                    f"{self._roles[k]} at {a:.3f} rad, past its limit {limit:.3f} rad, at sim time {t * 1e-6:.3f} s",
                )

    def _drive_alarms(self, t: int) -> None:
        for j, (role, dev) in enumerate(self._drives):
            word = _alarm_word(dev)
            new = word & ~self._alarms[j]
            self._alarms[j] = word
            if new:
                self._report(
                    Fault("drive_alarm", t, f"SIM: {role} drive alarm 0x{word:04x}"),
                    f"{role} drive raised alarm 0x{new:04x} ({_alarm_names(dev, new)}) at sim time {t * 1e-6:.3f} s",
                )

    # -- reporting --------------------------------------------------------------------------------

    def _report(self, fault: Fault, line: str) -> None:
        self.counts[fault.kind] += 1
        self.log.warning("fault %s: %s", fault.kind, line)
        self._tell(fault)

    def _tell(self, fault: Fault) -> None:
        """STATUSTEXT and recording event of a fault (its run.log line is its reporter's)."""
        self.faults.append(fault)
        if self.notices is not None:
            self.notices.send(SEVERITY_CRITICAL if fault.critical else SEVERITY_WARNING, fault.text)
        if self._recorder is not None:
            self._recorder.log_event(fault.time_us, "CRITICAL" if fault.critical else "WARN", fault.text)


def _alarm_word(device) -> int:
    """An INNFOS drive's alarm word or a Dynamixel servo's hardware error status."""
    word = getattr(device, "alarm_word", None)
    return int(word) if word is not None else int(device.hardware_error)


def _alarm_names(device, bits: int) -> str:
    if hasattr(device, "alarm_word"):
        from atdm_sitl.can.innfos_commands import Alarm

        return str(Alarm(bits).name or f"0x{bits:04x}")
    return f"hardware error bits 0x{bits:02x}"
