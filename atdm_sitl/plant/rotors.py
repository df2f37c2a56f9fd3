"""Hexa-X rotor model: [0, 1] command -> first-order motor lag -> thrust k_f omega^2 and yaw moment.

The command maps linearly onto the commanded rotor speed, omega_ref = u * omega_max (like Gazebo's
motor model without its offset), and the motor follows with a first-order lag that is faster
spinning up than down (Gazebo's typhoon: 12.5 ms / 25 ms). Thrust k_f omega^2 with
k_f = max_thrust / omega_max^2; reaction yaw moment = km * thrust (sign per rotor direction, applied
through the actuator gear in the MJCF). Constants and their sources: ``[rotors]`` in atdm.toml.

Within one :meth:`RotorModel.advance` (one ``Plant.step(n)``) the commands are constant, so the lag
is advanced in closed form: each rotor approaches its target monotonically, the up/down time constant
cannot switch within the call, and omega after k steps of dt is
``target + (omega_0 - target) (1 - alpha)^k`` with ``alpha = 1 - exp(-dt / tau)`` -- the exact
discretisation of the first-order lag, the same numbers a step-by-step recursion gives (to rounding),
for all n steps in one compiled call (:func:`atdm_sitl.plant.step_kernel.lag_thrusts_n`). No MuJoCo here.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.plant.step_kernel import lag_thrusts_n
from atdm_sitl.vehicle.config import RotorConfig


class RotorModel:
    def __init__(self, config: RotorConfig) -> None:
        self._cfg = config
        self._k_f = config.thrust_coefficient_n_s2
        self._omega = np.zeros(config.count)
        self._target = np.zeros(config.count)
        self._alpha_dt = -1.0
        self._alpha_up = self._alpha_down = 0.0

    @property
    def omega_rad_s(self) -> np.ndarray:
        return self._omega.copy()

    def set_commands(self, commands: np.ndarray) -> None:
        """Normalised commands in [0, 1] (PX4 motor outputs); out-of-range values are a bug upstream."""
        # Every HIL tick: scalar checks on six floats (numpy's asarray/isfinite/clip on six values
        # cost more than the checks themselves; bench/RESULTS.md).
        values = commands.tolist() if isinstance(commands, np.ndarray) else list(commands)
        if len(values) != self._cfg.count or (values and isinstance(values[0], list)):
            raise ValueError(f"expected {self._cfg.count} rotor commands, got shape {np.shape(commands)}")
        w_max = self._cfg.max_omega_rad_s
        target = []
        for u in values:
            u = float(u)
            if not math.isfinite(u):
                raise ValueError(f"rotor commands must be finite, got {values}")
            target.append(w_max * (0.0 if u < 0.0 else 1.0 if u > 1.0 else u))
        self._target = np.array(target)

    def advance(self, n: int, dt_s: float) -> np.ndarray:
        """Advance the motor lag by n steps of dt_s; returns each step's thrusts (N), shape (n, count)."""
        if dt_s != self._alpha_dt:
            # Exact discretisation of the first-order lag (stable for any dt), cached per dt.
            self._alpha_up = 1.0 - math.exp(-dt_s / self._cfg.time_constant_up_s)
            self._alpha_down = 1.0 - math.exp(-dt_s / self._cfg.time_constant_down_s)
            self._alpha_dt = dt_s
        out = np.empty((n, self._cfg.count))
        lag_thrusts_n(self._omega, self._target, self._alpha_up, self._alpha_down, self._k_f, out)
        return out

    def thrust_n(self) -> np.ndarray:
        return self._k_f * np.square(self._omega)

    def yaw_moment_frd_n_m(self) -> np.ndarray:
        """Per-rotor reaction moment about body z (FRD): a CCW rotor (+1) yaws the body clockwise."""
        return np.asarray(self._cfg.directions) * self._cfg.moment_coefficient_m * self.thrust_n()

    def hover_command(self, mass_kg: float, gravity_m_s2: float) -> float:
        """The command that holds mass_kg in a level hover (all rotors equal)."""
        per_rotor = mass_kg * gravity_m_s2 / self._cfg.count
        return float(np.sqrt(per_rotor / self._k_f) / self._cfg.max_omega_rad_s)
