"""``QddNe30``: the INNFOS QDD-NE30-36 (standard or Lite) SCA drive, as its CAN protocol sees it.

Interface (see :mod:`atdm_sitl.can.devices`)::

    drive = QddNe30(device_id=1, params=QddParams.from_config(vehicle.qdd))
    reply = drive.handle_request(frame_data)              # bytes -> bytes | None
    torque_n_m = drive.step(dt_s, shaft_angle_rad, shaft_velocity_rad_s)
    drive.set_load_lost(True)                             # tendon broke (from the plant)

State machine (innfos/wiki CAN_Communication_Protocol.md, "General steps"): power on (0x2A 01) ->
mode (0x07) -> setpoints (0x08/0x09/0x0A, never answered) -> power off. Reads work unpowered (the
logic supply is up); setpoints while unpowered are ignored; a mode write while unpowered is
acknowledged "fail" (our reading of the state machine). Wrong DLC and unknown commands are ignored
without a reply (wiki: "data out of range will not be processed").

Alarms (latched; the drive is inoperable — zero current — until 0xFE clears them, and 0xFE only
clears a bit whose cause has passed): position step > 1 R in position mode (the target is ignored),
over-temperature at the protect temperature (clearable below the recover temperature), under/over
voltage (supply outside 24-45 V), and the simulator-only ``SIM_LOAD_LOST``. Locked-rotor, sensor and
gate-driver alarms exist in the codec but are not caused by this model (:meth:`QddNe30.inject_alarm`
raises them as faults; the alarm word has no over-current bit, a current trip reads as locked rotor).

Loops, like the real drive's cascade (our gains; the drive's own P/I registers 0x0E-0x13 are not
modelled): position (P, motor revolutions -> velocity command, limited by the velocity limit
0x5A) -> velocity (PI -> current command, limited by the current limit 0x58 and the hardware
full scale) -> current (first-order lag, 0.3 ms). Torque at the output = K_t x current
(1.2545 N m/A is output side). Profile modes (6, 7) ramp their targets with a trapezoid.
Encoder: 14 bits per motor turn (589 824 steps per output turn, the datasheet figure); the CVP
frame then carries 2^-16 R, so a reading is quantised to 2^-14 R, not finer.

Thermal: one node per part, C dT/dt = P - (T - T_amb)/R_th with copper loss R i^2 — our estimate
(no datasheet curves): at the full 16.5 A the winding heats ~3 K/s, at 4.8 A rated ~0.3 K/s
equilibrium rise ~45 K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from atdm_sitl.can import innfos_codec as ic
from atdm_sitl.can.devices.actuator import ActuatorModel
from atdm_sitl.can.innfos_commands import COMMANDS, VELOCITY_FULL_SCALE_RPM, Alarm, Cmd, Layout, Mode
from atdm_sitl.errors import VehicleConfigError

TWO_PI = 2.0 * math.pi
# Plain ints for the per-step mode tests (an Enum member lookup costs more than the comparison).
_CURRENT, _POSITION, _PROFILE_POSITION, _PROFILE_VELOCITY = (
    int(Mode.CURRENT),
    int(Mode.POSITION),
    int(Mode.PROFILE_POSITION),
    int(Mode.PROFILE_VELOCITY),
)
_RPM_TO_RAD_S = TWO_PI / 60.0


@dataclass(frozen=True, slots=True)
class VariantDatasheet:
    """innfos/wiki ``QDD-NE30-36_v2_3.md`` / ``QDD Lite-NE30-36_v1_8.md``."""

    rated_torque_n_m: float
    peak_torque_n_m: float
    mass_kg: float
    motor_protect_range_c: tuple[float, float]


VARIANTS = {
    "standard": VariantDatasheet(6.912, 20.7, 0.300, (25.0, 120.0)),
    "lite": VariantDatasheet(2.3, 10.0, 0.2321, (25.0, 90.0)),
}


@dataclass(frozen=True, slots=True)
class QddParams:
    variant: str = "standard"
    gear_ratio: float = 36.0
    torque_constant_n_m_a: float = 1.2545  # output side
    current_full_scale_a: float = 16.5  # what 0x53 reports; the IQ scale of current
    peak_torque_n_m: float = 20.7
    rated_torque_n_m: float = 6.912
    encoder_counts_per_motor_rev: int = 1 << 14
    supply_voltage_v: float = 42.0
    # Protection temperatures: our defaults inside the settable 25-120 degC (Lite motor: 25-90).
    motor_protect_temp_c: float = 80.0
    motor_recover_temp_c: float = 60.0
    inverter_protect_temp_c: float = 80.0
    inverter_recover_temp_c: float = 60.0
    ambient_temp_c: float = 25.0
    # Thermal model (our estimate): copper loss R i^2, one thermal node each.
    winding_resistance_ohm: float = 0.5
    motor_thermal_resistance_k_w: float = 3.0
    motor_thermal_capacity_j_k: float = 45.0
    inverter_loss_ohm: float = 0.05
    inverter_thermal_resistance_k_w: float = 4.0
    inverter_thermal_capacity_j_k: float = 30.0
    # Control loops (our gains, tuned for ~1.6e-3 kg m^2 at the output: the rotor through 36:1).
    current_time_constant_s: float = 0.3e-3
    # Velocity loop ~500 rad/s, position loop 100 1/s: the lag at 100 R/s stays under the 1 R step rule.
    velocity_kp_a_s_rad: float = 0.8
    velocity_ki_a_rad: float = 40.0
    position_kp_1_s: float = 100.0
    # Profile modes defaults (motor side).
    profile_velocity_rpm: float = 3000.0
    profile_acceleration_rpm_s: float = 20000.0

    @property
    def max_current_a(self) -> float:
        """Hardware current limit: the peak torque's current (16.5 A standard, ~8 A Lite)."""
        return min(self.current_full_scale_a, self.peak_torque_n_m / self.torque_constant_n_m_a)

    @classmethod
    def from_config(cls, cfg, **overrides) -> QddParams:
        """From ``vehicle.qdd`` (:class:`atdm_sitl.vehicle.config.QddModelConfig`)."""
        ds = VARIANTS[cfg.variant]
        if cfg.peak_torque_n_m > ds.peak_torque_n_m + 1e-9:
            raise VehicleConfigError(
                "vehicle",
                "actuator_models.qdd_ne30_36.peak_torque_n_m",
                f"{cfg.peak_torque_n_m} N m exceeds the {cfg.variant} variant's datasheet peak "
                f"{ds.peak_torque_n_m} N m",
            )
        p = cls(
            variant=cfg.variant,
            gear_ratio=cfg.gear_ratio,
            torque_constant_n_m_a=cfg.torque_constant_n_m_a,
            peak_torque_n_m=cfg.peak_torque_n_m,
            rated_torque_n_m=cfg.rated_torque_n_m,
        )
        if cfg.variant == "lite":
            p = replace(p, motor_protect_temp_c=min(p.motor_protect_temp_c, ds.motor_protect_range_c[1]))
        return replace(p, **overrides)


