"""Which of the estimator's sensors can be used, and the health it reports.

A sensor is healthy when its samples are plausible and recent; GPS must also pass the EKF2_REQ_*
quality checks before it may set the origin. ``converged`` needs every sensor healthy, the attitude
converged (tilt and yaw standard deviations under ATDM_EKF_TILT_SD / ATDM_EKF_YAW_SD), the origin
set, GPS fused within EKF2_NOAID_TOUT and the latest fix passing the GPS checks. ``reason`` names
the first unmet condition with its numbers (what ``EstimatorOutput.reason`` and the arming checks
show).
"""

from __future__ import annotations

import math

from atdm_sitl.autopilot.estimation.settings import EstimatorSettings
from atdm_sitl.autopilot.interfaces import EstimatorHealth, GeoOrigin, GpsSample

#: A sensor counts as updating if its last sample is younger than this (s): ~10 periods of the mag
#: (100 Hz) and baro (50 Hz), 5 periods of a 10 Hz GPS.
MAG_TIMEOUT_S = 0.2
BARO_TIMEOUT_S = 0.2
GPS_TIMEOUT_S = 0.5
#: Plausibility bounds: the IMU's range (ADIS16448: 18 g, 1000 deg/s) and the Earth's field (0.25-0.65 G).
ACCEL_RANGE_M_S2 = 18 * 9.80665
GYRO_RANGE_RAD_S = math.radians(1000.0)
MAG_RANGE_GAUSS = (0.1, 1.5)


class SensorMonitor:
    """The estimator's sensor bookkeeping: plausibility and time of the latest sample of each sensor
    (the estimator writes these as frames arrive) and the GPS quality checks."""

    def __init__(self) -> None:
        self.imu_plausible = False
        self.mag_plausible = False
        self.last_mag_us: int | None = None
        self.last_baro_us: int | None = None
        self.last_gps_us: int | None = None
        self.last_gps: GpsSample | None = None
        self.gps_checks_since_us: int | None = None
        #: Why the latest fix fails the GPS checks ("" when it passes).
        self.gps_check_reason = "gps: no fix received"
        self._flags: tuple[tuple[bool, ...], EstimatorHealth] | None = None

    def on_gps(self, gps: GpsSample, t: int, c: EstimatorSettings) -> None:
        """A fix arrived at ``t``: the EKF2_REQ_* checks, and since when they have held."""
        self.last_gps_us = t
        self.last_gps = gps
        if gps.fix_type < 3:
            reason = f"gps: no 3D fix (fix type {gps.fix_type})"
        elif gps.satellites_visible < c.req_nsats:
            reason = f"gps: {gps.satellites_visible} satellites < {c.req_nsats}"
        elif gps.eph_m > c.req_eph_m:
            reason = f"gps: eph {gps.eph_m:.1f} m > {c.req_eph_m:.1f} m"
        elif gps.epv_m > c.req_epv_m:
            reason = f"gps: epv {gps.epv_m:.1f} m > {c.req_epv_m:.1f} m"
        else:
            reason = ""
        if reason:
            self.gps_checks_since_us = None
        elif self.gps_checks_since_us is None:
            self.gps_checks_since_us = t
        self.gps_check_reason = reason

    def gps_checks_held_s(self, t: int) -> float:
        return 0.0 if self.gps_checks_since_us is None else (t - self.gps_checks_since_us) * 1e-6

    def health(
        self,
        t: int,
        c: EstimatorSettings,
        *,
        alignment_reason: str,
        tilt_sd: float,
        yaw_sd: float,
        origin: GeoOrigin | None,
        last_gps_fusion_us: int | None,
    ) -> tuple[EstimatorHealth, str]:
        """Health flags and the first unmet condition at ``t``. ``alignment_reason`` is why the filter
        is not aligned yet ("" once it is)."""

        def fresh(last: int | None, timeout_s: float) -> bool:
            return last is not None and (t - last) * 1e-6 <= timeout_s

        aligned = not alignment_reason
        imu_ok = self.imu_plausible
        mag_ok = self.mag_plausible and fresh(self.last_mag_us, MAG_TIMEOUT_S)
        baro_ok = fresh(self.last_baro_us, BARO_TIMEOUT_S)
        gps_ok = fresh(self.last_gps_us, GPS_TIMEOUT_S) and self.last_gps is not None and self.last_gps.fix_type >= 3
        attitude_ok = aligned and imu_ok and tilt_sd < c.tilt_sd_max_rad and yaw_sd < c.yaw_sd_max_rad
        local_ok = (
            attitude_ok
            and origin is not None
            and last_gps_fusion_us is not None
            and t - last_gps_fusion_us <= c.noaid_timeout_us
        )
        global_ok = local_ok and origin is not None
        # EstimatorHealth's field order; a new (frozen) object only when a flag changed.
        flags = (imu_ok, imu_ok, mag_ok, baro_ok, gps_ok, attitude_ok, local_ok, global_ok)
        if self._flags is None or self._flags[0] != flags:
            self._flags = (flags, EstimatorHealth(*flags))
        h = self._flags[1]
        return h, self._reason(t, c, h, alignment_reason, tilt_sd, yaw_sd, origin)

    def _reason(
        self,
        t: int,
        c: EstimatorSettings,
        h: EstimatorHealth,
        alignment_reason: str,
        tilt_sd: float,
        yaw_sd: float,
        origin: GeoOrigin | None,
    ) -> str:
        if not h.accel_ok:
            return "imu: no plausible accelerometer/gyro data"
        if alignment_reason:
            return alignment_reason
        if not h.mag_ok:
            return "magnetometer: no plausible data"
        if not h.baro_ok:
            return "barometer: no data"
        if not h.attitude_ok:
            return (
                f"attitude not converged: tilt sd {math.degrees(tilt_sd):.1f} deg, "
                f"yaw sd {math.degrees(yaw_sd):.1f} deg"
            )
        if not h.gps_ok:
            return "gps: no fix" if self.last_gps is None else "gps: no recent 3D fix"
        if self.gps_check_reason:
            return self.gps_check_reason
        if origin is None:
            return f"gps: checks passing for {self.gps_checks_held_s(t):.1f} s < {c.req_gps_hold_s:.1f} s"
        if not h.local_position_ok:
            return "local position not valid: gps not fused recently"
        return ""
