"""MuJoCo's own ``mj_step`` as a C function pointer, so a compiled loop can call it between its steps.

``Plant.step(n)`` runs n physics steps, each "arm and rotor inputs, then ``mj_step``". From Python
every ``mujoco.mj_step`` and every kernel call costs a few microseconds of binding overhead, about a
third of a hover ``mj_step`` of this model per step. Called from numba through ctypes, the same C
function on the same ``mjModel``/``mjData`` costs nothing extra, so the plant's step loop runs in one
compiled call (:func:`atdm_sitl.plant.step_kernel.servo_tendon_steps`).

It is the very library the ``mujoco`` bindings use: the package ships ``libmujoco.so.<version>``
beside its extension modules, which link it by that name, and ``dlopen`` of an already loaded file
returns the loaded instance, so the physics (and its global state) is one. ``MjModel._address`` and
``MjData._address`` are the bindings' pointers to the C structs (the interface MuJoCo's own rollout
and MJX use). Anything missing (another platform's file name, another bindings version) makes
:func:`mj_step_c` return None and the plant keeps its Python loop: same physics, bit for bit
(tests/test_plant_step.py), only slower.
"""

from __future__ import annotations

import ctypes
import glob
import os
from functools import cache

import mujoco


@cache
def mj_step_c() -> ctypes._CFuncPtr | None:
    """``void mj_step(const mjModel*, mjData*)`` from the bindings' libmujoco, or None if unavailable."""
    if not (hasattr(mujoco.MjModel, "_address") and hasattr(mujoco.MjData, "_address")):
        return None
    pattern = os.path.join(os.path.dirname(mujoco.__file__), f"libmujoco.so.{mujoco.__version__}")
    paths = glob.glob(pattern)
    if len(paths) != 1:
        return None
    try:
        lib = ctypes.CDLL(paths[0])
    except OSError:
        return None
    fn = lib.mj_step
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = None
    return fn
