"""The linear extended state observer the controller's disturbance rejection runs on (Han's ADRC;
Gao 2003's bandwidth parameterisation: both observer poles at -w, gains 2 w and w^2).
"""

from __future__ import annotations


class ExtendedStateObserver:
    """Per-axis linear extended state observer on dx/dt = u + d (bandwidth w: gains 2w, w^2), in
    scalar arithmetic (lists of three floats)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0]
        self.d = [0.0, 0.0, 0.0]
        self.primed = False

    def track(self, measured) -> None:
        """Follow the measurement without estimating a disturbance (on the ground)."""
        self.x = list(measured)
        self.d = [0.0, 0.0, 0.0]
        self.primed = True

    def update(
        self,
        measured,
        model_input,
        w: float,
        dt: float,
        limit: float,
        frozen: tuple[bool, bool, bool] = (False, False, False),
    ) -> None:
        if not self.primed:
            self.track(measured)
            return
        x, d = self.x, self.d
        nx, nd = [0.0] * 3, [0.0] * 3
        for i in range(3):
            e = measured[i] - x[i]
            nx[i] = x[i] + dt * (model_input[i] + d[i] + 2.0 * w * e)
            nd[i] = d[i] if frozen[i] else min(max(d[i] + dt * w * w * e, -limit), limit)
        self.x, self.d = nx, nd
