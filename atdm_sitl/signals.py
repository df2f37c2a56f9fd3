"""Ctrl-C and SIGTERM as clean shutdowns, and the stretches of code they must not land in.

Python turns SIGINT into KeyboardInterrupt, so ``with FlightRecorder(...)`` (or ``try/finally``)
finalises the recording on Ctrl-C. SIGTERM's default action kills the process without unwinding, which
would leave the last batches unwritten and the .rrd without its footer. Inside
:func:`sigterm_as_interrupt` a SIGTERM raises KeyboardInterrupt in the main thread instead; the
previous handler is restored on exit.

:func:`signals_deferred` holds both back over a stretch an interrupt must not cut: a recording's
finalisation (a second Ctrl-C), or numba loading a compiled kernel, whose LLVM object-cache callbacks
are ctypes callbacks: a KeyboardInterrupt raised inside one is printed as "Exception ignored" and lost,
so the run it was meant to stop would go on (:mod:`atdm_sitl.plant.step_kernel` holds signals for every
compile). The only state kept is what the :mod:`signal` module holds.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: The signals a user stops a run with.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt (main thread only; elsewhere a no-op,
    since Python delivers signals to the main thread and only it may install handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while the block runs; the first that arrived meanwhile is raised
    again when the block ends, so the handler that was in place (KeyboardInterrupt, or whatever the
    caller installed) acts on it then. Main thread only; elsewhere a no-op.

    The Python-level handlers are swapped rather than the thread's signal mask blocked: a process-wide
    signal blocked in the main thread is delivered to another thread (the recorder's, the CAN
    servers'), and Python still runs the handler in the main thread at its next instruction."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def note(signum: int, frame: object) -> None:
        pending.append(signum)

    previous = {sig: signal.signal(sig, note) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if pending:
            signal.raise_signal(pending[0])  # to this thread: its handler runs before this returns
