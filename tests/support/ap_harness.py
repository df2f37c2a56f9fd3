"""Test helper (not collected): the embedded autopilot's estimator and controller flying the REAL
MuJoCo plant through the REAL sensor models, in one process, in lockstep.

One tick (4 ms, the IMU period; the physics runs at 1 kHz underneath), the order of
``atdm_sitl.sim.lockstep.LockstepLoop.tick`` with the socket replaced by the message builders::

    truth = plant.truth(); frame = sensors.sample(truth)       # plant side
    msg = hil_sensor(frame) [+ hil_gps(frame.gps)]              # what goes on the wire
    est = estimator.update(decoded(msg)); out = controller.update(est, setpoint, dt)
    plant.set_rotor_commands(out.motors); plant.step(4)

The HIL messages are built by the real builders and read back in the units the wire carries
(GPS lat/lon in 1e-7 deg, alt mm, eph/epv cm, velocity cm/s), so the estimator sees what a HIL client
would decode. Ground truth is only recorded, never fed to the autopilot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from atdm_sitl.autopilot import control, estimation
from atdm_sitl.autopilot.geo import geo_to_ned
from atdm_sitl.autopilot.interfaces import EstimatorOutput, GpsSample, SensorFrame, Setpoint
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.plant.plant import Plant
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.suite import SensorFrame as PlantSensorFrame
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.sim.hil_convert import hil_gps, hil_sensor
from atdm_sitl.vehicle.config import VehicleConfig


def decode_frame(frame: PlantSensorFrame) -> SensorFrame:
    """A SensorFrame as a HIL client gets it from HIL_SENSOR (+ HIL_GPS): the message values, the
    GPS through its encoder and decoder (its wire units: degE7, mm, cm), the IMU without the float32
    rounding of the wire."""
    s = hil_sensor(frame)
    if frame.gps is not None:
        layout = GpsSample.SPEC.payload
        s.gps = GpsSample.from_payload(layout.unpack(hil_gps(frame.gps).pack_payload()))
    return s


@dataclass
class Log:
    """Per-tick records (lists of arrays), for assertions after a run."""

    time_s: list[float] = field(default_factory=list)
    truth_pos_local: list[np.ndarray] = field(default_factory=list)  # truth in the estimator's local frame
    est_pos: list[np.ndarray] = field(default_factory=list)
    truth_quat: list[np.ndarray] = field(default_factory=list)
    est_quat: list[np.ndarray] = field(default_factory=list)
    truth_vel: list[np.ndarray] = field(default_factory=list)
    est_vel: list[np.ndarray] = field(default_factory=list)
    motors: list[np.ndarray] = field(default_factory=list)
    converged: list[bool] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in vars(self).items()}


SetpointFn = Callable[[EstimatorOutput], Setpoint]


class ClosedLoop:
    """Plant + sensors + estimator + controller. ``params`` holds navigation + estimation + control
    parameters (the app's store); tests may set values before or during a run."""

    def __init__(
        self,
        vehicle: VehicleConfig,
        *,
        variant: str = "atdm",
        seed: int = 1,
        sensors: SensorsConfig | None = None,
        overrides: dict[str, float] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.plant = Plant(vehicle, variant)
        self.sensors = SensorSuite(sensors or SensorsConfig(), vehicle.environment, np.random.default_rng(seed))
        self.params = ParamStore((*NAVIGATION_PARAMS, *estimation.PARAMS, *control.PARAMS))
        for name, value in (overrides or {}).items():
            if not self.params.set(name, value):
                raise ValueError(f"cannot set {name} = {value}")
        self.estimator = estimation.Estimator(vehicle, self.params)
        self.controller = control.Controller(vehicle, self.params)
        self.steps_per_tick = round(self.sensors.tick_us * 1e-6 / self.plant.physics_dt_s)
        self.dt_s = self.sensors.tick_us * 1e-6
        self.plant.step(self.steps_per_tick)  # the HIL clock starts above zero
        self.est: EstimatorOutput | None = None
        self.truth: VehicleTruth = self.plant.truth()
        self.armed = False
        #: Set to a Commander to let it decide arming and setpoints each tick (as the app does).
        self.commander = None
        self._was_armed = False
        self.log = Log()

    def truth_local(self, truth: VehicleTruth) -> np.ndarray:
        """Truth position in the estimator's local frame (about its origin), via the same geodesy
        the sensors (pymap3d) and the estimator (PX4 projection) use. Before the origin: home frame."""
        origin = self.est.origin if self.est is not None else None
        if origin is None:
            return truth.position_ned_m.copy()
        g = self.sensors.geodetic.exact(truth.position_ned_m)
        n, e = geo_to_ned(origin.lat_deg, origin.lon_deg, g.lat_deg, g.lon_deg)
        return np.array([n, e, origin.alt_msl_m - g.alt_m])

    def run(
        self, duration_s: float, setpoint: SetpointFn | None = None, on_tick: Callable[[ClosedLoop], None] | None = None
    ) -> None:
        """Simulate ``duration_s``; motors off unless ``armed`` (then the controller flies ``setpoint``).
        With :attr:`commander` set, the commander's output is the setpoint and it decides ``armed``."""
        ticks = int(round(duration_s / self.dt_s))
        for _ in range(ticks):
            truth = self.plant.truth()
            self.truth = truth
            frame = decode_frame(self.sensors.sample(truth))
            self.frame = frame
            est = self.estimator.update(frame)
            self.est = est
            if self.commander is not None:
                sp = self.commander.step(est)
                self.armed = self.commander.armed
                if self.armed and not self._was_armed:
                    self.controller.reset()
                self._was_armed = self.armed
                setpoint = lambda _est, _sp=sp: _sp
            if self.armed and setpoint is not None:
                motors = self.controller.update(est, setpoint(est), self.dt_s).motors
            else:
                self.controller.reset()
                motors = np.zeros(6)
            if on_tick is not None:
                on_tick(self)
            self.plant.set_rotor_commands(motors)
            self.plant.step(self.steps_per_tick)
            lg = self.log
            lg.time_s.append(truth.time_us * 1e-6)
            lg.truth_pos_local.append(self.truth_local(truth))
            lg.est_pos.append(est.position_ned_m)
            lg.truth_quat.append(truth.quat_ned_frd)
            lg.est_quat.append(est.quat_ned_frd)
            lg.truth_vel.append(truth.velocity_ned_m_s)
            lg.est_vel.append(est.velocity_ned_m_s)
            lg.motors.append(motors)
            lg.converged.append(est.converged)
