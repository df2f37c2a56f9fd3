"""The seams inside the embedded autopilot: typed values between transport, estimator, navigator and
controller, and the two protocols the estimation and control packages implement.

One step of the flight core (``atdm_sitl.autopilot.app``), all on SIMULATION time (``time_us`` of the
HIL_SENSOR that started the step)::

    frame    = hil_client.receive()                  # SensorFrame, decoded HIL_SENSOR (+ HIL_GPS)
    est      = estimator.update(frame)               # EstimatorOutput
    setpoint = commander.step(est, ...)              # Setpoint (navigator inside), NED about origin
    out      = controller.update(est, setpoint, dt)  # ControlOutput, motors in [0, 1]
    hil_client.reply(frame.time_us, out, armed)      # exactly one HIL_ACTUATOR_CONTROLS

Conventions (the same as PX4 and :mod:`atdm_sitl.frames`): world NED, body FRD, quaternions
(w, x, y, z) rotating FRD vectors into NED, SI units named in every field. Vectors are float numpy
arrays of shape (3,) (or (4,) for quaternions); the producer never mutates an array after handing it
over, so the frozen dataclasses are safe to share between threads.

Local position is relative to the estimator's ORIGIN (lat/lon/alt of the first good GPS fix, the
"EKF origin"); the home position (where the vehicle armed / took off) is expressed in the same local
frame by the commander. Setpoints are in that local frame too.

Parameters: the estimation and control packages contribute their tunables as a module-level tuple
``PARAMS: tuple[ParamSpec, ...]`` (immutable, in ``atdm_sitl/autopilot/estimation/__init__.py`` and
``atdm_sitl/autopilot/control/__init__.py``); the app hands them to
:class:`atdm_sitl.autopilot.params.ParamStore`, which serves them to MAVLink (read/set/list) and
gives the components a :class:`ParamReader`. A component reads ``params.get(name)`` when it needs a
value, or caches values and refreshes them when ``params.version`` changes (a set from the ground
station bumps it). Names follow PX4 (``MC_ROLL_P``, ``MPC_XY_P``...) where a PX4 parameter exists;
at most 16 characters (the MAVLink param_id limit).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from atdm_sitl.mavlink.hil_messages import HilGps, HilSensor

#: Motors occupy HIL_ACTUATOR_CONTROLS.controls[0:6] in PX4's hexa-x rotor order, in [0, 1]
#: (PX4 output functions 101..106). The arm/gripper channels follow, in [-1, 1]
#: (PX4 "offboard actuator set" functions 301..306, which DO_SET_ACTUATOR drives).
MOTOR_COUNT = 6
AUX_FIRST_CHANNEL = MOTOR_COUNT
AUX_COUNT = 6

ParamType = Literal["float", "int"]


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One tunable. ``kind`` "float" is sent as MAV_PARAM_TYPE_REAL32, "int" as INT32 (as PX4 does).

    ``min_value``/``max_value`` bound what a ground station may set (out of range is refused and the
    current value is re-sent, like PX4). ``description`` says what it does, in which unit.
    """

    name: str
    default: float
    kind: ParamType = "float"
    min_value: float = -math.inf
    max_value: float = math.inf
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must be 1..16 characters (MAVLink param_id)")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(
                f"parameter {self.name}: default {self.default} outside [{self.min_value}, {self.max_value}]"
            )


class ParamReader(Protocol):
    """What estimator/controller/commander see of the parameter store (thread-safe reads)."""

    @property
    def version(self) -> int:
        """Incremented on every accepted change; cache values and refresh when it moves."""
        ...

    def get(self, name: str) -> float:
        """The current value (ints come back as float). Unknown name -> KeyError (a bug, fail fast)."""
        ...


def require_params(params: ParamReader, names: Iterable[str], user: str) -> None:
    """KeyError naming every one of ``names`` the store lacks: what a component checks when it is built."""
    missing = []
    for name in names:
        try:
            params.get(name)
        except KeyError:
            missing.append(name)
    if missing:
        raise KeyError(f"{user} parameters missing from the store: {', '.join(missing)}")


#: A decoded HIL_GPS: altitude MSL, eph/epv 1-sigma accuracies in metres, velocity NED, ``fix_type``
#: as GPS_FIX_TYPE (3 = 3D). The message's value class itself (one type per message).
GpsSample = HilGps

#: One decoded HIL_SENSOR (the clock), with the groups that updated on this sample and the HIL_GPS
#: that arrived with it (``gps``) or since the previous frame. ``mag_frd_gauss`` is None unless all
#: three mag bits were set; the ``baro_*`` fields are None unless the full baro group (abs pressure,
#: pressure alt, temperature) was set. ``time_us`` is strictly increasing; ``dt`` to the previous
#: frame is the estimator's step. Never carries ground truth. The message's value class itself.
SensorFrame = HilSensor


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The geodetic point the local NED frame is anchored at (the EKF origin)."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float


