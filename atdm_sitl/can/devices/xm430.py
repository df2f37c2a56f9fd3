"""``Xm430``: a ROBOTIS XM430-W350 servo behind its Protocol 2.0 control table.

Interface (see :mod:`atdm_sitl.can.devices`)::

    servo = Xm430(device_id=1)
    status_bytes = servo.handle_packet(packet)      # dynamixel_codec.Packet -> bytes | None
    torque_n_m = servo.step(dt_s, shaft_angle_rad, shaft_velocity_rad_s)
    servo.set_load_lost(True)

Behaviour (ROBOTIS e-manual xm430-w350.md / protocol2.md):

- EEPROM area (addresses < 64) is writable only with Torque Enable = 0, else ERR 7 (access); a
  read-only or undefined address is ERR 7 too; a value outside the item's range ERR 4 (data range);
  a goal beyond its limit (Goal Current > Current Limit, Goal Velocity > Velocity Limit, Goal Position
  outside Min/Max in position mode) ERR 6 (data limit); a partial item ERR 5 (data length).
- Broadcast (0xFE): no status, except PING (every servo answers, in ID order — the bus serialises).
  Status Return Level 0: only PING is answered; 1: PING and READ; 2: everything.
- Return Delay Time (address 9, 2 us units, default 250 = 500 us) delays every status packet; the
  TTL bus (:mod:`atdm_sitl.can.ttlbus`) adds the wire time at the baud rate.
- Bus Watchdog (98, 20 ms units): with torque on, no packet for that long stops the servo and makes
  the goal items read-only (writes give ERR 7) until 98 is written 0.
- Shutdown (63, default 0x34: overheating, electrical shock, overload): a hardware error whose bit is
  set clears Torque Enable and keeps it off (Torque Enable writes fail, ERR 1) until REBOOT; status
  packets carry the alert bit (0x80) while Hardware Error Status is non-zero.
- Temperature: one thermal node (our estimate), overheating at Temperature Limit (31, default 80 degC).
- Overload: current at the limit with the shaft stalled for 1 s (our threshold).

Motor: 353.5:1, stall 4.1 N m at 2.3 A (12 V) -> K_t = 1.78 N m/A at the output; no-load 46 rpm;
the available torque falls linearly with speed to zero at no-load speed. Loops (our gains): position
P -> velocity PI -> current, the current limited by Current Limit (38, 2.69 mA units) and, in
current-based position mode, by Goal Current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.devices.actuator import ActuatorModel
from atdm_sitl.can.dynamixel_codec import ADDR, BROADCAST_ID, HardwareError, Instruction, StatusError

TWO_PI = 2.0 * math.pi
STALL_TORQUE_N_M = 4.1
STALL_CURRENT_A = 2.3
NO_LOAD_RPM = 46.0
#: The current loop as a first-order lag (s): our choice, well inside one 1 kHz physics step.
CURRENT_TIME_CONSTANT_S = 0.5e-3
GOAL_ITEMS = {ADDR[n] for n in ("goal_pwm", "goal_current", "goal_velocity", "goal_position")}
CLEAR_MAGIC = b"\x01\x44\x58\x4c\x22"
_RPM_TO_RAD_S = TWO_PI / 60.0
_PRESENT = {
    n: (dc.ADDR[n], dc.XM430_CONTROL_TABLE[dc.ADDR[n]].size, dc.XM430_CONTROL_TABLE[dc.ADDR[n]].signed)
    for n in ("present_position", "present_velocity", "present_current", "present_temperature", "moving")
}


@dataclass(frozen=True, slots=True)
class _StepConfig:
    """The control-table items :meth:`Xm430.step` reads, decoded once per table change (scalar SI)."""

    torque_on: bool
    bus_watchdog: int
    current_limit_a: float
    operating_mode: int
    velocity_limit_rad_s: float
    goal_position: int
    goal_velocity_rad_s: float
    goal_current_a: float
    goal_pwm: int
    homing_offset: int
    temperature_limit_c: int
    moving_threshold: int

    @classmethod
    def of(cls, t: dc.ControlTable) -> _StepConfig:
        return cls(
            t.get("torque_enable") == 1,
            t.get("bus_watchdog"),
            t.get("current_limit") * dc.CURRENT_UNIT_A,
            t.get("operating_mode"),
            t.get("velocity_limit") * dc.VELOCITY_UNIT_RPM * _RPM_TO_RAD_S,
            t.get("goal_position"),
            t.get("goal_velocity") * dc.VELOCITY_UNIT_RPM * _RPM_TO_RAD_S,
            t.get("goal_current") * dc.CURRENT_UNIT_A,
            t.get("goal_pwm"),
            t.get("homing_offset"),
            t.get("temperature_limit"),
            t.get("moving_threshold"),
        )


class Xm430(ActuatorModel):
    def __init__(
        self, device_id: int = 1, *, stall_torque_n_m: float = STALL_TORQUE_N_M, ambient_temp_c: float = 25.0
    ) -> None:
        super().__init__(CURRENT_TIME_CONSTANT_S)
        self.table = dc.ControlTable()
        self.table.set("id", device_id)
        self.kt = stall_torque_n_m / STALL_CURRENT_A
        self.stall_torque_n_m = stall_torque_n_m
        self.no_load_rad_s = NO_LOAD_RPM * TWO_PI / 60.0
        self.ambient_c = ambient_temp_c
        self.temp_c = ambient_temp_c
        self.angle_rad = 0.0
        self.velocity_rad_s = 0.0
        self._vel_i = 0.0
        self._since_packet_s = 0.0
        self._stall_s = 0.0
        self.watchdog_tripped = False
        self.registered: tuple[int, bytes] | None = None
        self.reboots = 0
        self.crc_errors = 0
        self._cfg = _StepConfig.of(self.table)
        self._cfg_generation = self.table.generation

    @property
    def device_id(self) -> int:
        return self.table.get("id")

    @property
    def torque_on(self) -> bool:
        return self.table.get("torque_enable") == 1

    @property
    def hardware_error(self) -> int:
        return self.table.get("hardware_error_status")

    @property
    def return_delay_ns(self) -> int:
        return self.table.get("return_delay_time") * 2000

    # ------------------------------------------------------------------ faults
    def set_load_lost(self, flag: bool = True) -> None:
        self.load_lost = flag
        self._hw_error(HardwareError.SIM_LOAD_LOST, flag)

    def inject_alarm(self, bits: int, *, hold: bool = False) -> None:
        """A hardware error the model does not cause itself (electrical shock, an encoder fault), or
        one it does, now: set ``bits`` in Hardware Error Status (a Shutdown bit turns the torque off);
        with ``hold`` the cause stays across REBOOT until :meth:`release_alarm`."""
        for bit in HardwareError:
            if bits & bit:
                self._hw_error(bit)
        self._remember_held(bits, hold)

    def _hw_error(self, bit: int, on: bool = True) -> None:
        v = self.hardware_error
        v = (v | int(bit)) if on else (v & ~int(bit))
        self.table.set("hardware_error_status", v)
        if on and self.table.get("shutdown") & int(bit):
            self.table.set("torque_enable", 0)

    @property
    def _shutdown_active(self) -> bool:
        return bool(self.hardware_error & self.table.get("shutdown"))

    # ------------------------------------------------------------------ protocol
    def _status(self, err: int, data: bytes = b"") -> bytes:
        if self.hardware_error:
            err |= dc.ALERT_BIT
        return dc.status(self.device_id, err, data).encode()

    def handle_packet(self, pkt: dc.Packet) -> bytes | None:
        """An instruction packet seen on the bus -> this servo's status bytes, or None."""
        self._refresh_present()  # the present items as of the last step (they change only in step())
        me = self.device_id
        inst = pkt.instruction
        broadcast = pkt.device_id == BROADCAST_ID
        if inst in (Instruction.SYNC_READ, Instruction.SYNC_WRITE, Instruction.BULK_READ, Instruction.BULK_WRITE):
            return self._group(pkt)
        if pkt.device_id != me and not broadcast:
            return None
        self._since_packet_s = 0.0
        level = self.table.get("status_return_level")
        if inst == Instruction.PING:
            return self._status(
                0,
                dc.encode_value(dc.item_at(0), dc.XM430_MODEL_NUMBER)  # type: ignore[arg-type]  # address 0 is model_number
                + bytes([self.table.get("firmware_version")]),
            )
        err, data = self._execute(pkt)
        if broadcast:
            return None
        if level == 0 or (level == 1 and inst != Instruction.READ):
            return None
        return self._status(err, data)

    def _execute(self, pkt: dc.Packet) -> tuple[int, bytes]:
        inst, p = pkt.instruction, pkt.params
        if inst == Instruction.READ:
            if len(p) != 4:
                return StatusError.DATA_LENGTH, b""
            addr, n = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            if addr + n > dc.XM430_TABLE_SIZE or n == 0:
                return StatusError.ACCESS, b""
            return 0, self.table.read(addr, n)
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(p) < 3:
                return StatusError.DATA_LENGTH, b""
            addr = int.from_bytes(p[0:2], "little")
            err = self._check_write(addr, p[2:])
            if err:
                return err, b""
            if inst == Instruction.REG_WRITE:
                self.registered = (addr, bytes(p[2:]))
                self.table.set("registered_instruction", 1)
            else:
                self._apply_write(addr, p[2:])
            return 0, b""
        if inst == Instruction.ACTION:
            if self.registered is None:
                return StatusError.INSTRUCTION, b""
            addr, data = self.registered
            self.registered = None
            self.table.set("registered_instruction", 0)
            self._apply_write(addr, data)
            return 0, b""
        if inst == Instruction.REBOOT:
            self.reboot()
            return 0, b""
        if inst == Instruction.FACTORY_RESET:
            opt = p[0] if p else 0xFF
            if opt not in (0x01, 0x02, 0xFF) or self.torque_on:
                return StatusError.ACCESS if self.torque_on else StatusError.DATA_RANGE, b""
            self.table.factory_reset(keep_id=opt in (0x01, 0x02), keep_baud=opt == 0x02)
            return 0, b""
        if inst == Instruction.CLEAR:
            if bytes(p) != CLEAR_MAGIC:
                return StatusError.DATA_RANGE, b""
            if abs(self.velocity_rad_s) > 1e-3:
                return StatusError.RESULT_FAIL, b""
            turns = math.floor(self.angle_rad / TWO_PI)
            self.table.set("homing_offset", self.table.get("homing_offset") - turns * dc.TICKS_PER_REV)
            return 0, b""
        return StatusError.INSTRUCTION, b""

    def _group(self, pkt: dc.Packet) -> bytes | None:
        """SYNC/BULK READ/WRITE: find this servo's part; reads are answered (the bus orders them)."""
        me, inst, p = self.device_id, pkt.instruction, pkt.params
        if inst in (Instruction.SYNC_READ, Instruction.SYNC_WRITE):
            if len(p) < 4:
                return None
            addr, n = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            if inst == Instruction.SYNC_READ:
                if me not in p[4:]:
                    return None
                self._since_packet_s = 0.0
                ok = addr + n <= dc.XM430_TABLE_SIZE
                return self._status(0 if ok else StatusError.ACCESS, self.table.read(addr, n) if ok else b"")
            body = p[4:]
            for k in range(0, len(body) - n, n + 1):
                if body[k] == me:
                    self._since_packet_s = 0.0
                    if not self._check_write(addr, body[k + 1 : k + 1 + n]):
                        self._apply_write(addr, body[k + 1 : k + 1 + n])
            return None
        i = 0
        while i + 5 <= len(p):
            dxl, addr, n = p[i], int.from_bytes(p[i + 1 : i + 3], "little"), int.from_bytes(p[i + 3 : i + 5], "little")
            if inst == Instruction.BULK_READ:
                if dxl == me:
                    self._since_packet_s = 0.0
                    return self._status(0, self.table.read(addr, n))
                i += 5
            else:
                if dxl == me:
                    self._since_packet_s = 0.0
                    data = p[i + 5 : i + 5 + n]
                    if not self._check_write(addr, data):
                        self._apply_write(addr, data)
                i += 5 + n
        return None

    def _check_write(self, addr: int, data: bytes) -> int:
        """Validate a write of ``data`` at ``addr`` item by item; returns a StatusError or 0."""
        a, end = addr, addr + len(data)
        if end > dc.XM430_TABLE_SIZE:
            return StatusError.ACCESS
        while a < end:
            it = dc.item_at(a)
            if it is None:
                return StatusError.ACCESS
            if a + it.size > end:
                return StatusError.DATA_LENGTH
            if it.access is dc.Access.R:
                return StatusError.ACCESS
            if it.eeprom and self.torque_on:
                return StatusError.ACCESS  # EEPROM lock
            if it.address in GOAL_ITEMS and self.watchdog_tripped:
                return StatusError.ACCESS
            v = dc.decode_value(it, data[a - addr : a - addr + it.size])
            if it.lo is not None and not it.lo <= v <= it.hi:  # type: ignore[operator]  # lo and hi are set together
                return StatusError.DATA_RANGE
            err = self._check_limit(it.name, v)
            if err:
                return err
            if it.name == "torque_enable" and v == 1 and self._shutdown_active:
                return StatusError.RESULT_FAIL
            a += it.size
        return 0

    def _check_limit(self, name: str, v: int) -> int:
        t = self.table
        if name == "goal_current" and abs(v) > t.get("current_limit"):
            return StatusError.DATA_LIMIT
        if name == "goal_velocity" and abs(v) > t.get("velocity_limit"):
            return StatusError.DATA_LIMIT
        if (
            name == "goal_position"
            and t.get("operating_mode") == dc.MODE_POSITION
            and not (t.get("min_position_limit") <= v <= t.get("max_position_limit"))
        ):
            return StatusError.DATA_LIMIT
        return 0

    def _apply_write(self, addr: int, data: bytes) -> None:
        was_on = self.torque_on
        self.table.write(addr, data)
        if addr <= ADDR["bus_watchdog"] < addr + len(data) and self.table.get("bus_watchdog") == 0:
            self.watchdog_tripped = False
        if self.torque_on and not was_on:
            # Torque on: hold the present position (goal := present), like the firmware.
            self.table.set("goal_position", self.table.get("present_position"))
            self._vel_i = 0.0
            self._since_packet_s = 0.0

    def reboot(self) -> None:
        """REBOOT: RAM back to defaults (EEPROM kept), errors cleared, torque off."""
        keep = bytes(self.table.image[:64])
        self.table.factory_reset()
        self.table.write(0, keep)
        self.watchdog_tripped = False
        self.registered = None
        self.current_a = 0.0
        self._vel_i = 0.0
        self.reboots += 1
        if self.load_lost:
            self._hw_error(HardwareError.SIM_LOAD_LOST, True)
        if self.held_faults:
            self.inject_alarm(self.held_faults)
        self._refresh_present()

    # ------------------------------------------------------------------ physics
    def _config(self) -> _StepConfig:
        t = self.table
        if self._cfg_generation != t.generation:
            self._cfg = _StepConfig.of(t)
            self._cfg_generation = t.generation
        return self._cfg

    def _ticks(self, angle_rad: float) -> int:
        return math.floor(angle_rad * dc.TICKS_PER_REV / TWO_PI) + self._config().homing_offset

    def _refresh_present(self) -> None:
        """Write the present items into the image. Raw writes (no ``generation`` bump): the step's
        cached configuration does not depend on them. Called before every packet is handled, so a
        host always reads the state of the last step."""
        img = self.table.image
        v_units = self.velocity_rad_s / _RPM_TO_RAD_S / dc.VELOCITY_UNIT_RPM
        values = (
            ("present_position", self._ticks(self.angle_rad)),
            ("present_velocity", round(v_units)),
            ("present_current", round(self.current_a / dc.CURRENT_UNIT_A)),
            ("present_temperature", max(0, min(255, round(self.temp_c)))),
            ("moving", int(abs(v_units) > self._config().moving_threshold)),
        )
        for name, v in values:
            a, n, signed = _PRESENT[name]
            img[a : a + n] = int(v).to_bytes(n, "little", signed=signed)

    def step(self, dt_s: float, shaft_angle_rad: float, shaft_velocity_rad_s: float) -> float:
        """Scalar math on a cached, decoded view of the control table (see :class:`_StepConfig`)."""
        self.angle_rad, self.velocity_rad_s = shaft_angle_rad, shaft_velocity_rad_s
        self._since_packet_s += dt_s
        c = self._config()
        wd = c.bus_watchdog
        if c.torque_on and 0 < wd < 128 and not self.watchdog_tripped and self._since_packet_s > wd * 0.020:
            t = self.table
            self.watchdog_tripped = True
            t.set("bus_watchdog", 255)  # e-manual: the item reads -1 (255) after a watchdog error
            t.set("goal_position", self._ticks(self.angle_rad))
            t.set("goal_velocity", 0)
            c = self._config()
        limit_a = c.current_limit_a
        cmd = 0.0
        if c.torque_on:
            cmd = self._loops(dt_s, limit_a, c)
        else:
            self._vel_i = 0.0
        cmd = max(-limit_a, min(limit_a, cmd))
        # Back-EMF: the torque available in the direction of motion falls to zero at no-load speed.
        w = shaft_velocity_rad_s
        if cmd * w > 0:
            avail = self.stall_torque_n_m * max(0.0, 1.0 - abs(w) / self.no_load_rad_s) / self.kt
            cmd = max(-avail, min(avail, cmd))
        if cmd != 0.0 or self.current_a != 0.0:
            if dt_s != self._lag_dt_s:
                self._lag_for(dt_s)
            self.current_a += self._lag_a * (cmd - self.current_a)
        self._thermal(dt_s, c.temperature_limit_c)
        stalled = c.torque_on and abs(self.current_a) >= 0.95 * limit_a and abs(w) < 0.05
        self._stall_s = self._stall_s + dt_s if stalled else 0.0
        if self._stall_s > 1.0:
            self._hw_error(HardwareError.OVERLOAD)
        return self.kt * self.current_a

    def _loops(self, dt_s: float, limit_a: float, c: _StepConfig) -> float:
        mode = c.operating_mode
        if mode == dc.MODE_CURRENT:
            return c.goal_current_a
        if mode == dc.MODE_PWM:
            return c.goal_pwm / 885.0 * STALL_CURRENT_A
        vmax = c.velocity_limit_rad_s
        if mode == dc.MODE_VELOCITY and not self.watchdog_tripped:
            v_cmd = c.goal_velocity_rad_s
        else:
            ticks = math.floor(self.angle_rad * dc.TICKS_PER_REV / TWO_PI) + c.homing_offset
            v_cmd = 20.0 * (c.goal_position - ticks) * TWO_PI / dc.TICKS_PER_REV
        v_cmd = max(-vmax, min(vmax, v_cmd))
        e = v_cmd - self.velocity_rad_s
        lim = limit_a
        if mode == dc.MODE_CURRENT_POSITION:
            lim = min(lim, abs(c.goal_current_a))
        self._vel_i = max(-lim, min(lim, self._vel_i + 20.0 * e * dt_s))
        return max(-lim, min(lim, 0.7 * e + self._vel_i))

    def _thermal(self, dt_s: float, limit_c: int) -> None:
        # Our estimate: 1.5 ohm winding, 8 K/W, 20 J/K (tau 160 s); ~60 K rise at 2.3 A stall.
        if self.current_a != 0.0 or self.temp_c != self.ambient_c:
            self.temp_c += dt_s * (1.5 * self.current_a * self.current_a - (self.temp_c - self.ambient_c) / 8.0) / 20.0
        if self.temp_c >= limit_c:
            self._hw_error(HardwareError.OVERHEATING)