def _serial_for(device_id: int) -> bytes:
    return bytes([0x51, 0xDD, 0x30, device_id & 0xFF])


class QddNe30(ActuatorModel):
    """One drive. All state is plain attributes so tests and the plant can read it."""

    def __init__(self, device_id: int, params: QddParams | None = None) -> None:
        self.device_id = device_id
        self.p = params or QddParams()
        super().__init__(self.p.current_time_constant_s)
        self.powered = False
        self.mode = Mode.POSITION
        self.alarm_word = 0
        self.current_limit_a = self.p.max_current_a
        self.velocity_limit_rpm = VELOCITY_FULL_SCALE_RPM
        self.position_limit_high_r = 127.0
        self.position_limit_low_r = -127.0
        self.position_limit_enabled = False
        self.motor_protect_c = self.p.motor_protect_temp_c
        self.motor_recover_c = self.p.motor_recover_temp_c
        self.inverter_protect_c = self.p.inverter_protect_temp_c
        self.inverter_recover_c = self.p.inverter_recover_temp_c
        self.motor_temp_c = self.p.ambient_temp_c
        self.inverter_temp_c = self.p.ambient_temp_c
        self.supply_voltage_v = self.p.supply_voltage_v
        # Setpoints (motor side) and loop state.
        self.target_current_a = 0.0
        self.target_velocity_rpm = 0.0
        self.target_position_r = 0.0
        self._profile_pos_r = 0.0
        self._profile_vel_rpm = 0.0
        self._vel_integral_a = 0.0
        # Last shaft state from the plant (motor side).
        self.position_r = 0.0
        self.velocity_rpm = 0.0
        self.ignored_frames = 0
        self.unknown_commands = 0
        self.ignored_setpoints = 0
        self._max_current_a = self.p.max_current_a  # a property of frozen params: computed once

    # ------------------------------------------------------------------ measurements
    @property
    def measured_position_r(self) -> float:
        n = self.p.encoder_counts_per_motor_rev
        return math.floor(self.position_r * n) / n

    @property
    def alarms(self) -> Alarm:
        return Alarm(self.alarm_word)

    @property
    def operable(self) -> bool:
        return self.powered and self.alarm_word == 0

    @property
    def output_torque_n_m(self) -> float:
        return self.p.torque_constant_n_m_a * self.current_a

    def _raise(self, bit: Alarm) -> None:
        if not self.alarm_word & bit:
            self.alarm_word |= int(bit)
            self._vel_integral_a = 0.0

    # ------------------------------------------------------------------ external faults
    def set_load_lost(self, flag: bool = True) -> None:
        self.load_lost = flag
        if flag:
            self._raise(Alarm.SIM_LOAD_LOST)

    def inject_alarm(self, bits: int, *, hold: bool = False) -> None:
        """A fault the model does not cause itself (locked rotor, a sensor): latch ``bits`` like any
        alarm; with ``hold`` the cause stays (0xFE keeps them) until :meth:`release_alarm`."""
        self._raise(Alarm(bits))
        self._remember_held(bits, hold)

    def set_supply_voltage(self, volts: float) -> None:
        self.supply_voltage_v = volts
        self._check_voltage()

    def _check_voltage(self) -> None:
        if self.supply_voltage_v < 24.0:
            self._raise(Alarm.UNDER_VOLTAGE)
        elif self.supply_voltage_v > 45.0:
            self._raise(Alarm.OVER_VOLTAGE)

    # ------------------------------------------------------------------ protocol
    def handle_request(self, data: bytes, broadcast: bool = False) -> bytes | None:
        """One request frame's data -> the reply's data, or None (no reply)."""
        # The 1 kHz cycle's frames first (codec fast paths, byte-identical to the typed path).
        if len(data) == 1 and data[0] == Cmd.READ_CVP:
            return (
                None
                if broadcast
                else ic.encode_cvp(
                    self.measured_position_r, self.velocity_rpm, self.current_a, self.p.current_full_scale_a
                )
            )
        sp = ic.decode_setpoint(data)
        if sp is not None:
            self._setpoint(*sp)
            return None
        try:
            req = ic.decode_request(data)
        except ic.UnknownCommandError:
            self.unknown_commands += 1
            return None
        except ic.InnfosDecodeError:
            self.ignored_frames += 1
            return None
        reply = self._execute(req)
        return None if broadcast or reply is None else reply.encode()

    def _execute(self, req: ic.Request):
        c = req.cmd
        spec = req.spec
        if not spec.is_write:
            return self._read(c)
        if spec.no_reply:
            self._setpoint(c, req.value)
            return None
        ok = self._write(c, req)
        return ic.WriteAck(c, ok)

    def _read(self, c: int):
        fs = self.p.current_full_scale_a
        if c == Cmd.READ_CVP:
            return ic.CvpReply.from_values(self.measured_position_r, self.velocity_rpm, self.current_a, fs)
        if c == Cmd.READ_ALARM:
            return ic.AlarmReply(self.alarm_word)
        if c == Cmd.SERIAL_NUMBER:
            return ic.SerialReply(_serial_for(self.device_id))
        spec = COMMANDS[c]
        values = {
            Cmd.HEARTBEAT: 1,
            Cmd.READ_POWER: int(self.powered),
            Cmd.READ_MODE: int(self.mode),
            Cmd.READ_LAST_STATE: 1,
            Cmd.READ_POSITION_LIMIT_ENABLE: int(self.position_limit_enabled),
            Cmd.READ_CURRENT: self.current_a / fs,
            Cmd.READ_VELOCITY: self.velocity_rpm / VELOCITY_FULL_SCALE_RPM,
            Cmd.READ_POSITION: self.measured_position_r,
            Cmd.READ_VOLTAGE: self.supply_voltage_v,
            Cmd.READ_CURRENT_FULL_SCALE: fs,
            Cmd.READ_CURRENT_LIMIT: self.current_limit_a / fs,
            Cmd.READ_VELOCITY_LIMIT: self.velocity_limit_rpm / VELOCITY_FULL_SCALE_RPM,
            Cmd.READ_MOTOR_TEMP: self.motor_temp_c,
            Cmd.READ_INVERTER_TEMP: self.inverter_temp_c,
            Cmd.READ_MOTOR_PROTECT_TEMP: self.motor_protect_c,
            Cmd.READ_MOTOR_RECOVER_TEMP: self.motor_recover_c,
            Cmd.READ_INVERTER_PROTECT_TEMP: self.inverter_protect_c,
            Cmd.READ_INVERTER_RECOVER_TEMP: self.inverter_recover_c,
            Cmd.READ_POSITION_LIMIT_HIGH: self.position_limit_high_r,
            Cmd.READ_POSITION_LIMIT_LOW: self.position_limit_low_r,
        }
        v = values[Cmd(c)]
        if spec.q is None:
            raw = int(v)
        else:
            lo, hi = {Layout.I16: (-(1 << 15), (1 << 15) - 1), Layout.U16: (0, (1 << 16) - 1)}.get(
                spec.reply, (-(1 << 31), (1 << 31) - 1)
            )
            raw = max(lo, min(hi, round(v * (1 << spec.q))))
        return ic.ValueReply(c, raw)

    def _setpoint(self, c: int, value: float) -> None:
        if not self.operable:
            self.ignored_setpoints += 1
            return
        if c == Cmd.SET_CURRENT:
            self.target_current_a = value * self.p.current_full_scale_a
        elif c == Cmd.SET_VELOCITY:
            self.target_velocity_rpm = value * VELOCITY_FULL_SCALE_RPM
        elif c == Cmd.SET_POSITION:
            if self.mode == Mode.POSITION and abs(value - self.position_r) > 1.0:
                # Wiki appendix D: "If the difference between the set position and the current
                # position exceeds 1R, it will not respond" — and alarm 0x0200 "step is too big".
                self._raise(Alarm.POSITION_STEP)
                self.ignored_setpoints += 1
                return
            if self.position_limit_enabled:
                value = min(max(value, self.position_limit_low_r), self.position_limit_high_r)
            self.target_position_r = value

    def _write(self, c: int, req: ic.Request) -> bool:
        v = req.value
        fs = self.p.current_full_scale_a
        if c == Cmd.SET_POWER:
            if req.raw not in (0, 1):
                return False
            self.powered = req.raw == 1
            self._hold()
            return True
        if c == Cmd.SET_MODE:
            if not self.powered or req.raw not in (1, 2, 3, 6, 7):
                return False  # homing (8) is not modelled
            self.mode = Mode(req.raw)
            self._hold()
            return True
        if c == Cmd.CLEAR_ALARM:
            self._clear_alarms()
            return self.alarm_word == 0
        if c == Cmd.SAVE:
            return True
        if c == Cmd.SET_CURRENT_LIMIT:
            if not 0.0 <= v * fs <= self.p.max_current_a + 1e-9:
                return False
            self.current_limit_a = v * fs
            return True
        if c == Cmd.SET_VELOCITY_LIMIT:
            if not 0.0 <= v <= 1.0:
                return False
            self.velocity_limit_rpm = v * VELOCITY_FULL_SCALE_RPM
            return True
        if c in (Cmd.SET_MOTOR_PROTECT_TEMP, Cmd.SET_MOTOR_RECOVER_TEMP):
            lo, hi = VARIANTS[self.p.variant].motor_protect_range_c
            if not lo <= v <= hi:
                return False
            if c == Cmd.SET_MOTOR_PROTECT_TEMP:
                self.motor_protect_c = v
            else:
                self.motor_recover_c = v
            return True
        if c in (Cmd.SET_INVERTER_PROTECT_TEMP, Cmd.SET_INVERTER_RECOVER_TEMP):
            if not 25.0 <= v <= 120.0:
                return False
            if c == Cmd.SET_INVERTER_PROTECT_TEMP:
                self.inverter_protect_c = v
            else:
                self.inverter_recover_c = v
            return True
        if c == Cmd.SET_POSITION_LIMIT_HIGH:
            self.position_limit_high_r = v
            return True
        if c == Cmd.SET_POSITION_LIMIT_LOW:
            self.position_limit_low_r = v
            return True
        if c == Cmd.SET_POSITION_LIMIT_ENABLE:
            if req.raw not in (0, 1):
                return False
            self.position_limit_enabled = req.raw == 1
            return True
        return False

    def _clear_alarms(self) -> None:
        keep = 0
        if self.motor_temp_c > self.motor_recover_c or self.inverter_temp_c > self.inverter_recover_c:
            keep |= Alarm.OVER_TEMPERATURE
        if self.load_lost:
            keep |= Alarm.SIM_LOAD_LOST
        keep |= self.held_faults
        if self.supply_voltage_v < 24.0:
            keep |= Alarm.UNDER_VOLTAGE
        if self.supply_voltage_v > 45.0:
            keep |= Alarm.OVER_VOLTAGE
        was = self.alarm_word
        self.alarm_word &= int(keep)
        if was and not self.alarm_word:
            self._hold()

    def _hold(self) -> None:
        """Setpoints that keep the motor where it is (after power-on, a mode change, a cleared alarm)."""
        self.target_position_r = self.position_r
        self._profile_pos_r = self.position_r
        self._profile_vel_rpm = self.velocity_rpm
        self.target_velocity_rpm = 0.0
        self.target_current_a = 0.0
        self._vel_integral_a = 0.0

    # ------------------------------------------------------------------ physics
    def step(self, dt_s: float, shaft_angle_rad: float, shaft_velocity_rad_s: float) -> float:
        """Advance ``dt_s``; shaft = output side (capstan). Returns the output torque (N m).

        Scalar math every physics step; an unpowered drive at rest and at ambient temperature does
        no loop or thermal work (its state cannot change)."""
        p = self.p
        g = p.gear_ratio
        self.position_r = shaft_angle_rad * g / TWO_PI
        self.velocity_rpm = shaft_velocity_rad_s * g * 60.0 / TWO_PI
        if not 24.0 <= self.supply_voltage_v <= 45.0:
            self._check_voltage()
        current_cmd = 0.0
        if self.powered and self.alarm_word == 0:
            current_cmd = self._loops(dt_s, shaft_velocity_rad_s)
            limit = self.current_limit_a if self.current_limit_a < self._max_current_a else self._max_current_a
            current_cmd = max(-limit, min(limit, current_cmd))
        else:
            self._vel_integral_a = 0.0
        if current_cmd != 0.0 or self.current_a != 0.0:
            if dt_s != self._lag_dt_s:
                self._lag_for(dt_s)
            self.current_a += self._lag_a * (current_cmd - self.current_a)
        amb = p.ambient_temp_c
        if self.current_a != 0.0 or self.motor_temp_c != amb or self.inverter_temp_c != amb:
            self._thermal(dt_s)
        return p.torque_constant_n_m_a * self.current_a

    def _loops(self, dt_s: float, vel_out_rad_s: float) -> float:
        p = self.p
        g = p.gear_ratio
        mode = self.mode
        if mode == _CURRENT:
            return self.target_current_a
        if mode == _POSITION or mode == _PROFILE_POSITION:
            target = self.target_position_r
            if mode == _PROFILE_POSITION:
                target = self._profile_position(dt_s)
            vel_cmd_out = p.position_kp_1_s * (target - self.position_r) * TWO_PI / g
        else:
            vel_rpm = self.target_velocity_rpm
            if mode == _PROFILE_VELOCITY:
                step = p.profile_acceleration_rpm_s * dt_s
                self._profile_vel_rpm += max(-step, min(step, vel_rpm - self._profile_vel_rpm))
                vel_rpm = self._profile_vel_rpm
            vel_cmd_out = vel_rpm * _RPM_TO_RAD_S / g
        vmax_out = self.velocity_limit_rpm * _RPM_TO_RAD_S / g
        if vel_cmd_out > vmax_out:
            vel_cmd_out = vmax_out
        elif vel_cmd_out < -vmax_out:
            vel_cmd_out = -vmax_out
        err = vel_cmd_out - vel_out_rad_s
        limit = self.current_limit_a if self.current_limit_a < self._max_current_a else self._max_current_a
        i = self._vel_integral_a + p.velocity_ki_a_rad * err * dt_s
        self._vel_integral_a = limit if i > limit else (-limit if i < -limit else i)
        return p.velocity_kp_a_s_rad * err + self._vel_integral_a

    def _profile_position(self, dt_s: float) -> float:
        """Trapezoidal profile from the last profile point toward the target (motor side)."""
        p = self.p
        vmax = min(p.profile_velocity_rpm, self.velocity_limit_rpm) / 60.0  # R/s
        amax = p.profile_acceleration_rpm_s / 60.0
        dist = self.target_position_r - self._profile_pos_r
        v = self._profile_vel_rpm / 60.0
        stop_dist = v * v / (2 * amax) if amax > 0 else 0.0
        want = math.copysign(vmax, dist) if abs(dist) > stop_dist else 0.0
        dv = max(-amax * dt_s, min(amax * dt_s, want - v))
        v += dv
        self._profile_pos_r += v * dt_s
        if abs(self.target_position_r - self._profile_pos_r) < abs(v) * dt_s or dist == 0:
            if abs(v) <= amax * dt_s * 2:
                self._profile_pos_r, v = self.target_position_r, 0.0
        self._profile_vel_rpm = v * 60.0
        return self._profile_pos_r

    def _thermal(self, dt_s: float) -> None:
        p = self.p
        i2 = self.current_a * self.current_a
        amb = p.ambient_temp_c
        self.motor_temp_c += (
            dt_s
            * (p.winding_resistance_ohm * i2 - (self.motor_temp_c - amb) / p.motor_thermal_resistance_k_w)
            / p.motor_thermal_capacity_j_k
        )
        self.inverter_temp_c += (
            dt_s
            * (p.inverter_loss_ohm * i2 - (self.inverter_temp_c - amb) / p.inverter_thermal_resistance_k_w)
            / p.inverter_thermal_capacity_j_k
        )
        if self.motor_temp_c >= self.motor_protect_c or self.inverter_temp_c >= self.inverter_protect_c:
            self._raise(Alarm.OVER_TEMPERATURE)
