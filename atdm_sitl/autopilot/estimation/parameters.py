"""The estimator's tunables (re-exported as ``estimation.PARAMS``).

PX4 EKF2 names and PX4 defaults where EKF2 has the parameter, unless the comment says why ours
differs; ``ATDM_*`` for the few that are specific to this estimator.
"""

from __future__ import annotations

from atdm_sitl.autopilot.interfaces import ParamSpec

PARAMS: tuple[ParamSpec, ...] = (
    # PX4 default 110 ms; the simulated receiver delivers 120 ms after the fix (sensors/gps.py), the
    # same 10 ms mismatch a PX4 SITL run has. The state buffer covers up to 300 ms.
    ParamSpec(
        "EKF2_GPS_DELAY",
        110.0,
        min_value=0.0,
        max_value=300.0,
        description="GPS measurement delay relative to IMU measurements (ms)",
    ),
    ParamSpec(
        "EKF2_REQ_EPH",
        3.0,
        min_value=0.5,
        max_value=100.0,
        description="GPS check: maximum horizontal accuracy eph to use GPS / set the origin (m)",
    ),
    ParamSpec(
        "EKF2_REQ_EPV", 5.0, min_value=0.5, max_value=100.0, description="GPS check: maximum vertical accuracy epv (m)"
    ),
    ParamSpec(
        "EKF2_REQ_NSATS",
        6.0,
        kind="int",
        min_value=4.0,
        max_value=12.0,
        description="GPS check: minimum number of satellites",
    ),
    ParamSpec(
        "EKF2_REQ_GPS_H",
        10.0,
        min_value=0.1,
        max_value=30.0,
        description="GPS checks must pass this long before GPS is used and the origin set (s)",
    ),
    ParamSpec(
        "EKF2_GPS_P_NOISE",
        0.5,
        min_value=0.01,
        max_value=10.0,
        description="Floor on the GPS position measurement sigma; eph is used when larger (m)",
    ),
    # PX4 default 0.3 m/s; ours 0.1: the simulated receiver has 0.05 m/s of white velocity noise
    # (sensors/gps.py), and 0.3 lets an accelerometer-bias error hold a ~0.05 m/s velocity error for seconds.
    ParamSpec(
        "EKF2_GPS_V_NOISE", 0.1, min_value=0.01, max_value=5.0, description="GPS velocity measurement sigma (m/s)"
    ),
    ParamSpec(
        "EKF2_GPS_P_GATE",
        5.0,
        min_value=1.0,
        max_value=50.0,
        description="GPS position innovation gate (standard deviations)",
    ),
    ParamSpec(
        "EKF2_GPS_V_GATE",
        5.0,
        min_value=1.0,
        max_value=50.0,
        description="GPS velocity innovation gate (standard deviations)",
    ),
    # PX4 default 3.5 m covers propwash on real airframes; the simulated baro has 0.1 m of white noise
    # (sensors/baro.py) and no propwash, so 0.3 m keeps the height filter honest without lagging.
    ParamSpec(
        "EKF2_BARO_NOISE", 0.3, min_value=0.01, max_value=15.0, description="Barometric height measurement sigma (m)"
    ),
    # Height sources as PX4 v1.16: one reference fused as it is, the other source with its offset
    # estimated (bias_estimator.py; PX4 _baro_b_est / _gps_hgt_b_est). Before GPS is used the baro is
    # the reference whatever this says (PX4's fallback). PX4's default reference is GPS (1); ours is
    # baro (0) because GPS height is weighted by max(epv, 1.5 EKF2_GPS_P_NOISE): with a standalone
    # receiver (epv 1.2 m) the height then hangs on a weak GPS while the baro's offset absorbs the
    # rest, and it wandered 8 cm mean / 20 cm max off truth in a 3 m hover (IMU seed 0), against
    # 0.1 cm / 4 cm with the baro as the reference (-3 / 6 cm with seed 1: the baro's noise). With an
    # RTK receiver (scenarios/grasp.toml) set EKF2_HGT_REF 1 and EKF2_GPS_P_NOISE 0.02: the height
    # then follows the RTK height (|mean| <= 0.6 cm, max 2.3 cm, same hover, seeds 0-2).
    ParamSpec(
        "EKF2_HGT_REF",
        0.0,
        kind="int",
        min_value=0.0,
        max_value=1.0,
        description="Height reference: 0 baro, 1 GPS (PX4's 2 range and 3 vision: no such sensors)",
    ),
    ParamSpec(
        "EKF2_GPS_CTRL",
        7.0,
        kind="int",
        min_value=0.0,
        max_value=7.0,
        description="GPS fusion bitmask: 1 horizontal position, 2 height, 4 3D velocity",
    ),
    ParamSpec(
        "EKF2_BARO_CTRL",
        1.0,
        kind="int",
        min_value=0.0,
        max_value=1.0,
        description="Barometric height fusion: 0 off, 1 on",
    ),
    ParamSpec(
        "EKF2_BARO_GATE",
        5.0,
        min_value=1.0,
        max_value=50.0,
        description="Baro height innovation gate (standard deviations)",
    ),
    # PX4 default 0.3 rad; the simulated magnetometer is clean (2 mG on a 216 mG horizontal field).
    ParamSpec(
        "EKF2_HEAD_NOISE", 0.1, min_value=0.01, max_value=1.0, description="Magnetic heading measurement sigma (rad)"
    ),
    ParamSpec("EKF2_ACC_NOISE", 0.35, min_value=0.01, max_value=1.0, description="Accelerometer process noise (m/s^2)"),
    ParamSpec("EKF2_GYR_NOISE", 0.015, min_value=0.0001, max_value=0.1, description="Rate gyro process noise (rad/s)"),
    # PX4 default 0.003, applied like PX4 (sigma dt per step, here per IMU sample). Ours 0.1 so the
    # filter's bias random walk, 0.1 m/s^3 x sqrt(4 ms) = 6.3e-3 m/s^2/sqrt(s), matches the simulated
    # IMU's bias instability (sensors/imu.py: ADIS16448, 0.006 m/s^3/sqrt(Hz)); with 0.003 it walked
    # 30x slower than the sensor. Measured (hover, still air, IMU noise seed 0): the vertical bias
    # estimate then lagged the sensor's by 0.05 m/s^2, the GPS vertical velocity innovation stayed at
    # -0.05 m/s, and through the tilt-dependent coupling of the vertical and horizontal channels that
    # persistent innovation drove the (unobservable in a level hover) tilt / horizontal-bias pair apart
    # exponentially: tilt estimate 2-5 deg off after 30 s, with or without the arm out, the heading
    # drifting along. PX4's code clamps this parameter to [0, 1] (its metadata stops at 0.01).
    ParamSpec(
        "EKF2_ACC_B_NOISE",
        0.1,
        min_value=0.0,
        max_value=1.0,
        description="Accelerometer bias random walk (m/s^3, applied per IMU sample as sigma * dt)",
    ),
    ParamSpec("EKF2_GYR_B_NOISE", 0.001, min_value=0.0, max_value=0.01, description="Gyro bias random walk (rad/s^2)"),
    ParamSpec(
        "EKF2_NOAID_TOUT",
        5_000_000.0,
        kind="int",
        min_value=500_000.0,
        max_value=10_000_000.0,
        description="Local position is invalid this long after the last GPS fusion (us)",
    ),
    # PX4 defaults. The filter interval is a whole number of IMU samples near this target
    # (output_predictor.ImuDownSampler): 8 ms at the 250 Hz HIL_SENSOR rate.
    ParamSpec(
        "EKF2_PREDICT_US",
        10000.0,
        kind="int",
        min_value=1000.0,
        max_value=20000.0,
        description="EKF prediction period target (us); the filter runs on summed IMU samples",
    ),
    ParamSpec(
        "EKF2_TAU_VEL", 0.25, min_value=0.1, max_value=1.0, description="Output predictor velocity time constant (s)"
    ),
    ParamSpec(
        "EKF2_TAU_POS", 0.25, min_value=0.1, max_value=1.0, description="Output predictor position time constant (s)"
    ),
    ParamSpec(
        "ATDM_EKF_ALIGN",
        0.5,
        min_value=0.1,
        max_value=5.0,
        description="Initial alignment: average accelerometer and magnetometer this long at rest (s)",
    ),
    ParamSpec(
        "ATDM_EKF_TILT_SD",
        3.0,
        min_value=0.1,
        max_value=30.0,
        description="Attitude converged when the tilt standard deviation is below this (deg)",
    ),
    ParamSpec(
        "ATDM_EKF_YAW_SD",
        10.0,
        min_value=0.5,
        max_value=60.0,
        description="Attitude converged when the yaw standard deviation is below this (deg)",
    ),
)
