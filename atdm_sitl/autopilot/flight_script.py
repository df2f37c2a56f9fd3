"""The scripted take-off: the autopilot arms and takes off by itself, on simulation time.

A ground station arms and takes off on WALL time: the simulation time at which its commands arrive,
and with it the state of the vehicle from then on, depends on how busy the machine is. A flight that
must come out the same twice (the hover study, the cases of a campaign) gives the autopilot the
take-off instead (``atdm-sitl autopilot --takeoff-at S [--takeoff-alt M]``, :class:`FlightScript`):
on the first commander run at or after simulation time S at which the pre-arm checks pass, the
flight core sends itself MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_NAV_TAKEOFF through the commander's
own command handlers, the ones a ground station's commands go through. The flight is the one
MAVSDK's ``action.arm()`` then ``action.takeoff()`` would start, without the wall-clock gaps between
them: a climb at MPC_TKO_SPEED to M m above home (MIS_TAKEOFF_ALT when M is not given), then Hold.

A ground station may connect and watch; it may also land, change mode or disarm by command, and
whatever it sends acts on wall time again (docs/campaigns.md, "Which jobs are deterministic").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from atdm_sitl.errors import UsageError

if TYPE_CHECKING:
    from atdm_sitl.autopilot.commander import Commander

#: The take-off altitude's range: MIS_TAKEOFF_ALT's (0, 80] m, and at least the 0.5 m the take-off
#: command climbs at the least (Commander._cmd_takeoff).
MIN_ALT_M = 0.5
MAX_ALT_M = 80.0


@dataclass(frozen=True, slots=True)
class FlightScript:
    """What the autopilot flies by itself: a take-off at ``takeoff_at_s`` (simulation seconds) or the
    first moment after it at which the pre-arm checks pass, to ``takeoff_alt_m`` above home (None:
    MIS_TAKEOFF_ALT)."""

    takeoff_at_s: float = 0.0
    takeoff_alt_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.takeoff_at_s) and self.takeoff_at_s >= 0):
            raise UsageError(f"--takeoff-at must be a simulation time >= 0 s, got {self.takeoff_at_s}")
        alt = self.takeoff_alt_m
        if alt is not None and not (math.isfinite(alt) and MIN_ALT_M <= alt <= MAX_ALT_M):
            raise UsageError(f"--takeoff-alt must be in [{MIN_ALT_M:g}, {MAX_ALT_M:g}] m, got {alt}")

    def cli_args(self) -> list[str]:
        """The ``atdm-sitl autopilot`` options that give it this script (``repr``: the exact floats)."""
        args = ["--takeoff-at", repr(self.takeoff_at_s)]
        if self.takeoff_alt_m is not None:
            args += ["--takeoff-alt", repr(self.takeoff_alt_m)]
        return args


class ScriptedTakeoff:
    """Flies one :class:`FlightScript` against a commander, on the flight core's thread: call
    :meth:`step` after every commander step. Stands down if something else armed the vehicle first."""

    def __init__(self, script: FlightScript) -> None:
        from atdm_sitl.autopilot import commands as mav

        self.script = script
        self._at_us = round(script.takeoff_at_s * 1e6)
        self._mav = mav
        self._arm = mav.CommandRequest(mav.CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
        #: Simulation time (us) at which it armed and commanded the take-off; None until then.
        self.took_off_at_us: int | None = None
        self.stood_down = False

    @property
    def pending(self) -> bool:
        return self.took_off_at_us is None and not self.stood_down

    def step(self, commander: Commander, time_us: int) -> bool:
        """True on the step it armed and commanded the take-off."""
        if not self.pending or time_us < self._at_us:
            return False
        if commander.armed:  # a ground station armed first: its flight, not the script's
            self.stood_down = True
            return False
        mav = self._mav
        if commander.handle_command(self._arm).result != mav.RESULT_ACCEPTED:
            return False  # pre-arm checks not passing yet: again at the next step
        param7 = math.nan  # NaN: MIS_TAKEOFF_ALT above home
        home = commander.status().home  # set by the arming
        if self.script.takeoff_alt_m is not None and home is not None:
            param7 = home.alt_msl_m + self.script.takeoff_alt_m  # the command's altitude is AMSL
        commander.handle_command(mav.CommandRequest(mav.CMD_NAV_TAKEOFF, param7=param7))
        self.took_off_at_us = time_us
        return True
