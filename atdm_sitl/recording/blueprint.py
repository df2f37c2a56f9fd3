"""Entity paths of the time series and the default blueprint that lays them out.

The blueprint is built in code and sent with the recording (the file's default blueprint), so a
recording opens ready to read: the 3D scene on the left, tabs of plots on the right, the event log
below them (every event: arming, tendon breaks, actuator alarms, the fault monitor's faults).

One frame convention per view, named in its title: the 3D scene is MuJoCo's world, NWU with z up
(FLU bodies); the vehicle's time series are NED like PX4's logs (positions ``_ned``, attitude as
ZYX Euler angles of the NED to FRD rotation, forces and moments FRD about the UAV). The flight
stack's estimate and setpoints (its onboard MAVLink stream) are children of the truth's entities,
so truth, estimate and setpoint share one view and one frame.
"""

from __future__ import annotations

from collections.abc import Sequence

SERIES = "series"
UAV_POSITION = f"{SERIES}/uav/position_ned_m"
UAV_ATTITUDE = f"{SERIES}/uav/attitude_deg"
EST_POSITION = f"{UAV_POSITION}/estimate"
EST_ATTITUDE = f"{UAV_ATTITUDE}/estimate"
SP_POSITION = f"{UAV_POSITION}/setpoint"
SP_ATTITUDE = f"{UAV_ATTITUDE}/setpoint"
ROTOR_THRUST = f"{SERIES}/rotors/thrust_n"
ROTOR_SPEED = f"{SERIES}/rotors/omega_rad_s"
DIST_FORCE = f"{SERIES}/disturbance/force_frd_n"
DIST_TORQUE = f"{SERIES}/disturbance/torque_frd_n_m"
ARM = f"{SERIES}/arm"
GRIPPER = f"{ARM}/gripper_opening"
SHAFTS = f"{ARM}/shaft_rad"
TENDONS = f"{SERIES}/tendons/tension_n"
ACT_CURRENT = f"{SERIES}/actuators/current_a"
ACT_TEMPERATURE = f"{SERIES}/actuators/temperature_c"
ACT_ALARMS = f"{SERIES}/actuators/alarm_bits"
CAN = f"{SERIES}/can"
LINK_RTF = f"{SERIES}/link/real_time_factor"
LINK_TIMEOUTS = f"{SERIES}/link/lockstep_timeouts"
EVENTS = "events"
#: The one timeline: simulation time since the plant's reset (a duration).
TIMELINE = "sim_time"


def joint_path(joint: str, which: str) -> str:
    """``series/arm/<joint>/actual`` or ``.../target``."""
    return f"{ARM}/{joint}/{which}"


def build_blueprint(joint_names: Sequence[str]):
    """The default layout. Views use entity origins, so series that appear later (actuators and buses
    named by whoever feeds them) land in their view without being listed here."""
    import rerun.blueprint as rrb

    def plot(origin: str, name: str):
        return rrb.TimeSeriesView(origin=origin, name=name)

    scene = rrb.Spatial3DView(
        origin="world", name="Vehicle (world NWU, z up; bodies FLU)", line_grid=rrb.LineGrid3D(visible=True)
    )
    position = "UAV position: truth, estimate, setpoint (NED, m)"
    attitude = "UAV attitude: truth, estimate, setpoint (NED to FRD, ZYX Euler, deg)"
    disturbance = rrb.Vertical(
        plot(DIST_FORCE, "Arm force on UAV (FRD, N)"),
        plot(DIST_TORQUE, "Arm torque on UAV about COM (FRD, N m)"),
        plot(UAV_ATTITUDE, attitude),
        name="Disturbance",
    )
    arm = rrb.Vertical(
        rrb.Grid(*(plot(f"{ARM}/{j}", f"{j}: target vs actual (joint angle, rad)") for j in joint_names)),
        rrb.Horizontal(
            plot(TENDONS, "Tendon tensions (N)"),
            plot(SHAFTS, "Drive shaft angles (rad)"),
            plot(GRIPPER, "Gripper opening"),
        ),
        row_shares=[3, 1],
        name="Arm tracking",
    )
    motors = rrb.Vertical(
        plot(ROTOR_THRUST, "Rotor thrust (N)"),
        plot(ACT_CURRENT, "Actuator current (A)"),
        plot(ACT_TEMPERATURE, "Actuator temperature (C)"),
        plot(ACT_ALARMS, "Actuator alarm word"),
        name="Motors",
    )
    bus = rrb.Vertical(
        plot(CAN, "CAN bus load and errors"),
        plot(LINK_RTF, "Real-time factor"),
        plot(LINK_TIMEOUTS, "Lockstep timeouts"),
        name="Bus & link",
    )
    flight = rrb.Vertical(plot(UAV_POSITION, position), plot(ROTOR_SPEED, "Rotor speed (rad/s)"), name="Flight")
    estimator = rrb.Vertical(plot(UAV_POSITION, position), plot(UAV_ATTITUDE, attitude), name="Estimate vs truth")
    right = rrb.Vertical(
        rrb.Tabs(disturbance, arm, motors, bus, flight, estimator, active_tab=0),
        rrb.TextLogView(origin=EVENTS, name="Events"),
        row_shares=[4, 1],
    )
    return rrb.Blueprint(rrb.Horizontal(scene, right, column_shares=[3, 2]), collapse_panels=False)
