"""What a test leaves behind: threads, file descriptors (sockets among them) and child processes.

``snapshot()`` records what this process has open; ``wait_for_leaks(before)`` compares a later state
against it, giving what is exiting a short grace period, and ``describe(leaks)`` says what is left
in words a failing test can show. The autouse fixtures in tests/conftest.py wire these around
every test, after the test's session- and module-scoped fixtures are set up (pytest sets up the
wider scopes first) and after its function-scoped fixtures are torn down (they were set up after
it), and around every module, before its module-scoped fixtures are set up and after they are torn
down (autouse fixtures come first within a scope).

Some resources belong to the process, not to a test: a library makes them once and keeps them.
What is made on loading is made before the first test (``load_process_wide_libraries``); the
threads made later are named exactly in ``PROCESS_WIDE_THREADS``, each with how many may be alive
(a second copy of a singleton is a leak), and matplotlib's cached font files are recognised by
their directory.
"""

from __future__ import annotations

import gc
import importlib.util
import os
import re
import threading
import time
from dataclasses import dataclass, field

import psutil

#: How long what a test stopped may take to finish going away (a thread returning from its last
#: timed wait, a child being reaped) before it counts as leaked.
GRACE_S = 3.0
_POLL_S = 0.05


def load_process_wide_libraries() -> None:
    """Starts, before any test, what a library starts once per process and keeps until it exits.

    numpy's and scipy's bundled OpenBLAS each start their workers (unnamed native threads, one per
    core but one) when the library loads; rerun starts its tokio runtime and jemalloc's background
    thread on import; multiprocessing starts its resource tracker (a child, and the pipe to it) for
    the first semaphore a spawned child shares (the bench's echo peer). Whichever test happened to
    do it first would otherwise be blamed for them, and their counts follow the machine.
    """
    from multiprocessing import resource_tracker

    import numpy  # noqa: F401
    import rerun  # noqa: F401
    import scipy.linalg  # noqa: F401

    resource_tracker.ensure_running()


@dataclass(frozen=True)
class ProcessWideThread:
    """A thread a library starts and keeps for the life of the process, recognised by its exact name."""

    name: re.Pattern[str]
    #: How many may be alive at once; None: as many as the library makes (a leak of its own, documented).
    max_alive: int | None
    why: str


#: Threads (Python or native, by name) that outlive every test by design.
PROCESS_WIDE_THREADS: tuple[ProcessWideThread, ...] = tuple(
    ProcessWideThread(re.compile(re.escape(name)), None, why)
    for name, why in (
        # rerun never frees the stream a blueprint is built in (rerun.blueprint.api's
        # create_in_memory_blueprint, run by every set_sinks(default_blueprint=...)): its chunk
        # batcher and its sender thread stay for the process (rerun-io/rerun#2116, "Dropped unused
        # python recordings"). A recorder's own stream is released on close; test_recording checks it.
        ("ChunkBatcher::c", "rerun blueprint stream"),
        ("RecordingStream", "rerun blueprint stream"),
    )
)


def _process_wide_fd(target: str) -> bool:
    """matplotlib keeps each font file it has rendered with open in its FT2Font cache
    (font_manager._get_font, an lru_cache) for the life of the process."""
    return target.startswith(_MPL_FONTS)


def _matplotlib_fonts_dir() -> str:
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        return "\0"  # no matplotlib: no path starts with this
    return os.path.join(os.path.realpath(spec.submodule_search_locations[0]), "mpl-data", "fonts", "")


_MPL_FONTS = _matplotlib_fonts_dir()


@dataclass(frozen=True)
class Snapshot:
    #: Python threads: ident -> (name, "'name' (target)").
    threads: dict[int, tuple[str, str]]
    #: Threads the interpreter does not know (started by C/C++ libraries): tid -> comm.
    native_threads: dict[int, str]
    #: Open descriptors: fd -> what it refers to ("socket:[1234]", "/tmp/x", "pipe:[5]", ...).
    fds: dict[int, str]
    #: Child processes (any depth): (pid, create_time) -> "cmdline [status]".
    children: dict[tuple[int, float], str]


@dataclass
class Leaks:
    threads: list[str] = field(default_factory=list)
    native_threads: list[str] = field(default_factory=list)
    fds: list[str] = field(default_factory=list)
    children: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.threads or self.native_threads or self.fds or self.children)


def _target_name(t: threading.Thread) -> str:
    target = getattr(t, "_target", None)
    if target is None:
        # A Thread subclass overriding run(): name the class, which is where the code lives.
        return f"{type(t).__module__}.{type(t).__qualname__}.run"
    return f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', repr(target))}"


def _python_threads() -> tuple[dict[int, tuple[str, str]], set[int]]:
    threads, native_ids = {}, set()
    for t in threading.enumerate():
        if t is threading.main_thread() or t.ident is None:
            continue
        threads[t.ident] = (t.name, f"{t.name!r} ({_target_name(t)}{', daemon' if t.daemon else ''})")
        if t.native_id is not None:
            native_ids.add(t.native_id)
    return threads, native_ids


