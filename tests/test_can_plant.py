"""The device models driving the MuJoCo arm: closed loop over the simulated bus, tendon breaks as
alarms, the serial variant, and the runner's session with a socketcand client in another process."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import threading
import time

import can
import numpy as np
import pytest

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can import innfos_codec as ic
from atdm_sitl.can.arm import ArmController
from atdm_sitl.can.drivers.dynamixel import DynamixelDriver
from atdm_sitl.can.drivers.innfos import InnfosDriver
from atdm_sitl.can.errors import AlarmError
from atdm_sitl.can.innfos_commands import Alarm, Cmd, Mode
from atdm_sitl.can.isotp_gateway import IsotpPortHandler
from atdm_sitl.can.plant_drive import CanArmDrive, serial_qdd_params
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.can.session import CanSession
from atdm_sitl.errors import UsageError
from atdm_sitl.plant.plant import Plant


class Arm:
    """The MuJoCo plant with the device models attached, and in-process host handles in lockstep."""

    def __init__(self, vehicle, variant="atdm"):
        self.plant = Plant(vehicle, variant, fix_uav=True)
        self.rig = ActuatorRig(
            vehicle,
            rng=np.random.default_rng(0),
            qdd_params=serial_qdd_params(vehicle) if variant == "serial" else None,
        )
        self.drive = CanArmDrive(self.plant, self.rig)
        self.hosts = {
            ch: can.Bus(interface="atdm_sim", network=self.rig.network, channel=ch, node_name=f"host-{ch}")
            for ch in self.rig.network.media
        }
        self.innfos = {ch: InnfosDriver(h) for ch, h in self.hosts.items()}
        self.bus_of = {a.role: a.bus for a in vehicle.actuators}
        self.ids = {a.role: a.device_id for a in vehicle.actuators}

    def close(self):
        for h in self.hosts.values():
            h.shutdown()
        self.drive.close()
        self.rig.close()


@pytest.fixture
def arm(vehicle):
    a = Arm(vehicle)
    yield a
    a.close()


def test_arm_follows_a_joint_trajectory_over_can_in_mujoco(arm, vehicle):
    """ArmController -> InnfosDriver (can0, can1) and DynamixelDriver (ISO-TP gateway) -> device models
    -> MuJoCo capstans and fingers. Stated tracking error: every joint within 10 mrad of the command
    during a 4 s smooth move (roll 20 mrad, gripper 0.03), within 2 mrad 0.5 s after it ends."""
    dxl = DynamixelDriver(
        IsotpPortHandler(arm.hosts[arm.rig.layout.gateway_can]), working_load_n=vehicle.cable.working_load_n
    )
    ctl = ArmController(vehicle, {r: arm.innfos[arm.bus_of[r]] for r in ("elbow", "wrist_pitch", "wrist_yaw")}, dxl)
    ctl.configure()
    s0 = ctl.read()
    q0 = np.r_[s0.angles_rad, s0.gripper_opening]
    assert abs(q0[2]) < 1e-3
    q0[1] = 0.0  # the wrist starts straight, where its bending direction is undefined: start it at 0
    q1 = np.array([0.3, 0.3, 0.4, 0.5, 0.5])
    t0, move_s = arm.plant.time_s, 4.0  # peak elbow ~32 motor R/s: each 8 ms command steps < 0.9 R
    errs, commands = [], 0
    while arm.plant.time_s - t0 < move_s + 0.5:
        x = min(1.0, (arm.plant.time_s - t0) / move_s)
        q = q0 + (q1 - q0) * x * x * (3 - 2 * x)
        host_view = ctl.command(q)
        commands += 1
        truth = arm.plant.arm_state()
        errs.append(np.abs(np.r_[truth.angles_rad - q[:4], truth.gripper_opening - q[4]]))
    errs = np.array(errs)
    assert commands > 200  # every command is one CAN cycle per bus plus a gateway SYNC_WRITE/SYNC_READ
    assert np.all(errs[:, :3].max(axis=0) < 0.010), errs.max(axis=0)
    assert errs[:, 3].max() < 0.020 and errs[:, 4].max() < 0.03, errs.max(axis=0)
    assert np.all(errs[-1, :4] < 0.002), errs[-1]
    # What the host reads back over the buses is the plant's state.
    truth = arm.plant.arm_state()
    assert np.allclose(host_view.angles_rad, truth.angles_rad, atol=2e-3)
    assert host_view.gripper_opening == pytest.approx(truth.gripper_opening, abs=0.01)
    assert not any(arm.plant.transmission.broken) and arm.plant.warnings() == {}
    assert all(arm.rig.devices[r].alarm_word == 0 for r in ("elbow", "wrist_pitch", "wrist_yaw"))


def test_elbow_cable_break_reaches_the_driver_as_an_alarm(arm, vehicle):
    """Raw frames past the driver's cable check (a misbehaving host): 6 A on the elbow pulls ~680 N
    per strand, above the 270 N breaking load; the plant cuts that tendon, the drive alarms."""
    drv, eid = arm.innfos[arm.bus_of["elbow"]], arm.ids["elbow"]
    drv.configure(eid, Mode.CURRENT)
    assert drv.request(eid, ic.make_current_limit(6.0, 16.5)) == ic.WriteAck(Cmd.SET_CURRENT_LIMIT, True)
    arm.hosts[arm.bus_of["elbow"]].send(
        can.Message(arbitration_id=eid, data=ic.make_current(6.0, 16.5), is_extended_id=False)
    )
    for _ in range(200):
        arm.plant.step()
        if any(arm.plant.transmission.broken):
            break
    assert arm.plant.transmission.broken[:2] != [False, False]  # an elbow cable
    assert not any(arm.plant.transmission.broken[2:])
    arm.plant.step()
    with pytest.raises(AlarmError, match="SIM_LOAD_LOST") as e:
        drv.check_alarms(eid)
    assert e.value.alarms & Alarm.SIM_LOAD_LOST
    assert arm.drive.steps > 0 and not drv.clear_alarms(eid)  # the cause persists: the alarm stays


def test_serial_variant_drives_the_joints(vehicle):
    """Serial arm: the elbow drive's shaft is the full elbow angle 2 th1, no tendons."""
    a = Arm(vehicle, "serial")
    try:
        drv, eid = a.innfos[a.bus_of["elbow"]], a.ids["elbow"]
        drv.configure(eid, Mode.POSITION)
        th_start = a.plant.arm_state().angles_rad[0]
        target_th1 = th_start - 0.2
        r = drv.read_cvp(eid).position_r
        goal_r = 2 * target_th1 * vehicle.qdd.gear_ratio / (2 * math.pi)
        while abs(goal_r - r) > 1e-3:  # a 10 R/s ramp: the drive's lag (v / 25 1/s) stays under its 1 R rule
            r += max(-0.05, min(0.05, goal_r - r))
            drv.set_position(eid, r)
            for _ in range(5):
                a.plant.step()
        for _ in range(500):
            a.plant.step()
        assert a.plant.arm_state().angles_rad[0] == pytest.approx(target_th1, abs=5e-3)
        assert drv.read_alarms(eid) == Alarm(0)
    finally:
        a.close()


