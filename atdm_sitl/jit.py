"""Optional compilation: numba's ``njit`` with the ``[fast]`` extra, the same functions as Python without it.

The kernels (:mod:`atdm_sitl.plant.step_kernel`, :mod:`atdm_sitl.autopilot.control.kernel`,
:mod:`atdm_sitl.autopilot.estimation.kernel`) are written in the subset of Python that numba compiles,
so without numba they run as ordinary Python functions on the same arrays, with the same results,
only slower. The one thing that exists only compiled is the plant's loop that calls MuJoCo's C step
functions by address (numba intrinsics): without numba :func:`atdm_sitl.plant.mujoco_c.entry_points`
returns None and the plant steps through its Python loop, the same physics.

The kernel modules import ``njit``, ``intrinsic``, ``types``, ``ir`` and ``numba_event`` from here and
nowhere else, so this is the one place that knows whether numba is installed.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from atdm_sitl.errors import MissingExtraError

try:
    from llvmlite import ir
    from numba import njit, types
    from numba.core import event as numba_event
    from numba.extending import intrinsic as _numba_intrinsic

    # numba's stubs type an intrinsic's calls with the typing context first; numba supplies that
    # argument itself, so the kernels call intrinsics without it.
    intrinsic: Callable[[Callable[..., Any]], Callable[..., Any]] = _numba_intrinsic

    HAVE_NUMBA = True
except ImportError:  # the [fast] extra is not installed
    HAVE_NUMBA = False
    ir = types = None  # type: ignore[assignment]  # read only inside intrinsics' typing functions, which only numba calls

    def njit(*args, **options):  # type: ignore[no-redef]
        """``@njit`` and ``@njit(cache=True, ...)`` without numba: the function itself, uncompiled."""
        if len(args) == 1 and callable(args[0]) and not options:
            return args[0]
        return lambda fn: fn

    def intrinsic(fn):
        """A numba intrinsic has no Python body: calling one without numba is a usage error."""

        def unavailable(*args):
            raise MissingExtraError("fast", "numba", f"{fn.__name__} (a compiled-only numba intrinsic)")

        unavailable.__name__ = fn.__name__
        return unavailable

    # numba's compiler-event API as far as the kernels use it: no compiler, no events to listen to.
    numba_event = SimpleNamespace(  # type: ignore[assignment]
        Listener=object, Event=object, register=lambda kind, listener: None
    )

__all__ = ["HAVE_NUMBA", "intrinsic", "ir", "njit", "numba_event", "types"]
