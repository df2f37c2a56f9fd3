"""MuJoCo's own stepping functions as C addresses, so a compiled loop can call them between its steps.

``Plant.step(n)`` runs n physics steps, each "arm and rotor inputs, then ``mj_step``". From Python
every ``mujoco.mj_step`` and every kernel call pays the bindings' overhead, a good fraction of a
hover ``mj_step`` of this model. Called from numba (an indirect call to the address,
:func:`call_model_data`; :func:`load_int32` and :func:`store_int32` read and write the model's
flags) the same C function on the same ``mjModel``/``mjData`` costs nothing extra, so the plant's
step loop is one compiled call (:func:`atdm_sitl.plant.step_kernel.servo_steps`). These
intrinsics are compiled into the kernels that call them, and cached with them: after editing one,
touch ``step_kernel.py``.

It is the very library the ``mujoco`` bindings use: the package ships ``libmujoco.so.<version>``
beside its extension modules, which link it by that name, and ``dlopen`` of an already loaded file
returns the loaded instance, so the physics (and its global state) is one. ``MjModel._address`` and
``MjData._address`` are the bindings' pointers to the C structs (the interface MuJoCo's own rollout
and MJX use). Anything missing (another platform's file name, another bindings version) makes
:func:`entry_points` return None and the plant keeps its Python loop: same physics, bit for bit
(tests/test_plant_step.py), only slower.
"""

from __future__ import annotations

from atdm_sitl import _numba_cache  # noqa: F401  (before numba: it reads its cache directory once)

# isort: split

import ctypes
import glob
import os
from dataclasses import dataclass
from functools import cache

import mujoco

from atdm_sitl.jit import HAVE_NUMBA, intrinsic, ir, types  # numba if installed (the [fast] extra)


@dataclass(frozen=True, slots=True)
class EntryPoints:
    """Addresses of ``void f(const mjModel*, mjData*)`` functions of the bindings' libmujoco, and
    where an ``mjModel`` keeps ``opt.disableflags``."""

    mj_step: int
    #: The second half of a step (acceleration stage, checks, integration), for a state whose
    #: position and velocity stages are already computed (``mj_step1`` or ``mj_forward``).
    mj_step2: int
    #: The first half of ``mj_step`` is these three: the state's checks, then ``mj_forward``.
    mj_checkPos: int
    mj_checkVel: int
    mj_forward: int
    #: Byte offset of the int ``opt.disableflags`` in ``mjModel`` (the same for every model of this
    #: library): a compiled loop switches MuJoCo's sensor stage off for the steps nobody reads.
    disableflags_offset: int


#: int32 patterns written through the bindings to find ``opt.disableflags`` in the struct.
_FLAG_PROBES = ((0, 0x2A5), (0x15A, 0x0F0F))
#: How far into mjModel to look: its size fields and ``opt`` come first (the flags at byte 1072 in MuJoCo 4.0.1).
_PROBE_BYTES = 8192


def _disableflags_offset() -> int | None:
    """The offset of ``opt.disableflags`` in ``mjModel``: the one int32 that reads each probe value
    after the bindings wrote it (they expose no address for the option struct)."""
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    found: set[int] | None = None
    for before, after in _FLAG_PROBES:
        model.opt.disableflags = before
        a = ctypes.string_at(model._address, _PROBE_BYTES)
        model.opt.disableflags = after
        b = ctypes.string_at(model._address, _PROBE_BYTES)
        hits = {
            i
            for i in range(0, _PROBE_BYTES - 3, 4)
            if int.from_bytes(a[i : i + 4], "little") == before and int.from_bytes(b[i : i + 4], "little") == after
        }
        found = hits if found is None else found & hits
    model.opt.disableflags = 0
    return found.pop() if found is not None and len(found) == 1 else None


@cache
def entry_points() -> EntryPoints | None:
    """The C entry points, or None if this platform's bindings do not expose them (or numba, which the
    loop that calls them needs, is not installed)."""
    if not HAVE_NUMBA:
        return None
    if not (hasattr(mujoco.MjModel, "_address") and hasattr(mujoco.MjData, "_address")):
        return None
    paths = glob.glob(os.path.join(os.path.dirname(mujoco.__file__), f"libmujoco.so.{mujoco.__version__}"))
    if len(paths) != 1:
        return None
    offset = _disableflags_offset()
    if offset is None:
        return None
    try:
        lib = ctypes.CDLL(paths[0])
        functions = [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value or 0 for name in EntryPoints.__slots__[:-1]]
    except (OSError, AttributeError):
        return None
    if not all(functions):
        return None  # a missing symbol: no C entry points on this build
    step, step2, check_pos, check_vel, forward = functions
    return EntryPoints(step, step2, check_pos, check_vel, forward, offset)


# ---- calling them from compiled code (numba intrinsics) ------------------------------------------


@intrinsic
def call_model_data(typingctx, fn_address, model_address, data_address):
    """Call ``void f(const mjModel*, mjData*)`` at ``fn_address`` (all three plain integers)."""
    if not all(isinstance(a, types.Integer) for a in (fn_address, model_address, data_address)):
        return None

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fn = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return types.void(fn_address, model_address, data_address), codegen


@intrinsic
def load_int32(typingctx, address):
    """The int32 at ``address`` (a plain integer)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()))

    return types.int32(address), codegen


@intrinsic
def store_int32(typingctx, address, value):
    """Write ``value`` as an int32 at ``address`` (both plain integers)."""
    if not (isinstance(address, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        value = context.cast(builder, args[1], signature.args[1], types.int32)
        builder.store(value, builder.inttoptr(args[0], ir.IntType(32).as_pointer()))
        return context.get_dummy_value()

    return types.void(address, value), codegen