CLIENT = textwrap.dedent("""
    import json, sys, time, can
    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.innfos_commands import Mode
    buses = json.load(open(sys.argv[1]))
    ep, elbow = buses["socketcand"], buses["devices"]["elbow"]
    bus = can.Bus(interface="socketcand", host=ep["host"], port=ep["port"], channel=elbow["bus"])
    try:
        drv = InnfosDriver(bus, timeout_s=0.1, retries=2)   # wall-clock deadlines in this process
        i = elbow["device_id"]
        drv.configure(i, Mode.POSITION)
        r0 = drv.read_cvp(i).position_r
        for k in range(1, 21):             # -16 R in 0.8 R steps (< the drive's 1 R rule) ...
            target = r0 - 0.8 * k
            drv.set_position(i, target)
            deadline = time.monotonic() + 5.0
            while abs(drv.read_cvp(i).position_r - target) > 0.1:  # ... each once the last is reached
                if time.monotonic() > deadline:
                    raise SystemExit(f"the elbow did not reach {target} R: alarms {drv.read_alarms(i)!r}")
                time.sleep(0.005)
        deadline = time.monotonic() + 5.0   # settle (wall time: the simulation may run behind it)
        while abs((r1 := drv.read_cvp(i).position_r) - target) > 0.02 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        bus.shutdown()
    print(json.dumps({"r0": r0, "r1": r1}))
""")