@dataclass(frozen=True, slots=True)
class EstimatorHealth:
    """Per-sensor and per-solution health, as MAVLink SYS_STATUS and MAVSDK's health report need.

    ``*_ok`` for a sensor: present, updating at its rate, values plausible. ``attitude_ok``: the
    attitude filter has converged (tilt and heading). ``local_position_ok``: position/velocity in
    the local frame are valid (GPS-aided, variances small). ``global_position_ok``: also the origin
    is set so lat/lon can be reported.
    """

    gyro_ok: bool = False
    accel_ok: bool = False
    mag_ok: bool = False
    baro_ok: bool = False
    gps_ok: bool = False
    attitude_ok: bool = False
    local_position_ok: bool = False
    global_position_ok: bool = False


@dataclass(frozen=True, slots=True)
class EstimatorOutput:
    """The state estimate after one SensorFrame.

    ``converged`` is the estimator's own "ready to fly" verdict (all health flags needed for
    position control are good AND variances are below its thresholds); when False, ``reason`` says
    why in a short human sentence ("gps: eph 3.2 m > 1.0 m"), used verbatim in the arming refusal
    STATUSTEXT. ``origin`` is None until the first good GPS fix. ``position_ned_m`` is relative to
    the origin (or to the start point before it is set). ``quat_ned_frd`` is (w, x, y, z).
    ``acceleration_ned_m_s2`` is the estimated kinematic acceleration (gravity removed), for the
    landing detector and for feed-forward. ``local_position_updated``: the filter ran on this frame
    (PX4's vehicle_local_position publication, at the filter rate; the output-predicted state is
    fresh on every frame): the position/velocity controller runs on these frames, as PX4's
    mc_pos_control runs on vehicle_local_position updates.
    """

    time_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quat_ned_frd: np.ndarray
    angular_velocity_frd_rad_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    origin: GeoOrigin | None
    health: EstimatorHealth
    converged: bool
    reason: str = ""
    local_position_updated: bool = True

    @property
    def yaw_rad(self) -> float:
        w, x, y, z = (float(c) for c in self.quat_ned_frd)
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the navigator wants, for the control cascade, in the local NED frame about the origin.

    A NaN component means "not controlled by position" on that axis: position NaN + velocity finite
    = velocity control on that axis (e.g. landing descent at MPC_LAND_SPEED), both finite =
    position control with velocity feed-forward (the navigator moves the position setpoint smoothly
    along the path, so the controller never sees a step larger than one tick of cruise speed).
    ``yaw_rad`` NaN = hold the current heading.

    Flags: ``idle_on_ground`` — armed on the ground, not taking off yet: motors at idle (spinning,
    no lift), integrators reset; ``landing`` — descending to touch down: the controller may lower
    its thrust floor and should not wind integrators up against the ground.
    """

    time_us: int
    position_ned_m: np.ndarray = field(default_factory=_nan3)
    velocity_ned_m_s: np.ndarray = field(default_factory=_nan3)
    yaw_rad: float = math.nan
    idle_on_ground: bool = False
    landing: bool = False


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One actuator command: ``motors`` (MOTOR_COUNT values in [0, 1], PX4 rotor order) and ``aux``
    (AUX_COUNT arm/gripper channels in [-1, 1]; the controller leaves them at 0, the app fills them
    from DO_SET_ACTUATOR)."""

    motors: np.ndarray
    aux: np.ndarray = field(default_factory=lambda: np.zeros(AUX_COUNT))


class Estimator(Protocol):
    """Implemented by ``atdm_sitl.autopilot.estimation``; constructed as
    ``Estimator(vehicle: VehicleConfig, params: ParamReader)``. Single-threaded, sim time only.

    ``update(frame, defer_filter=True)`` may leave work the output does not need at once (the
    filter's side of the frame: down-sampling, the fusion step, health) for ``complete()``, which the
    app calls after it has sent its reply;
    ``update`` runs anything still pending first."""

    def update(self, frame: SensorFrame, *, defer_filter: bool = False) -> EstimatorOutput: ...

    def complete(self) -> None: ...


class Controller(Protocol):
    """Implemented by ``atdm_sitl.autopilot.control``; constructed as
    ``Controller(vehicle: VehicleConfig, params: ParamReader)``.

    ``update`` runs the cascade position -> velocity -> acceleration/thrust -> attitude -> rate ->
    allocation for one step of ``dt_s`` seconds (sim time), and equals ``update_position`` (down to
    the attitude and thrust setpoint, held) followed by ``update_attitude`` (the rest, toward the
    held setpoint). The app calls ``update_attitude`` before its reply and ``update_position`` with
    the next setpoint after it, so the outer loops' output reaches the motors one frame later, as
    PX4's rate loop runs on the gyro sample toward the latest attitude setpoint. ``reset`` clears
    integrators and filter states; the app calls it on every arming and while disarmed (then it
    sends zeros itself and calls neither).
    """

    def update(self, est: EstimatorOutput, setpoint: Setpoint, dt_s: float) -> ControlOutput: ...

    def update_position(self, est: EstimatorOutput, setpoint: Setpoint, dt_s: float) -> None: ...

    def update_attitude(self, est: EstimatorOutput, dt_s: float) -> ControlOutput: ...

    def reset(self) -> None: ...