def _native_threads(python_ids: set[int]) -> dict[int, str]:
    out = {}
    main = os.getpid()
    for entry in os.listdir("/proc/self/task"):
        tid = int(entry)
        if tid == main or tid in python_ids:
            continue
        try:
            with open(f"/proc/self/task/{entry}/comm") as f:
                out[tid] = f.read().strip()
        except OSError:  # exited between the listing and the read
            continue
    return out


def _fds() -> dict[int, str]:
    out = {}
    for entry in os.listdir("/proc/self/fd"):
        try:
            out[int(entry)] = os.readlink(f"/proc/self/fd/{entry}")
        except OSError:  # the directory listing's own descriptor, already closed
            continue
    return out


def _child_pids(pid: int) -> list[int]:
    """Children of ``pid`` at any depth, from each thread's /proc children list (psutil's
    children() reads every process on the machine instead, tens of ms on a busy one)."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{parent}/task")
        except OSError:  # exited meanwhile
            continue
        for task in tasks:
            try:
                with open(f"/proc/{parent}/task/{task}/children") as f:
                    kids = [int(p) for p in f.read().split()]
            except OSError:
                continue
            found.extend(kids)
            todo.extend(kids)
    return found


def _children() -> dict[tuple[int, float], str]:
    out = {}
    for pid in _child_pids(os.getpid()):
        try:
            child = psutil.Process(pid)
            with child.oneshot():
                key = (child.pid, child.create_time())
                try:
                    out[key] = f"pid {child.pid}: {' '.join(child.cmdline()) or child.name()} [{child.status()}]"
                except psutil.ZombieProcess:  # exited, never waited for (a subclass of NoSuchProcess)
                    out[key] = f"pid {child.pid}: {child.name()} [zombie: exited, never waited for]"
        except psutil.NoSuchProcess:  # gone between the listing and the look
            continue
    return out


def snapshot() -> Snapshot:
    threads, native_ids = _python_threads()
    return Snapshot(threads, _native_threads(native_ids), _fds(), _children())


def _process_wide(names: list[str]) -> set[int]:
    """Indices into ``names`` (all threads alive now) that the allowance in PROCESS_WIDE_THREADS covers."""
    covered: set[int] = set()
    for allowed in PROCESS_WIDE_THREADS:
        matching = [i for i, n in enumerate(names) if allowed.name.fullmatch(n)]
        if allowed.max_alive is None or len(matching) <= allowed.max_alive:
            covered.update(matching)
    return covered


def leaks_since(before: Snapshot, after: Snapshot) -> Leaks:
    new_threads = {k: v for k, v in after.threads.items() if before.threads.get(k) != v}
    new_native = {k: v for k, v in after.native_threads.items() if before.native_threads.get(k) != v}
    # Allowances count every thread alive now, not just the new ones: a singleton's second copy leaks.
    py_names = [name for name, _ in after.threads.values()]
    all_names = py_names + list(after.native_threads.values())
    covered = _process_wide(all_names)
    allowed_py = {k for i, k in enumerate(after.threads) if i in covered}
    allowed_native = {k for i, k in enumerate(after.native_threads) if i + len(py_names) in covered}
    return Leaks(
        threads=[v[1] for k, v in new_threads.items() if k not in allowed_py],
        native_threads=[f"tid {k}: {v!r}" for k, v in new_native.items() if k not in allowed_native],
        fds=[
            f"fd {k} -> {v}" for k, v in sorted(after.fds.items()) if before.fds.get(k) != v and not _process_wide_fd(v)
        ],
        children=[v for k, v in after.children.items() if k not in before.children],
    )


def adopt(baseline: Snapshot, before: Snapshot, after: Snapshot) -> None:
    """Adds to ``baseline`` what is in ``after`` but not in ``before``: what one test was already
    blamed for (or allowed to keep) is not reported again by a wider check that spans it."""
    for name in ("threads", "native_threads", "fds", "children"):
        old, new, into = getattr(before, name), getattr(after, name), getattr(baseline, name)
        into.update({k: v for k, v in new.items() if old.get(k) != v})


def wait_for_leaks(before: Snapshot, grace_s: float = GRACE_S) -> tuple[Leaks, Snapshot]:
    """What is still open ``grace_s`` after the call that was not open at ``before`` (empty if
    nothing is), and the state it was judged on.

    If something is left, the garbage collector runs once before the wait, so what only a reference
    cycle still holds (an exception's traceback keeping a socket alive) is judged the same way
    whether or not an automatic collection happened to run first.
    """
    now = snapshot()
    leaks = leaks_since(before, now)
    if not leaks:
        return leaks, now
    gc.collect()
    deadline = time.monotonic() + grace_s
    while True:
        now = snapshot()
        leaks = leaks_since(before, now)
        if not leaks or time.monotonic() >= deadline:
            return leaks, now
        time.sleep(_POLL_S)


def describe(leaks: Leaks, who: str = "the test") -> str:
    parts = []
    for title, items in (
        ("threads", leaks.threads),
        ("native threads", leaks.native_threads),
        ("file descriptors", leaks.fds),
        ("child processes", leaks.children),
    ):
        if items:
            parts.append(f"{title}:\n" + "\n".join(f"    {i}" for i in items))
    return f"{who} left these behind:\n  " + "\n  ".join(parts)
