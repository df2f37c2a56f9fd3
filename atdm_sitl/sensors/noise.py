"""Noise processes shared by the sensor models (all driven by a caller-owned Generator).

The discretisation follows the Gazebo rotors_simulator / PX4 SITL IMU plugin (after Kalibr's IMU
noise model): white noise of density ``n`` sampled at period ``dt`` has standard deviation
``n / sqrt(dt)``; a bias with random-walk density ``b`` and correlation time ``tau`` is a first-order
Gauss-Markov process with ``phi = exp(-dt / tau)`` and driving standard deviation
``sqrt(b^2 tau / 2 (1 - exp(-2 dt / tau)))``, which tends to the plain random walk ``b sqrt(dt)``
as ``tau -> inf``.
"""

from __future__ import annotations

import math

import numpy as np


def white_sigma(noise_density: float, dt_s: float) -> float:
    """Per-sample standard deviation of white noise with the given density (unit/sqrt(Hz))."""
    return noise_density / math.sqrt(dt_s)


class GaussMarkov:
    """A vector first-order Gauss-Markov process (a pure random walk when ``tau_s`` is infinite)."""

    __slots__ = ("_rng", "_phi", "_sigma_d", "value")

    def __init__(self, rng: np.random.Generator, dim: int, random_walk_density: float, tau_s: float,
                 dt_s: float, initial_sigma: float = 0.0) -> None:
        self._rng = rng
        if math.isinf(tau_s):
            self._phi = 1.0
            self._sigma_d = random_walk_density * math.sqrt(dt_s)
        else:
            self._phi = math.exp(-dt_s / tau_s)
            self._sigma_d = math.sqrt(random_walk_density**2 * tau_s / 2.0 * -math.expm1(-2.0 * dt_s / tau_s))
        self.value = initial_sigma * rng.standard_normal(dim) if initial_sigma > 0 else np.zeros(dim)

    def step(self) -> np.ndarray:
        """Advance one sample period and return the new value."""
        self.value = self._phi * self.value + self._sigma_d * self._rng.standard_normal(self.value.shape[0])
        return self.value
