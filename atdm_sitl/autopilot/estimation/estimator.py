"""The estimator: sensors in (SensorFrame), state estimate and health out (EstimatorOutput).

Design (PX4 EKF2's structure, simplified; see :mod:`.ekf` for the filter):

1. **Alignment** at rest: the first ``ATDM_EKF_ALIGN`` seconds of accelerometer and magnetometer
   samples are averaged; tilt comes from the specific force (at rest it is -g in body axes), heading
   from the tilt-compensated magnetic field plus the World Magnetic Model declination at the
   vehicle's home (what PX4 stores as EKF2_MAG_DECL). The baro height reference is averaged too.
2. **Inertial prediction** at the filter rate (PX4 EKF2_PREDICT_US, 10 ms target: every second
   HIL_SENSOR, 125 Hz) from the IMU samples summed into a delta angle and a delta velocity; the
   output predictor integrates every sample (250 Hz) for the controllers and tracks the filter
   (:mod:`.output_predictor`). ``EstimatorOutput.local_position_updated`` marks the frames on which
   the filter ran (PX4 publishes vehicle_local_position then, and mc_pos_control runs on it).
3. **Corrections** at the first filter update after they arrive (at most one IMU period later), one
   scalar at a time (PX4's sequential fusion): baro height (50 Hz), magnetic
   heading only (100 Hz; the magnetometer never tilts the attitude), and, once the GPS checks have
   passed for EKF2_REQ_GPS_H, GPS horizontal position, height and 3-D velocity (EKF2_GPS_CTRL bits).
   Height as PX4 v1.16: one reference source (EKF2_HGT_REF, default GPS) is fused as it is; the
   other has its offset estimated by a :class:`~.bias_estimator.BiasEstimator` and is fused with
   the offset removed. Until GPS is used the baro is the reference (PX4's fallback), so the height
   is continuous when GPS starts (the origin's altitude is chosen so that it is). Tilt is observable through
   the velocity corrections (a tilt error makes the predicted velocity drift as g * tilt).
   Before GPS is used the vehicle is on the ground and a fake position fusion at the start point
   (EKF2's "no aiding" mode) keeps the horizontal solution bounded.
4. **GPS delay**: a fix arrives EKF2_GPS_DELAY after it was true. The filter keeps a 1 s ring
   buffer of its past position/velocity (:mod:`.delayed_state`); an innovation compares the fix
   with the buffered state at the measurement time, and every correction is applied to the current state AND to the buffered
   states (so the next fix is not compared with a state that lacks the previous correction).
   Compared with EKF2's delayed-horizon filter, this neglects how a correction would have
   propagated over the 110 ms; for position and velocity offsets that is exact to first order.
5. **Origin**: lat/lon/alt of the first fix after the checks passed; local NED about it
   (PX4's azimuthal equidistant projection, :mod:`atdm_sitl.autopilot.geo`).

``converged`` and ``reason``: see :mod:`.health`.

Simulation time only (frame.time_us); no randomness.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pygeomag import GeoMag

from atdm_sitl import rotations as quat
from atdm_sitl.autopilot.estimation.bias_estimator import BiasEstimator
from atdm_sitl.autopilot.estimation.delayed_state import DelayedStateBuffer
from atdm_sitl.autopilot.estimation.ekf import IDX_POS, IDX_VEL, ErrorStateKalmanFilter
from atdm_sitl.autopilot.estimation.health import (
    ACCEL_RANGE_M_S2,
    GPS_TIMEOUT_S,
    GYRO_RANGE_RAD_S,
    MAG_RANGE_GAUSS,
    SensorMonitor,
)
from atdm_sitl.autopilot.estimation.kernel import X_ACCEL, X_POS, X_QUAT, X_RATE, X_VEL
from atdm_sitl.autopilot.estimation.output_predictor import ImuDownSampler, OutputPredictor
from atdm_sitl.autopilot.estimation.parameters import PARAMS
from atdm_sitl.autopilot.estimation.settings import NOMINAL_DT_S, EstimatorSettings
from atdm_sitl.autopilot.geo import geo_to_ned
from atdm_sitl.autopilot.interfaces import (
    EstimatorHealth,
    EstimatorOutput,
    GeoOrigin,
    GpsSample,
    ParamReader,
    SensorFrame,
    require_params,
)
from atdm_sitl.rotations import matrix_from_euler_zyx
from atdm_sitl.vehicle.config import VehicleConfig

#: The date the World Magnetic Model is evaluated at (decimal year). The simulation has no calendar;
#: 2026.0 is the simulated date of the magnetometer model too (sensors/mag.py), so the declination
#: the estimator assumes is the one the simulated field has, as with a correctly set EKF2_MAG_DECL.
WMM_DECIMAL_YEAR = 2026.0
#: Fake position fusion before GPS is used: every 5th filter update (25 Hz), 0.5 m sigma (EKF2 uses
#: its last position with EKF2_NOAID_NOISE-like sigma while static on the ground).
FAKE_POS_DECIMATION = 5
FAKE_POS_SIGMA_M = 0.5
FAKE_POS_GATE = 10.0
#: Initial standard deviations: position/velocity at rest 0.5 m, 0.5 m/s; tilt 0.03 rad (an
#: accelerometer bias of 0.2 m/s^2 — EKF2_ABIAS_INIT — tilts the gravity alignment by 0.02 rad);
#: yaw 0.2 rad before the first heading fusion; gyro bias 0.01 rad/s, accel bias 0.2 m/s^2.
INITIAL_SIGMAS = np.array([0.5] * 3 + [0.5] * 3 + [0.03, 0.03, 0.2] + [0.01] * 3 + [0.2] * 3)
#: The attitude standard deviations behind ``attitude_ok`` are evaluated every 12th filter update
#: (~10 Hz): they change on the scale of seconds.
SIGMA_DECIMATION = 12
#: PX4 gnss_height_control: the GPS height sigma is at least 1.5 x EKF2_GPS_P_NOISE ("a typical
#: ratio of vacc/hacc") or the receiver's epv when larger.
GPS_HGT_NOISE_SCALE = 1.5
#: Bit of EKF2_GPS_CTRL (PX4: 0 lon/lat, 1 altitude, 2 3D velocity).
GPS_CTRL_POS, GPS_CTRL_HGT, GPS_CTRL_VEL = 1, 2, 4
#: A cap on the step after a stall (s).
MAX_DT_S = 0.05


def magnetic_declination_rad(lat_deg: float, lon_deg: float, alt_msl_m: float) -> float:
    """WMM declination (east of true north positive) at a place, on :data:`WMM_DECIMAL_YEAR`."""
    result = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=alt_msl_m / 1000.0, time=WMM_DECIMAL_YEAR)
    return math.radians(result.d)


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Estimator:
    """Implements :class:`atdm_sitl.autopilot.interfaces.Estimator`. ``params`` must hold
    :data:`atdm_sitl.autopilot.estimation.PARAMS`. Single-threaded; feed every SensorFrame in order."""

    def __init__(self, vehicle: VehicleConfig, params: ParamReader) -> None:
        require_params(params, (s.name for s in PARAMS), "estimator")
        self._params = params
        self._param_version = params.version
        self._cfg = EstimatorSettings.read(params)
        env = vehicle.environment
        self._declination_rad = magnetic_declination_rad(env.home_lat_deg, env.home_lon_deg, env.home_alt_m)
        self._ekf = ErrorStateKalmanFilter(env.gravity_m_s2)
        self._out = OutputPredictor(env.gravity_m_s2, self._cfg.tau_vel_s, self._cfg.tau_pos_s)
        self._downsampler = ImuDownSampler(self._cfg.predict_dt_s, NOMINAL_DT_S)
        self._filter_updates = 0
        # The filter side of a frame update(defer_filter=True) left for complete(): (gyro, accel,
        # dt_s, time_us); and whether a filter step ran since the last output (that output reports
        # local_position_updated).
        self._deferred: tuple | None = None
        self._completed = False
        # Measurements waiting for the next filter update (the latest of each kind).
        self._pending_baro_m: float | None = None
        self._pending_mag: tuple | None = None
        self._pending_gps: GpsSample | None = None
        self._gravity = env.gravity_m_s2
        self._last_time_us: int | None = None
        self._frames = 0
        self._sigmas = (math.inf, math.inf)
        self._health_cache: tuple[EstimatorHealth, str] | None = None
        # alignment
        self._aligned = False
        self._align_start_us: int | None = None
        self._accel_sum = np.zeros(3)
        self._accel_n = 0
        self._mag_sum = np.zeros(3)
        self._mag_n = 0
        self._baro_sum = 0.0
        self._baro_n = 0
        self._baro_ref_m = 0.0
        # Offsets of the non-reference height source (only one is active, see EKF2_HGT_REF).
        self._baro_bias = BiasEstimator()
        self._gps_hgt_bias = BiasEstimator()
        self._last_baro_fusion_t_us: int | None = None
        self._last_gps_hgt_fusion_us: int | None = None
        self._sensors = SensorMonitor()
        self._last_gps_fusion_us: int | None = None
        self._origin: GeoOrigin | None = None
        self._buffer = DelayedStateBuffer()

    # ------------------------------------------------------------------------------------ public
    @property
    def origin(self) -> GeoOrigin | None:
        return self._origin

    def update(self, frame: SensorFrame, *, defer_filter: bool = False) -> EstimatorOutput:
        """The estimate at ``frame``'s time. With ``defer_filter`` the filter's part of the frame (the
        IMU down-sampler, and the filter step and health evaluation when that completes an interval)
        runs in :meth:`complete` instead (the app calls it after sending its reply, while the
        simulator steps): the output then comes from the output predictor alone, and the correction
        reaches the output, and ``local_position_updated``, from the next frame on, one IMU period
        later. PX4 has no such wait in its reply either: its rate loop runs on the gyro sample beside
        EKF2, not after it. A deferred step still pending when the next frame arrives runs first."""
        self.complete()
        if self._params.version != self._param_version:
            self._param_version = self._params.version
            self._cfg = EstimatorSettings.read(self._params)
        t = frame.time_us
        dt = NOMINAL_DT_S if self._last_time_us is None else (t - self._last_time_us) * 1e-6
        if dt <= 0.0:
            raise ValueError(f"SensorFrame time must increase: {t} us after {self._last_time_us} us")
        dt = min(dt, MAX_DT_S)
        self._last_time_us = t
        self._frames += 1
        sensors = self._sensors
        accel = frame.accel_frd_m_s2.tolist()
        gyro = frame.gyro_frd_rad_s.tolist()
        a2 = accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2]
        g2 = gyro[0] * gyro[0] + gyro[1] * gyro[1] + gyro[2] * gyro[2]
        # (NaN fails both comparisons, inf the range.)
        sensors.imu_plausible = a2 < ACCEL_RANGE_M_S2**2 and g2 < GYRO_RANGE_RAD_S**2
        mag = frame.mag_frd_gauss
        if mag is not None:
            mag = mag.tolist()
            norm = math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
            sensors.mag_plausible = MAG_RANGE_GAUSS[0] <= norm <= MAG_RANGE_GAUSS[1]
            sensors.last_mag_us = t
        baro = frame.baro_pressure_alt_m
        if baro is not None and math.isfinite(baro):
            sensors.last_baro_us = t
        else:
            baro = None
        if frame.gps is not None:
            sensors.on_gps(frame.gps, t, self._cfg)

        updated = False
        if not self._aligned:
            self._align(frame, t)
            updated = self._aligned
            if updated:
                self._health_cache = None  # aligned now: evaluate it for this frame's output
        elif sensors.imu_plausible:
            ekf = self._ekf
            gyro_a, accel_a = frame.gyro_frd_rad_s, frame.accel_frd_m_s2
            self._out.update(gyro_a, accel_a, dt, ekf.gyro_bias, ekf.accel_bias)
            if baro is not None:
                self._pending_baro_m = baro
            if mag is not None and sensors.mag_plausible:
                self._pending_mag = mag
            if frame.gps is not None:
                self._pending_gps = frame.gps
            if defer_filter:
                self._deferred = (gyro_a, accel_a, dt, t)
            else:
                updated = self._filter_sample(gyro_a, accel_a, dt, t)
        updated, self._completed = updated or self._completed, False
        return self._output(t, updated)

    def complete(self) -> None:
        """Run the filter's part of the frame :meth:`update` deferred, if any (see there)."""
        if self._deferred is not None:
            args, self._deferred = self._deferred, None
            self._completed = self._filter_sample(*args)

    def _filter_sample(self, gyro: np.ndarray, accel: np.ndarray, dt: float, t: int) -> bool:
        """The filter's side of one IMU sample: into the down-sampler, and a filter step when that
        completes an interval (returns whether it did)."""
        interval = self._downsampler.add(gyro, accel, dt)
        if interval is None:
            return False
        self._filter_update(interval, t)
        return True

    def _filter_update(self, interval: tuple, t: int) -> None:
        """One filter step: predict over the summed interval, fuse what arrived, correct the output."""
        ekf = self._ekf
        delta_angle, delta_velocity, dt = interval
        ekf.predict(delta_angle, delta_velocity, dt, self._cfg.noise)
        self._filter_updates += 1
        self._buffer.push(t, ekf.pos, ekf.vel)
        if self._pending_baro_m is not None:
            self._fuse_baro(self._pending_baro_m, t)
            self._pending_baro_m = None
        if self._pending_mag is not None:
            self._fuse_heading(self._pending_mag)
            self._pending_mag = None
        if self._pending_gps is not None:
            self._on_gps_fusion(self._pending_gps, t)
            self._pending_gps = None
        if self._origin is None and self._filter_updates % FAKE_POS_DECIMATION == 0:
            self._fuse_fake_position()
        self._out.correct(ekf.quat, ekf.vel, ekf.pos, dt)
        # Health follows the filter: evaluated here, at the filter rate (deferred with it), and
        # reused by the frames in between (its timeouts are 0.2 s and longer).
        self._health_cache = self._health(t)

    # ------------------------------------------------------------------------------------ alignment
    def _align(self, frame: SensorFrame, t: int) -> None:
        if self._align_start_us is None:
            self._align_start_us = t
        if self._sensors.imu_plausible:
            self._accel_sum += frame.accel_frd_m_s2
            self._accel_n += 1
        if frame.mag_frd_gauss is not None and self._sensors.mag_plausible:
            self._mag_sum += frame.mag_frd_gauss
            self._mag_n += 1
        if frame.baro_pressure_alt_m is not None and math.isfinite(frame.baro_pressure_alt_m):
            self._baro_sum += frame.baro_pressure_alt_m
            self._baro_n += 1
        waiting = (t - self._align_start_us) * 1e-6 < self._cfg.align_s
        if waiting or not (self._accel_n and self._mag_n and self._baro_n):
            return
        f = self._accel_sum / self._accel_n
        # At rest the specific force is -g along body "up": f_frd = R^T (0, 0, -g).
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
        level = matrix_from_euler_zyx(roll, pitch, 0.0)
        m = level @ (self._mag_sum / self._mag_n)
        yaw = math.atan2(-m[1], m[0]) + self._declination_rad
        q0 = quat.from_matrix(matrix_from_euler_zyx(roll, pitch, yaw))
        self._ekf.initialise(q0, INITIAL_SIGMAS)
        self._out.reset(self._ekf.quat, self._ekf.vel, self._ekf.pos)
        self._out.rate = tuple(frame.gyro_frd_rad_s.tolist())
        self._downsampler.reset()
        self._baro_ref_m = self._baro_sum / self._baro_n
        self._aligned = True
        self._buffer.push(t, self._ekf.pos, self._ekf.vel)

    # ------------------------------------------------------------------------------------ fusion
    def _gps_height_active(self, t: int) -> bool:
        """GPS height fused recently (within GPS_TIMEOUT_S): only then is GPS the height reference."""
        last = self._last_gps_hgt_fusion_us
        return last is not None and (t - last) * 1e-6 <= GPS_TIMEOUT_S

    def _fuse_baro(self, pressure_alt_m: float, t: int) -> None:
        c = self._cfg
        if not c.baro_ctrl:
            return
        ekf = self._ekf
        p0, v0 = ekf.pos, ekf.vel
        z = -(pressure_alt_m - self._baro_ref_m)  # baro height, down, about the alignment reference
        var = c.baro_noise_m**2
        bias = self._baro_bias
        dt = 0.0 if self._last_baro_fusion_t_us is None else (t - self._last_baro_fusion_t_us) * 1e-6
        self._last_baro_fusion_t_us = t
        secondary = c.hgt_ref_gps and self._gps_height_active(t)
        # The innovation with the current offset (none while the baro is the reference), then the
        # offset updated from this sample (PX4's order), then the fusion. The offset is tracked while
        # the baro is still the reference too, so when GPS takes over, the baro already agrees with
        # the state instead of pulling it toward the alignment reference for seconds.
        innovation = z - (bias.bias if secondary else 0.0) - ekf.pos[2]
        if c.hgt_ref_gps:
            bias.predict(dt, var)
            bias.fuse(z - ekf.pos[2], var + float(ekf.covariance[IDX_POS + 2, IDX_POS + 2]))
        if ekf.fuse_state(IDX_POS + 2, innovation, var, c.baro_gate).accepted:
            self._buffer.carry(p0, v0, ekf.pos, ekf.vel)

    def _fuse_gps_height(self, gps: GpsSample, past_down_m: float, t: int) -> bool:
        """GPS height (down about the origin) against the state at the measurement time."""
        c = self._cfg
        ekf = self._ekf
        assert self._origin is not None  # the first GPS fix sets it, before any height fusion
        z = self._origin.alt_msl_m - gps.alt_msl_m
        var = max(gps.epv_m, GPS_HGT_NOISE_SCALE * c.gps_pos_noise_m) ** 2
        if c.hgt_ref_gps:
            innovation = z - past_down_m
        else:
            # GPS as the secondary source, its offset against the baro-referenced height estimated.
            bias = self._gps_hgt_bias
            last = self._last_gps_hgt_fusion_us
            innovation = z - bias.bias - past_down_m
            bias.predict(0.0 if last is None else (t - last) * 1e-6, var)
            bias.fuse(z - past_down_m, var + float(ekf.covariance[IDX_POS + 2, IDX_POS + 2]))
        ok = self._fuse_axes(IDX_POS + 2, [innovation], var, c.gps_pos_gate)
        if ok:
            self._last_gps_hgt_fusion_us = t
        return ok

    def _fuse_heading(self, mag_frd_gauss: Sequence[float]) -> None:
        ekf = self._ekf
        r = ekf.rot
        mx, my, mz = mag_frd_gauss
        mn = r[0] * mx + r[1] * my + r[2] * mz
        me = r[3] * mx + r[4] * my + r[5] * mz
        if math.hypot(mn, me) < 0.05:
            return  # no usable horizontal component
        innovation = _wrap_pi(self._declination_rad - math.atan2(me, mn))
        # 5-sigma-of-innovation gate is generous for heading; a wrong alignment would need a reset
        # rather than a rejection, so the gate is wide (PX4 EKF2_HDG_GATE default 2.6 on 0.3 rad).
        p0, v0 = ekf.pos, ekf.vel
        indices, h = ekf.yaw_jacobian()
        if ekf.fuse_sparse(indices, h, innovation, self._cfg.head_noise_rad**2, 10.0).accepted:
            self._buffer.carry(p0, v0, ekf.pos, ekf.vel)

    def _fuse_fake_position(self) -> None:
        ekf = self._ekf
        p0, v0 = ekf.pos, ekf.vel
        var = FAKE_POS_SIGMA_M**2
        # Both axes gated with the prior, then fused one after the other (PX4: all axes or none).
        if all(ekf.pos[i] ** 2 <= ekf.innovation_variance(i, var) * FAKE_POS_GATE**2 for i in (0, 1)):
            for i in (0, 1):
                ekf.fuse_state(IDX_POS + i, -ekf.pos[i], var, math.inf)
            self._buffer.carry(p0, v0, ekf.pos, ekf.vel)

    def _fuse_axes(self, first_index: int, innovations: list, variance: float, gate: float) -> bool:
        """Fuse direct measurements of consecutive states: gated together on the prior (all axes or
        none, as EKF2 does for GPS), then fused sequentially."""
        ekf = self._ekf
        for i, innov in enumerate(innovations):
            if not innov * innov <= ekf.innovation_variance(first_index + i, variance) * gate * gate:
                return False
        p0, v0 = ekf.pos, ekf.vel
        for i, innov in enumerate(innovations):
            # The innovation against the state as the previous axes left it (sequential fusion).
            k = first_index + i
            current = (ekf.pos + ekf.vel)[k]
            before = (p0 + v0)[k]
            ekf.fuse_state(k, innov - (current - before), variance, math.inf)
        self._buffer.carry(p0, v0, ekf.pos, ekf.vel)
        return True

    def _on_gps_fusion(self, gps: GpsSample, t: int) -> None:
        c = self._cfg
        ekf = self._ekf
        if gps.fix_type < 3:
            return
        if self._origin is None:
            sensors = self._sensors
            if sensors.gps_check_reason or sensors.gps_checks_held_s(t) < c.req_gps_hold_s:
                return
            # Origin: the point where the vehicle was when this fix was measured, so the local
            # position continues (the horizontal position is reset onto the fix below).
            past = self._buffer.at(t - c.gps_delay_us)
            self._origin = GeoOrigin(gps.lat_deg, gps.lon_deg, gps.alt_msl_m + float(past[2]))
            self._declination_rad = magnetic_declination_rad(gps.lat_deg, gps.lon_deg, gps.alt_msl_m)
            dn, de = ekf.pos[0] - float(past[0]), ekf.pos[1] - float(past[1])
            n0, e0 = ekf.pos[0], ekf.pos[1]
            ekf.reset_horizontal_position(dn, de, max(gps.eph_m, c.gps_pos_noise_m))
            self._buffer.carry_horizontal(n0, e0, ekf.pos[0], ekf.pos[1])
            self._out.shift_position(ekf.pos[0] - n0, ekf.pos[1] - e0, 0.0)
        o = self._origin
        north, east = geo_to_ned(o.lat_deg, o.lon_deg, gps.lat_deg, gps.lon_deg)
        past = self._buffer.at(t - c.gps_delay_us).tolist()
        pos_ok = hgt_ok = vel_ok = False
        if c.gps_ctrl & GPS_CTRL_POS:
            pos_ok = self._fuse_axes(
                IDX_POS, [north - past[0], east - past[1]], max(gps.eph_m, c.gps_pos_noise_m) ** 2, c.gps_pos_gate
            )
            past = self._buffer.at(t - c.gps_delay_us).tolist()
        if c.gps_ctrl & GPS_CTRL_HGT:
            hgt_ok = self._fuse_gps_height(gps, past[2], t)
            past = self._buffer.at(t - c.gps_delay_us).tolist()
        if c.gps_ctrl & GPS_CTRL_VEL:
            # The velocity innovation against the past state as the position fusion left it.
            vn, ve, vd = gps.velocity_ned_m_s.tolist()
            vel_ok = self._fuse_axes(
                IDX_VEL, [vn - past[3], ve - past[4], vd - past[5]], c.gps_vel_noise_m_s**2, c.gps_vel_gate
            )
        if pos_ok or hgt_ok or vel_ok:
            self._last_gps_fusion_us = t

    # ------------------------------------------------------------------------------------ output
    def _output(self, t: int, updated: bool) -> EstimatorOutput:
        cached = self._health_cache
        if not self._aligned or cached is None or cached[0].accel_ok != self._sensors.imu_plausible:
            cached = self._health_cache = self._health(t)
        health, reason = cached
        if self._aligned:
            x = self._out.state
            return EstimatorOutput(
                t,
                x[X_POS : X_POS + 3].copy(),
                x[X_VEL : X_VEL + 3].copy(),
                x[X_QUAT : X_QUAT + 4].copy(),
                x[X_RATE : X_RATE + 3].copy(),
                x[X_ACCEL : X_ACCEL + 3].copy(),
                self._origin,
                health,
                not reason,
                reason,
                updated,
            )
        return EstimatorOutput(
            t,
            np.zeros(3),
            np.zeros(3),
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            np.zeros(3),
            None,
            health,
            False,
            reason,
            False,
        )

    def _health(self, t: int) -> tuple[EstimatorHealth, str]:
        """Health flags and the first unmet condition. Evaluated on filter updates (125 Hz) and while
        aligning; the frames between reuse them (timeouts are 0.2 s and longer)."""
        ekf = self._ekf
        if not self._aligned:
            self._sigmas = (math.inf, math.inf)
        elif self._filter_updates % SIGMA_DECIMATION == 0 or not math.isfinite(self._sigmas[0]):
            self._sigmas = (ekf.tilt_sigma_rad(), ekf.yaw_sigma_rad())
        tilt_sd, yaw_sd = self._sigmas
        return self._sensors.health(
            t,
            self._cfg,
            alignment_reason=self._alignment_reason(),
            tilt_sd=tilt_sd,
            yaw_sd=yaw_sd,
            origin=self._origin,
            last_gps_fusion_us=self._last_gps_fusion_us,
        )

    def _alignment_reason(self) -> str:
        if self._aligned:
            return ""
        if not self._mag_n:
            return "attitude not converged: waiting for magnetometer"
        if not self._baro_n:
            return "attitude not converged: waiting for barometer"
        return "attitude not converged: aligning"
