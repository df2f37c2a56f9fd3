"""Ctrl-C and SIGTERM held over the stretches they must not cut (atdm_sitl.signals), and over numba's
compiles, where a KeyboardInterrupt raised in LLVM's ctypes callbacks would be printed and lost.

CI failure this guards: a SIGINT 0.5 s into ``atdm-sitl run`` landed while the first plant step loaded
its kernels from numba's cache; "Exception ignored ... KeyboardInterrupt" was printed and the run flew
its full 600 s instead of stopping.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest
from numba import njit
from numba.core import event as numba_event

from atdm_sitl.plant import step_kernel
from atdm_sitl.signals import signals_deferred, sigterm_as_interrupt


def test_a_signal_inside_the_block_is_delivered_when_it_ends():
    ran = []
    with pytest.raises(KeyboardInterrupt), signals_deferred():
        signal.raise_signal(signal.SIGINT)
        ran.append("after the signal")  # the block goes on to its end
    assert ran == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_signal_sent_from_another_thread_is_held_too():
    # A process-directed signal may be taken by any thread that does not block it; the hold must not
    # depend on which one (why the handlers are swapped instead of the main thread's mask blocked).
    sender = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT))
    with pytest.raises(KeyboardInterrupt), signals_deferred():
        sender.start()
        sender.join(5.0)
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:  # long enough for Python to have run a handler
            pass
    assert not sender.is_alive()


def test_sigterm_held_then_raised_as_an_interrupt():
    with sigterm_as_interrupt(), pytest.raises(KeyboardInterrupt, match="SIGTERM"), signals_deferred():
        signal.raise_signal(signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_nothing_is_raised_without_a_signal_and_nesting_delivers_once():
    with signals_deferred():
        pass
    with pytest.raises(KeyboardInterrupt), signals_deferred(), signals_deferred():
        signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class _InterruptMidCompile(numba_event.Listener):
    """Sends a Ctrl-C to this process while numba compiles (inside its compiler lock)."""

    def on_start(self, event: numba_event.Event) -> None:
        signal.raise_signal(signal.SIGINT)

    def on_end(self, event: numba_event.Event) -> None:
        pass


def _fresh_kernel():
    def add_one(x):
        return x + 1.0

    return njit(add_one)  # not cached: every call of a fresh one compiles


def _interrupted_compile():
    kernel = _fresh_kernel()
    with numba_event.install_listener("numba:compile", _InterruptMidCompile()), pytest.raises(KeyboardInterrupt):
        kernel(1.0)
    return kernel


def test_a_ctrl_c_during_a_compile_waits_for_it_and_still_stops():
    assert step_kernel is not None  # importing the kernels registers the hold
    kernel = _interrupted_compile()
    assert len(kernel.overloads) == 1, "the compile was cut short"
    assert kernel(1.0) == 2.0


def test_without_the_hold_the_same_ctrl_c_cuts_the_compile():
    # The contrast that shows the hold is what keeps the compile whole.
    hold = step_kernel.SIGNALS_HELD_WHILE_COMPILING
    numba_event.unregister("numba:compiler_lock", hold)
    try:
        kernel = _interrupted_compile()
    finally:
        numba_event.register("numba:compiler_lock", hold)
    assert len(kernel.overloads) == 0