def test_session_socketcand_client_in_a_subprocess_moves_the_mujoco_elbow(vehicle, tmp_path):
    plant = Plant(vehicle, "atdm", fix_uav=True)
    th1_start = plant.arm_state().angles_rad[0]
    log = tmp_path / "can.blf"
    stop = threading.Event()
    with CanSession(plant, vehicle, tmp_path, can_log=log) as session:
        buses = json.loads((tmp_path / "buses.json").read_text())
        assert buses["socketcand"]["host"] == "127.0.0.1" and buses["socketcand"]["port"] == session.server.port
        assert set(buses["ptys"]) == {"ttl0"} and buses["devices"]["elbow"]["device_id"] == 1

        def run():  # the runner's loop, minimal: the plant paced in real time
            t0 = time.monotonic()
            while not stop.is_set():
                plant.step()
                lag = t0 + plant.time_s - time.monotonic()
                if lag > 0:
                    time.sleep(lag)

        sim = threading.Thread(target=run, name="plant", daemon=True)
        sim.start()
        script = tmp_path / "client.py"
        script.write_text(CLIENT)
        try:
            r = subprocess.run(
                [sys.executable, str(script), str(tmp_path / "buses.json")], capture_output=True, text=True, timeout=60
            )
        finally:
            stop.set()
            sim.join(timeout=5)
        assert not sim.is_alive()
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout.strip().splitlines()[-1])
        assert out["r1"] - out["r0"] == pytest.approx(-16.0, abs=0.05)
        # The plant's elbow followed the drive: capstan = motor R * 2 pi / 36 (+ the motor zero shift).
        tr = session.drive.tr
        phi = out["r1"] * 2 * math.pi / vehicle.qdd.gear_ratio + tr.zero_offset_rad[0]
        th1 = plant.arm_state().angles_rad[0]
        assert th1 == pytest.approx(math.asin(phi / tr.k_elbow), abs=3e-3)
        assert th1 < th1_start - 0.1
    assert plant.drive is not session.drive  # close() gave the plant its own drive back
    frames = list(can.LogReader(str(log)))
    setpoints = [f for f in frames if f.arbitration_id == 1 and f.data[0] == Cmd.SET_POSITION]
    assert len(setpoints) == 20 and all(f.dlc == 5 for f in setpoints)
    cvps = [f for f in frames if f.arbitration_id == 1 and f.data[0] == Cmd.READ_CVP]
    assert len(cvps) > 40 and sum(f.dlc == 8 for f in cvps) == sum(f.dlc == 1 for f in cvps)  # request + reply


def test_session_refuses_an_unknown_log_format(vehicle, tmp_path):
    plant = Plant(vehicle, "atdm", fix_uav=True)
    with pytest.raises(UsageError, match=r"\.blf"):
        CanSession(plant, vehicle, tmp_path, can_log=tmp_path / "can.txt")
    assert not (tmp_path / "buses.json").exists()


def test_roll_cable_break_reaches_the_dynamixel_driver_as_a_hardware_alert(arm, vehicle):
    """A roll cable cut in the plant (its latched break flag: the lowest seam; a real break by
    over-tension is the elbow test above) reaches the host through the gateway as an XM430 hardware
    alert, and it stays while the cable is broken, even across a REBOOT."""
    dxl = DynamixelDriver(
        IsotpPortHandler(arm.hosts[arm.rig.layout.gateway_can]), working_load_n=vehicle.cable.working_load_n
    )
    rid = arm.ids["wrist_roll"]
    dxl.configure([rid])
    assert dxl.read(rid, "hardware_error_status") == 0
    arm.plant.transmission.broken[6] = True  # roll+
    arm.plant.step()
    with pytest.raises(AlarmError, match="SIM_LOAD_LOST"):
        dxl.write(rid, "led", 1)  # any write's status carries the alert
    dxl.reboot(rid)  # clears hardware errors, but the cause persists
    assert dxl.read(rid, "hardware_error_status") & dc.HardwareError.SIM_LOAD_LOST
    assert arm.rig.devices["gripper"].hardware_error == 0  # only the roll servo lost its load
