"""The land detector's criteria the commander uses (PX4 ``src/modules/land_detector``, multicopter).

- At rest (for the arming check): estimated |v_z| < LNDMC_Z_VEL_MAX, |v_xy| < LNDMC_XY_VEL_MAX and
  body rate < LNDMC_ROT_MAX; :attr:`LandDetector.at_rest_since_us` says since when.
- Touchdown: during a commanded descent, |v_z| < LNDMC_Z_VEL_MAX and |v_xy| < LNDMC_XY_VEL_MAX held
  for LNDMC_TRIG_TIME. PX4's detector also has a thrust criterion, which needs hover-thrust
  knowledge we leave to control.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.autopilot.interfaces import EstimatorOutput, ParamReader


class LandDetector:
    """Since when the vehicle has been still, and whether a descent has touched down."""

    def __init__(self, params: ParamReader) -> None:
        self._params = params
        self.at_rest_since_us: int | None = None
        self._touchdown_since_us: int | None = None

    def reset(self) -> None:
        self.at_rest_since_us = None
        self._touchdown_since_us = None

    def update_rest(self, est: EstimatorOutput) -> None:
        """Track since when the estimate says the vehicle is still (for the arming check)."""
        vn, ve, vd = est.velocity_ned_m_s.tolist()
        wx, wy, wz = est.angular_velocity_frd_rad_s.tolist()
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)  # scalar math: this runs at every commander step
        get = self._params.get
        # Written so that NaN anywhere counts as moving.
        still = (
            abs(vd) < get("LNDMC_Z_VEL_MAX")
            and math.hypot(vn, ve) < get("LNDMC_XY_VEL_MAX")
            and rate < math.radians(get("LNDMC_ROT_MAX"))
        )
        if not still:
            self.at_rest_since_us = None
        elif self.at_rest_since_us is None:
            self.at_rest_since_us = est.time_us

    def touchdown(self, est: EstimatorOutput, descending: bool) -> bool:
        """True once a commanded descent (``descending``) has been still for LNDMC_TRIG_TIME; the
        timer then starts over."""
        if not descending:
            self._touchdown_since_us = None
            return False
        v = np.asarray(est.velocity_ned_m_s, dtype=float)
        still = abs(float(v[2])) < self._params.get("LNDMC_Z_VEL_MAX") and float(
            np.hypot(v[0], v[1])
        ) < self._params.get("LNDMC_XY_VEL_MAX")
        if not still:
            self._touchdown_since_us = None
            return False
        if self._touchdown_since_us is None:
            self._touchdown_since_us = est.time_us
        if (est.time_us - self._touchdown_since_us) * 1e-6 >= self._params.get("LNDMC_TRIG_TIME"):
            self._touchdown_since_us = None
            return True
        return False
