"""The controller's gains and limits, read from the parameter store: again whenever its version
changes, so a PARAM_SET takes effect at the next frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.interfaces import ParamReader


@dataclass(frozen=True, slots=True)
class ControllerGains:
    """The cascade's gains and limits, read from the parameter store (PX4 MPC_*/MC_* and ATDM_*)."""

    pos_p: np.ndarray
    vel_p: np.ndarray
    vel_i: np.ndarray
    vel_d: np.ndarray
    veld_lp_hz: float
    xy_vel_max: float
    z_vel_max_up: float
    z_vel_max_dn: float
    thr_hover: float
    thr_min: float
    thr_max: float
    tilt_max_rad: float
    att_p: np.ndarray  # roll, pitch, roll-pitch again for yaw (PX4), with yaw_weight separate
    yaw_weight: float
    rate_max: np.ndarray
    rate_p: np.ndarray
    rate_i: np.ndarray
    rate_d: np.ndarray
    dterm_hz: float
    idle: float
    eso: bool
    eso_att_w: float
    eso_pos_w: float

    @classmethod
    def read(cls, p: ParamReader) -> ControllerGains:
        g = p.get
        roll_p, pitch_p, yaw_p = g("MC_ROLL_P"), g("MC_PITCH_P"), g("MC_YAW_P")
        rp = 0.5 * (roll_p + pitch_p)
        return cls(
            pos_p=np.array([g("MPC_XY_P"), g("MPC_XY_P"), g("MPC_Z_P")]),
            vel_p=np.array([g("MPC_XY_VEL_P_ACC"), g("MPC_XY_VEL_P_ACC"), g("MPC_Z_VEL_P_ACC")]),
            vel_i=np.array([g("MPC_XY_VEL_I_ACC"), g("MPC_XY_VEL_I_ACC"), g("MPC_Z_VEL_I_ACC")]),
            vel_d=np.array([g("MPC_XY_VEL_D_ACC"), g("MPC_XY_VEL_D_ACC"), g("MPC_Z_VEL_D_ACC")]),
            veld_lp_hz=g("MPC_VELD_LP"),
            xy_vel_max=g("MPC_XY_VEL_MAX"),
            z_vel_max_up=g("MPC_Z_VEL_MAX_UP"),
            z_vel_max_dn=g("MPC_Z_VEL_MAX_DN"),
            thr_hover=g("MPC_THR_HOVER"),
            thr_min=g("MPC_THR_MIN"),
            thr_max=g("MPC_THR_MAX"),
            tilt_max_rad=math.radians(g("MPC_TILTMAX_AIR")),
            # PX4 AttitudeControl::setProportionalGain: yaw weight = yaw gain / roll-pitch gain, and
            # the yaw component of the gain vector becomes the roll-pitch gain.
            att_p=np.array([roll_p, pitch_p, rp]),
            yaw_weight=min(1.0, max(0.0, yaw_p / rp)) if rp > 0 else 0.0,
            rate_max=np.radians([g("MC_ROLLRATE_MAX"), g("MC_PITCHRATE_MAX"), g("MC_YAWRATE_MAX")]),
            rate_p=np.array([g("MC_ROLLRATE_P"), g("MC_PITCHRATE_P"), g("MC_YAWRATE_P")]),
            rate_i=np.array([g("MC_ROLLRATE_I"), g("MC_PITCHRATE_I"), g("MC_YAWRATE_I")]),
            rate_d=np.array([g("MC_ROLLRATE_D"), g("MC_PITCHRATE_D"), g("MC_YAWRATE_D")]),
            dterm_hz=g("MC_DTERM_CUTOFF"),
            idle=g("ATDM_MOT_IDLE"),
            eso=g("ATDM_ESO_EN") >= 0.5,
            eso_att_w=g("ATDM_ESO_ATT_W"),
            eso_pos_w=g("ATDM_ESO_POS_W"),
        )
