"""The worked example of docs/testing-your-driver.md: a driver of the user's own, written for the
hardware with nothing but python-can and dynamixel_sdk, tested against the simulated rig with the
pytest plugin's fixtures. Keep it in step with the guide (it includes this file's text)."""

from __future__ import annotations

import struct
import time

import can
import dynamixel_sdk as sdk
import pytest


# ---------------------------------------------------------------- the code under test
class ElbowDriver:
    """A minimal INNFOS driver as one would write it for the bench: request, wait for the reply
    with the same ID and command byte, retry on a timeout (wall-clock, as on hardware)."""

    def __init__(self, bus: can.BusABC, device_id: int, timeout_s: float = 0.02, retries: int = 3) -> None:
        self.bus, self.id, self.timeout_s, self.retries = bus, device_id, timeout_s, retries
        self.timeouts = 0

    def request(self, data: bytes) -> bytes:
        for _ in range(1 + self.retries):
            self.bus.send(can.Message(arbitration_id=self.id, data=data, is_extended_id=False))
            deadline = time.monotonic() + self.timeout_s
            while (left := deadline - time.monotonic()) > 0:
                msg = self.bus.recv(timeout=left)
                if msg is not None and msg.arbitration_id == self.id and msg.data[:1] == data[:1]:
                    return bytes(msg.data)
            self.timeouts += 1
        raise TimeoutError(f"drive {self.id}: no reply to 0x{data[0]:02X}")

    def write_u8(self, cmd: int, value: int) -> bool:
        return self.request(bytes([cmd, value]))[1] == 1

    def enable_position_mode(self) -> None:
        assert self.write_u8(0x2A, 1), "power on refused"  # 0x2A: power
        assert self.write_u8(0x07, 3), "position mode refused"  # 0x07: mode, 3 = position

    def set_position(self, revolutions: float) -> None:  # 0x0A, IQ24 motor revolutions, no reply
        data = b"\x0a" + struct.pack(">i", round(revolutions * (1 << 24)))
        self.bus.send(can.Message(arbitration_id=self.id, data=data, is_extended_id=False))

    def position(self) -> float:  # 0x94 CVP: int24 IQ16 revolutions first
        reply = self.request(b"\x94")
        return int.from_bytes(reply[1:4], "big", signed=True) / (1 << 16)

    def alarms(self) -> int:  # 0xFF: the raw alarm word
        return int.from_bytes(self.request(b"\xff")[1:3], "big")

    def clear_alarms(self) -> bool:  # 0xFE: [0xFE, 1] when every cause has passed
        return self.request(b"\xfe")[1] == 1


def wait_until(condition, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


# ---------------------------------------------------------------- tests, over socketcand as on hardware
def test_driver_moves_the_elbow(atdm_rig, atdm_frames):
    with can.Bus(**atdm_rig.socketcand_config("can0")) as bus:
        drv = ElbowDriver(bus, device_id=1)
        drv.enable_position_mode()
        start = drv.position()
        drv.set_position(start + 0.5)
        assert wait_until(lambda: abs(drv.position() - (start + 0.5)) < 0.01)
    # What the driver put on the wire, as the bus saw it (timestamps are simulation seconds).
    setpoints = [m for m in atdm_frames.frames("can0", arbitration_id=1) if m.data[0] == 0x0A]
    assert len(setpoints) == 1 and setpoints[0].dlc == 5


def test_driver_retries_through_lost_replies(atdm_rig, atdm_faults):
    with can.Bus(**atdm_rig.socketcand_config("can0")) as bus:
        drv = ElbowDriver(bus, device_id=1, timeout_s=0.05, retries=40)
        drv.enable_position_mode()
        atdm_faults.drop(1.0, senders=["elbow"], duration_s=0.1)  # every reply of the elbow, for 100 ms
        drv.position()
        assert drv.timeouts >= 1  # it timed out, retried, and got its answer once the fault ended


def test_driver_reports_over_temperature_until_the_drive_cools(atdm_rig, atdm_faults):
    with can.Bus(**atdm_rig.socketcand_config("can0")) as bus:
        drv = ElbowDriver(bus, device_id=1)
        drv.enable_position_mode()
        atdm_faults.overheat("elbow")  # the winding at its protect temperature: the drive trips
        assert wait_until(lambda: drv.alarms() == 0x0008)  # OVER_TEMPERATURE
        assert not drv.clear_alarms()  # still hot: the alarm stays
        atdm_faults.cool("elbow")
        assert drv.clear_alarms() and drv.alarms() == 0


def test_driver_times_out_while_the_drive_is_bus_off(atdm_rig, atdm_faults):
    with can.Bus(**atdm_rig.socketcand_config("can0")) as bus:
        drv = ElbowDriver(bus, device_id=1)
        drv.enable_position_mode()
        atdm_faults.bus_off("elbow", duration_s=0.5)  # its controller off the bus for 500 ms
        drv.retries = 0
        with pytest.raises(TimeoutError):
            drv.position()
        drv.retries = 200
        drv.position()  # back once the drive's controller has recovered (4 s of retries at most)


# ---------------------------------------------------------------- the same driver in simulation time
@pytest.mark.atdm_rig(clock="manual")
def test_driver_in_lockstep_with_the_simulation(atdm_rig, rig_clock):
    """Paused clock, in-process handle: the driver's blocking recv steps the rig, and its wall-clock
    deadlines become generous (the simulation runs as fast as the machine): deterministic runs."""
    drv = ElbowDriver(atdm_rig.sim_bus("can0"), device_id=1)
    drv.enable_position_mode()
    start = drv.position()
    drv.set_position(start + 0.5)
    rig_clock.advance(0.5)  # half a second of physics, as fast as it computes
    assert drv.position() == pytest.approx(start + 0.5, abs=0.01)
    assert atdm_rig.devices["elbow"].target_position_r == pytest.approx(start + 0.5)


# ---------------------------------------------------------------- Dynamixel through the official SDK
def test_dynamixel_sdk_on_the_pty(atdm_dynamixel_pty):
    port = sdk.PortHandler(atdm_dynamixel_pty.path)
    ph = sdk.PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(atdm_dynamixel_pty.baud_bit_s)
    try:
        servo = atdm_dynamixel_pty.ids[0]
        model, comm, err = ph.ping(port, servo)
        assert comm == sdk.COMM_SUCCESS and model == 1020  # XM430-W350
        assert ph.write1ByteTxRx(port, servo, 64, 1)[0] == sdk.COMM_SUCCESS  # 64: Torque Enable
        assert ph.write4ByteTxRx(port, servo, 116, 2548)[0] == sdk.COMM_SUCCESS  # 116: Goal Position
        assert wait_until(lambda: abs(ph.read4ByteTxRx(port, servo, 132)[0] - 2548) < 20)  # 132: Present
    finally:
        port.closePort()
