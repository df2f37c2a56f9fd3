"""The estimator's settings, read from the parameter store (EKF2_* and ATDM_EKF_* of :data:`.parameters.PARAMS`).

Read once at start and again whenever the store's version changes, so a PARAM_SET takes effect at
the next frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from atdm_sitl.autopilot.estimation.ekf import ProcessNoise
from atdm_sitl.autopilot.interfaces import ParamReader

#: A nominal step for the first frame (s): the 250 Hz HIL_SENSOR period; also the step the process
#: noise is specified for.
NOMINAL_DT_S = 0.004


@dataclass(frozen=True, slots=True)
class EstimatorSettings:
    gps_delay_us: int
    req_eph_m: float
    req_epv_m: float
    req_nsats: int
    req_gps_hold_s: float
    gps_pos_noise_m: float
    gps_vel_noise_m_s: float
    gps_pos_gate: float
    gps_vel_gate: float
    baro_noise_m: float
    baro_gate: float
    head_noise_rad: float
    hgt_ref_gps: bool
    gps_ctrl: int
    baro_ctrl: bool
    noise: ProcessNoise
    noaid_timeout_us: int
    predict_dt_s: float
    tau_vel_s: float
    tau_pos_s: float
    align_s: float
    tilt_sd_max_rad: float
    yaw_sd_max_rad: float

    @classmethod
    def read(cls, p: ParamReader) -> EstimatorSettings:
        return cls(
            gps_delay_us=int(round(p.get("EKF2_GPS_DELAY") * 1000.0)),
            req_eph_m=p.get("EKF2_REQ_EPH"),
            req_epv_m=p.get("EKF2_REQ_EPV"),
            req_nsats=int(p.get("EKF2_REQ_NSATS")),
            req_gps_hold_s=p.get("EKF2_REQ_GPS_H"),
            gps_pos_noise_m=p.get("EKF2_GPS_P_NOISE"),
            gps_vel_noise_m_s=p.get("EKF2_GPS_V_NOISE"),
            gps_pos_gate=p.get("EKF2_GPS_P_GATE"),
            gps_vel_gate=p.get("EKF2_GPS_V_GATE"),
            baro_noise_m=p.get("EKF2_BARO_NOISE"),
            baro_gate=p.get("EKF2_BARO_GATE"),
            head_noise_rad=p.get("EKF2_HEAD_NOISE"),
            hgt_ref_gps=int(p.get("EKF2_HGT_REF")) == 1,
            gps_ctrl=int(p.get("EKF2_GPS_CTRL")),
            baro_ctrl=int(p.get("EKF2_BARO_CTRL")) == 1,
            noise=ProcessNoise(
                p.get("EKF2_ACC_NOISE"),
                p.get("EKF2_GYR_NOISE"),
                p.get("EKF2_ACC_B_NOISE"),
                p.get("EKF2_GYR_B_NOISE"),
                NOMINAL_DT_S,
            ),
            noaid_timeout_us=int(p.get("EKF2_NOAID_TOUT")),
            predict_dt_s=p.get("EKF2_PREDICT_US") * 1e-6,
            tau_vel_s=p.get("EKF2_TAU_VEL"),
            tau_pos_s=p.get("EKF2_TAU_POS"),
            align_s=p.get("ATDM_EKF_ALIGN"),
            tilt_sd_max_rad=math.radians(p.get("ATDM_EKF_TILT_SD")),
            yaw_sd_max_rad=math.radians(p.get("ATDM_EKF_YAW_SD")),
        )
