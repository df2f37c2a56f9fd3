"""Progress on the user's terminal: a bar for a study, a status line for a long step, and a status
line while numba compiles the kernels on their first run.

All of it goes to stderr and only when stderr is a terminal: piped (a log file, CI, a script that
reads ``--json``) a command's output is exactly its results, with nothing to filter out.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any


def interactive() -> bool:
    """Whether progress is shown: stderr is a terminal."""
    return sys.stderr.isatty()


@contextlib.contextmanager
def progress_bar(title: str) -> Iterator[Callable[..., None] | None]:
    """A bar for a study that reports ``(what it does now, fraction done 0..1)``: yields that
    callback (the fraction may be left out: the text alone changes), or None when not on a terminal
    (the study then reports nothing)."""
    if not interactive():
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn(title),
        BarColumn(),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(title, total=1.0, info="")

        def update(label: str, fraction: float | None = None) -> None:
            """The study's report; without a fraction (a compile's notice) the bar stays where it is."""
            if fraction is None:
                bar.update(task, info=label)
            else:
                bar.update(task, completed=fraction, info=label)

        yield update


@contextlib.contextmanager
def status_line(text: str) -> Iterator[Callable[[str], None]]:
    """A spinner with ``text`` while the block runs; yields a function that changes the text (a no-op
    when not on a terminal)."""
    if not interactive():
        yield lambda text: None
        return
    from rich.console import Console

    with Console(stderr=True).status(text) as status:
        yield status.update


#: What the compile status says.
COMPILING = "numba: compiling {name} (first run only, then cached) ..."


class _CompileStatus:
    """A numba event listener: a status line from the first compile of a kernel (a cache miss, the
    first run after an install or a change: tens of seconds) until the outermost compile ends.
    Loads from numba's cache raise no compile event, so a warm start shows nothing. ``show`` puts
    the text on a status line or bar the command already has (two live displays would fight over
    the terminal); without one, this listener shows its own spinner."""

    def __init__(self, show: Callable[[str], None] | None) -> None:
        self._show = show
        self._depth = 0
        self._status: Any = None  # a rich Status while a compile is shown

    def on_start(self, event) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        if self._depth == 0:
            dispatcher = (event.data or {}).get("dispatcher")
            text = COMPILING.format(name=getattr(getattr(dispatcher, "py_func", None), "__name__", "plant"))
            if self._show is not None:
                self._show(text)
            else:
                from rich.console import Console

                self._status = Console(stderr=True).status(text)
                self._status.start()
        self._depth += 1

    def on_end(self, event) -> None:
        if threading.current_thread() is not threading.main_thread() or self._depth == 0:
            return
        self._depth -= 1
        if self._depth == 0:
            self.close()

    def close(self) -> None:
        if self._status is not None:
            self._status.stop()
            self._status = None
        self._depth = 0


@contextlib.contextmanager
def compile_status(show: Callable[[str], None] | None = None) -> Iterator[None]:
    """A status line while numba compiles a kernel in the block (:class:`_CompileStatus`), on a
    terminal and with numba installed; ``show`` is the command's own status line, if it has one."""
    if not interactive():
        yield
        return
    from atdm_sitl.jit import HAVE_NUMBA, numba_event

    if not HAVE_NUMBA:
        yield
        return

    class Listener(_CompileStatus, numba_event.Listener):
        pass

    listener = Listener(show)
    numba_event.register("numba:compile", listener)
    try:
        yield
    finally:
        numba_event.unregister("numba:compile", listener)
        listener.close()
