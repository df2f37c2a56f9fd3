"""What the simulator tells the flight stack about the arm: the HIL link's arm telemetry.

:class:`ArmTelemetry` reads the plant (joint angles and rates, gripper opening, cable tensions and
breaks) and, in ``--can`` runs, the CAN rig's drives and buses (their currents, temperatures, alarm
words, the bus load), as :mod:`atdm_sitl.sim.can_feed` reads them for the recorder, and makes the
DEBUG_FLOAT_ARRAY frames the lockstep loop sends every ARM_TELEMETRY_INTERVAL_US of simulation time
(:func:`atdm_sitl.sim.hil_convert.arm_array` / :func:`~atdm_sitl.sim.hil_convert.drives_array`;
the layout is in docs/hil-protocol.md). The flight stack only ever sees these messages; a flight
stack that ignores them (PX4) loses nothing, since ``sink`` (the session's ``arm.ulg``) gets the
same arrays.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path

from atdm_sitl.arm.transmission import ROLES
from atdm_sitl.mavlink.hil_messages import DebugFloatArray
from atdm_sitl.mavlink.hil_protocol import ARM_TELEMETRY_INTERVAL_US
from atdm_sitl.sim.hil_convert import arm_array, drives_array

#: The arm's ULog a session writes for a flight stack that does not log the arm itself.
ARM_LOG = "arm.ulg"


class ArmTelemetry:
    """The arm's telemetry source of one session. ``can_session``: the CAN rig, when there is one
    (its drives and buses then go out too); ``sink`` receives every batch of arrays as it is sent."""

    interval_us = ARM_TELEMETRY_INTERVAL_US

    def __init__(
        self,
        plant,
        can_session=None,
        *,
        sink: Callable[[Sequence[DebugFloatArray]], None] | None = None,
    ) -> None:
        self._plant = plant
        self._sink = sink
        self._drives = None
        if can_session is not None:  # the CAN extra is there: the session built its rig
            from atdm_sitl.sim.can_feed import BusLoads, actuator_sample

            devices = can_session.rig.devices
            self._drives = [(role, devices[role]) for role in ROLES]
            self._sample = actuator_sample
            self._loads = BusLoads(can_session)

    def arrays(self, time_us: int, targets: Sequence[float]) -> list[DebugFloatArray]:
        """This instant's arrays; ``targets``: the joint and gripper targets the simulator holds."""
        plant = self._plant
        arm = plant.arm_state()
        cables = plant.transmission
        if cables is None:  # a serial arm: no tendons
            out = [arm_array(time_us, targets, arm, None)]
        else:  # the tensions of this state (Plant.tendon_state's, without reading the joints twice)
            psi, psi_dot = plant.shaft_state()
            forces = cables.forces(arm.angles_rad, arm.rates_rad_s, psi, psi_dot, latch=False)
            out = [arm_array(time_us, targets, arm, forces.tensions_n, cables.broken_flags.tolist())]
        if self._drives is not None:
            drives = [self._sample(role, device) for role, device in self._drives]
            buses = [(load, errors) for _, load, errors in self._loads.read()]
            out.append(drives_array(time_us, drives, buses))
        if self._sink is not None:
            self._sink(out)
        return out


def session_arm_telemetry(
    stack: contextlib.ExitStack, plant, can_session, autopilot: str, out_dir: Path
) -> tuple[ArmTelemetry, str | None]:
    """A session's arm telemetry, and the name of its :data:`ARM_LOG` in ``out_dir`` (closed with
    ``stack``) when the flight stack is not the embedded autopilot, which logs the arm in its own
    flight.ulg; PX4 ignores the telemetry, so without arm.ulg the arm's data would be lost."""
    if autopilot == "embedded":
        return ArmTelemetry(plant, can_session), None
    from atdm_sitl.autopilot.arm_log import ArmLogFile

    arm_log = stack.enter_context(contextlib.closing(ArmLogFile(Path(out_dir) / ARM_LOG)))
    return ArmTelemetry(plant, can_session, sink=arm_log.write), ARM_LOG
