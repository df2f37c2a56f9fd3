"""The facts of PX4's simulator (HIL) protocol, stated once; both ends of the link import them here.

Restated from PX4 ``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp`` (the protocol as
a whole is described in docs/hil-protocol.md).
"""

from __future__ import annotations

from atdm_sitl.errors import PortInUseError

#: PX4's simulator TCP port for instance 0; instance i uses BASE_PORT + i (``simulator_mavlink -c``).
BASE_PORT = 4560
#: Highest instance number: keeps 4560 + i well inside the unprivileged port range.
MAX_INSTANCE = 999

#: HIL_SENSOR ``fields_updated`` groups. PX4 counts a group only when ALL its bits are set
#: (``(fields & G) == G``).
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_DIFF_PRESSURE = 1024
#: abs_pressure (512) | pressure_alt (2048) | temperature (4096).
FIELDS_BARO = 512 | 2048 | 4096

#: HIL_ACTUATOR_CONTROLS ``mode``: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, set always, and
#: MAV_MODE_FLAG_SAFETY_ARMED while armed (PX4 sends all controls 0 while disarmed).
MODE_FLAG_CUSTOM = 1
MODE_FLAG_ARMED = 128
#: HIL_ACTUATOR_CONTROLS ``flags`` bit 0: the flight stack runs in lockstep with HIL_SENSOR.time_usec.
FLAG_LOCKSTEP = 1
#: HIL_ACTUATOR_CONTROLS.controls length (the message's array size).
CONTROL_CHANNELS = 16

#: PX4 asks the simulator for HIL_STATE_QUATERNION (ground truth, for its log) every 5000 us with a
#: COMMAND_LONG SET_MESSAGE_INTERVAL right after its HEARTBEAT.
STATE_QUATERNION_INTERVAL_US = 5000

#: The simulator's arm telemetry (ours; docs/hil-protocol.md "Arm telemetry"): DEBUG_FLOAT_ARRAY
#: frames, which ``SimulatorMavlink::handle_message`` has no case for (PX4 drops them), every
#: ARM_TELEMETRY_INTERVAL_US of simulation time (50 Hz), one per array: "ARM" from the plant, "DRIVES"
#: when the session runs the CAN rig. FLOAT_ARRAY_LEN is the message's data length; unused slots NaN.
ARM_TELEMETRY_INTERVAL_US = 20_000
FLOAT_ARRAY_LEN = 58
ARM_ARRAY_ID, ARM_ARRAY_NAME = 1, "ARM"
DRIVES_ARRAY_ID, DRIVES_ARRAY_NAME = 2, "DRIVES"
#: "ARM": joint targets th1..th4 (rad) and the gripper opening target (0..1), the same measured,
#: the joint rates (rad/s), the cable tensions (N, CABLE_NAMES order; NaN without tendons) and the
#: broken cables as a bit mask (bit i = cable i).
ARM_TARGETS = slice(0, 5)
ARM_ACTUALS = slice(5, 10)
ARM_RATES = slice(10, 14)
ARM_TENSIONS = slice(14, 22)
ARM_BROKEN = 22
#: "DRIVES": per drive in ROLES order (elbow, wrist pitch, yaw, roll, gripper) its current (A),
#: temperature (degC) and alarm word (INNFOS alarm / XM430 hardware error bits), then per CAN channel
#: (bus-layout order, at most DRIVES_CAN_CHANNELS) its load (busy fraction since the last array) and
#: error frames (cumulative).
DRIVES_COUNT, DRIVE_FIELDS = 5, 3
DRIVES_CAN_FIRST = DRIVES_COUNT * DRIVE_FIELDS
DRIVES_CAN_CHANNELS, CAN_FIELDS = 4, 2

#: Standard gravity, for HIL_STATE_QUATERNION's acceleration unit (mG).
G0_M_S2 = 9.80665


def port_for_instance(instance: int) -> int:
    """The simulator TCP port of PX4 instance ``instance``."""
    if not 0 <= instance <= MAX_INSTANCE:
        raise PortInUseError(f"--instance must be in 0..{MAX_INSTANCE}, got {instance}")
    return BASE_PORT + instance
