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

    __slots__ = ("_phi", "_rng", "_sigma_d", "value")

    def __init__(
        self,
        rng: np.random.Generator,
        dim: int,
        random_walk_density: float,
        tau_s: float,
        dt_s: float,
        initial_sigma: float = 0.0,
    ) -> None:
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


class BlockNoise:
    """Per-sample noise of a group of channels: white noise plus a Gauss-Markov bias per channel,
    pre-drawn from the Generator in blocks (one draw and a few vector operations per ``block``
    samples instead of several small numpy calls per sample: the sensors run every tick of the
    lockstep loop, whose budget at 40x real time is a 4 ms tick in 100 us).

    Same model and statistics as :func:`white_sigma` + :class:`GaussMarkov` sampled one by one; the
    sequence differs (another order of draws from the same seeded Generator) and is just as
    reproducible. Parameters are per channel (scalars broadcast): ``white_sigma`` per sample,
    ``random_walk_density`` and ``tau_s`` of the bias (``inf`` = pure random walk), ``initial_sigma``
    of the turn-on bias. The bias recursion ``b_k = phi b_(k-1) + s w_k`` is evaluated in closed
    form, ``b_k = phi^k (b_0 + s sum_(j<=k) phi^-j w_j)``, over sub-blocks short enough
    (``k dt <= tau``) that ``phi^-k <= e`` keeps it exact to a few ulps.
    """

    __slots__ = (
        "_bias",
        "_bias_rows",
        "_block",
        "_dim",
        "_next",
        "_phi",
        "_rng",
        "_rows",
        "_sigma_d",
        "_sub",
        "_white",
    )

    def __init__(
        self,
        rng: np.random.Generator,
        dim: int,
        dt_s: float,
        *,
        white_sigma=0.0,
        random_walk_density=0.0,
        tau_s=math.inf,
        initial_sigma=0.0,
        block: int = 250,
    ) -> None:
        self._rng, self._dim, self._block = rng, dim, int(block)
        ones = np.ones(dim)
        self._white = np.asarray(white_sigma, dtype=float) * ones
        density = np.asarray(random_walk_density, dtype=float) * ones
        tau = np.asarray(tau_s, dtype=float) * ones
        finite = np.isfinite(tau)
        safe_tau = np.where(finite, tau, 1.0)
        self._phi = np.where(finite, np.exp(-dt_s / safe_tau), 1.0)
        self._sigma_d = np.where(
            finite, np.sqrt(density**2 * safe_tau / 2.0 * -np.expm1(-2.0 * dt_s / safe_tau)), density * math.sqrt(dt_s)
        )
        shortest = float(np.min(tau[finite])) if finite.any() else math.inf
        self._sub = max(1, min(self._block, int(shortest / dt_s))) if math.isfinite(shortest) else self._block
        sigma0 = np.asarray(initial_sigma, dtype=float) * ones
        self._bias = sigma0 * rng.standard_normal(dim) if np.any(sigma0 > 0) else np.zeros(dim)
        self._bias_rows = np.zeros((0, dim))
        self._rows: list[np.ndarray] = []
        self._next = 0

    @property
    def bias(self) -> np.ndarray:
        """The bias of the last sample handed out (the turn-on bias before the first)."""
        return self._bias_rows[self._next - 1].copy() if self._next else self._bias.copy()

    def _refill(self) -> None:
        n, dim = self._block, self._dim
        draws = self._rng.standard_normal((n, 2 * dim))
        bias = np.empty((n, dim))
        b = self._bias  # the bias before this block: b_0 of the recursion
        for s in range(0, n, self._sub):
            w = draws[s : s + self._sub, dim:]
            k = np.arange(1, w.shape[0] + 1, dtype=float)[:, None]
            phi_k = self._phi**k
            bias[s : s + w.shape[0]] = phi_k * (b + self._sigma_d * np.cumsum(w / phi_k, axis=0))
            b = bias[s + w.shape[0] - 1]
        self._bias, self._bias_rows = b.copy(), bias
        total = bias + self._white * draws[:, :dim]
        self._rows = list(total)  # row views: handing one out is a list index, not a numpy slice
        self._next = 0

    def next(self) -> np.ndarray:
        """The noise (bias + white) of the next sample, one value per channel. Do not modify it."""
        if self._next >= len(self._rows):
            self._refill()
        row = self._rows[self._next]
        self._next += 1
        return row
