"""The controller's tunables (re-exported as ``control.PARAMS``).

PX4 names and defaults for the position/velocity/attitude loops (``mc_pos_control``,
``mc_att_control``), where the units agree with PX4's. The rate loop differs: PX4's MC_*RATE_* gains
produce a normalised torque that its allocator scales by the airframe's effectiveness; ours produce
an angular acceleration (rad/s^2 per rad/s of rate error) that the controller multiplies by the
vehicle's inertia, so the gains are bandwidths that do not change with the airframe's size.
MPC_XY_VEL_MAX and MPC_Z_VEL_MAX_UP/DN are read from the navigation parameters (declared there once).
"""

from __future__ import annotations

from atdm_sitl.autopilot.interfaces import ParamSpec

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MPC_XY_P", 0.95, min_value=0.0, max_value=2.0, description="Horizontal position gain (1/s)"),
    ParamSpec("MPC_Z_P", 1.0, min_value=0.1, max_value=1.5, description="Vertical position gain (1/s)"),
    ParamSpec(
        "MPC_XY_VEL_P_ACC", 1.8, min_value=1.2, max_value=5.0, description="Horizontal velocity P gain ((m/s^2)/(m/s))"
    ),
    ParamSpec(
        "MPC_XY_VEL_I_ACC", 0.4, min_value=0.0, max_value=60.0, description="Horizontal velocity I gain ((m/s^2)/m)"
    ),
    ParamSpec(
        "MPC_XY_VEL_D_ACC",
        0.2,
        min_value=0.0,
        max_value=2.0,
        description="Horizontal velocity D gain, on the measured acceleration (s^-0, (m/s^2)/(m/s^2))",
    ),
    ParamSpec(
        "MPC_VELD_LP",
        5.0,
        min_value=0.0,
        max_value=10.0,
        description="Low-pass cutoff of the acceleration used by the velocity D term (Hz)",
    ),
    ParamSpec(
        "MPC_Z_VEL_P_ACC", 4.0, min_value=2.0, max_value=15.0, description="Vertical velocity P gain ((m/s^2)/(m/s))"
    ),
    ParamSpec("MPC_Z_VEL_I_ACC", 2.0, min_value=0.2, max_value=3.0, description="Vertical velocity I gain ((m/s^2)/m)"),
    ParamSpec(
        "MPC_Z_VEL_D_ACC",
        0.0,
        min_value=0.0,
        max_value=2.0,
        description="Vertical velocity D gain, on the measured acceleration",
    ),
    # UAV 2.711 + base 1.899 + moving arm 0.818 = 5.428 kg; 53.23 N / (6 x 20 N) = 0.4436 (atdm.toml).
    # A test checks this default against the vehicle file.
    ParamSpec(
        "MPC_THR_HOVER",
        0.4436,
        min_value=0.1,
        max_value=0.8,
        description="Collective thrust (fraction of full thrust) of a level hover",
    ),
    ParamSpec(
        "MPC_THR_MIN",
        0.12,
        min_value=0.05,
        max_value=1.0,
        description="Minimum collective thrust in flight (fraction of full thrust)",
    ),
    ParamSpec(
        "MPC_THR_MAX",
        1.0,
        min_value=0.0,
        max_value=1.0,
        description="Maximum collective thrust (fraction of full thrust)",
    ),
    ParamSpec("MPC_TILTMAX_AIR", 45.0, min_value=20.0, max_value=89.0, description="Maximum tilt in the air (deg)"),
    ParamSpec("MC_ROLL_P", 6.5, min_value=0.0, max_value=12.0, description="Roll attitude gain (1/s)"),
    ParamSpec("MC_PITCH_P", 6.5, min_value=0.0, max_value=12.0, description="Pitch attitude gain (1/s)"),
    ParamSpec("MC_YAW_P", 2.8, min_value=0.0, max_value=5.0, description="Yaw attitude gain (1/s)"),
    ParamSpec("MC_ROLLRATE_MAX", 220.0, min_value=0.0, max_value=1800.0, description="Roll rate limit (deg/s)"),
    ParamSpec("MC_PITCHRATE_MAX", 220.0, min_value=0.0, max_value=1800.0, description="Pitch rate limit (deg/s)"),
    ParamSpec("MC_YAWRATE_MAX", 200.0, min_value=0.0, max_value=1800.0, description="Yaw rate limit (deg/s)"),
    # Rate loop crossover ~25 rad/s: 14 deg of phase lost to the 12.5 ms motor lag and ~10 deg to the
    # 4 ms control period plus the one-tick transport delay of lockstep; the attitude loop (6.5/s)
    # sits a factor four below. I: integrator time constant P/I = 2.5 s (absorbs the stowed arm's
    # COM offset). D on the measured rate derivative, filtered (MC_DTERM_CUTOFF).
    ParamSpec(
        "MC_ROLLRATE_P",
        25.0,
        min_value=0.0,
        max_value=200.0,
        description="Roll rate P gain ((rad/s^2)/(rad/s); ours, not PX4's normalised unit)",
    ),
    ParamSpec("MC_ROLLRATE_I", 10.0, min_value=0.0, max_value=200.0, description="Roll rate I gain ((rad/s^2)/rad)"),
    ParamSpec(
        "MC_ROLLRATE_D",
        0.3,
        min_value=0.0,
        max_value=5.0,
        description="Roll rate D gain ((rad/s^2)/(rad/s^2)), on the measurement",
    ),
    ParamSpec(
        "MC_PITCHRATE_P", 25.0, min_value=0.0, max_value=200.0, description="Pitch rate P gain ((rad/s^2)/(rad/s))"
    ),
    ParamSpec("MC_PITCHRATE_I", 10.0, min_value=0.0, max_value=200.0, description="Pitch rate I gain ((rad/s^2)/rad)"),
    ParamSpec("MC_PITCHRATE_D", 0.3, min_value=0.0, max_value=5.0, description="Pitch rate D gain, on the measurement"),
    ParamSpec("MC_YAWRATE_P", 10.0, min_value=0.0, max_value=200.0, description="Yaw rate P gain ((rad/s^2)/(rad/s))"),
    ParamSpec("MC_YAWRATE_I", 5.0, min_value=0.0, max_value=200.0, description="Yaw rate I gain ((rad/s^2)/rad)"),
    ParamSpec("MC_YAWRATE_D", 0.0, min_value=0.0, max_value=5.0, description="Yaw rate D gain, on the measurement"),
    ParamSpec(
        "MC_DTERM_CUTOFF",
        30.0,
        min_value=0.0,
        max_value=1000.0,
        description="Low-pass cutoff of the rate derivative for the D term (Hz); 0 disables the filter",
    ),
    ParamSpec(
        "ATDM_MOT_IDLE",
        0.15,
        min_value=0.0,
        max_value=0.4,
        description="Motor command while armed on the ground (idle; 2 % of full thrust at 0.15)",
    ),
    # On by default: an elbow step (pi/4 -> -pi/4, the system COM moves 6 cm) displaces the hovering vehicle
    # by 0.08 m with the observers and 0.35 m without (tests/test_ap_closed_loop.py); the hover
    # studies compare both.
    ParamSpec(
        "ATDM_ESO_EN",
        1.0,
        kind="int",
        min_value=0.0,
        max_value=1.0,
        description="1: extended state observers estimate and cancel the translational and rotational "
        "disturbances (e.g. the arm's reaction); 0: plain PX4-like PID cascade",
    ),
    ParamSpec(
        "ATDM_ESO_ATT_W",
        12.0,
        min_value=1.0,
        max_value=60.0,
        description="Rotational disturbance observer bandwidth (rad/s)",
    ),
    ParamSpec(
        "ATDM_ESO_POS_W",
        3.0,
        min_value=0.5,
        max_value=20.0,
        description="Translational disturbance observer bandwidth (rad/s)",
    ),
)
