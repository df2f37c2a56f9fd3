"""SIGTERM as a clean shutdown: the CLI's way to make ``kill PID`` end a run like Ctrl-C does.

Python turns SIGINT into KeyboardInterrupt, so ``with FlightRecorder(...)`` (or ``try/finally``)
finalises the recording on Ctrl-C. SIGTERM's default action kills the process without unwinding, which
would leave the last batches unwritten and the .rrd without its footer. Inside
:func:`sigterm_as_interrupt` a SIGTERM raises KeyboardInterrupt in the main thread instead; the
previous handler is restored on exit. The only state kept is what the :mod:`signal` module holds.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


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
    """Hold SIGINT and SIGTERM back while the block runs (a second Ctrl-C must not cut the file's
    finalisation short); a signal that arrived meanwhile is delivered when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
