"""A lease of instance numbers, so concurrent cases and concurrent campaigns on one host never collide.

Instance N of a session uses TCP 4560+N (the HIL link), UDP 14540+N (MAVSDK's API link) and UDP
14550+N (the ground link). Those ranges overlap: 14540+N is 14550+(N-10), so instance 12's API port
is instance 2's ground port. What is leased is therefore the *port*, not the instance number: one
lock file per port under a per-user runtime directory, held with ``fcntl.flock`` (the kernel drops
it when the holder dies, so a crashed campaign leaves nothing stale), all of an instance's ports or
none of them. A port whose lock is free may still be bound by a process that does not lease (a
session started by hand): each port is also bound once, on 127.0.0.1, before the lease is granted.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

from atdm_sitl.errors import DeadlineError

HIL_TCP_BASE = 4560
API_UDP_BASE = 14540
GROUND_UDP_BASE = 14550
#: Instance numbers a campaign leases from unless told otherwise (HoverOptions allows 0..99; 0..19 are
#: left to sessions started by hand, which use low numbers and do not lease).
DEFAULT_INSTANCES = range(20, 100)


def instance_ports(instance: int) -> tuple[tuple[str, int], ...]:
    """The (protocol, port) pairs instance N uses."""
    return (("tcp", HIL_TCP_BASE + instance), ("udp", API_UDP_BASE + instance), ("udp", GROUND_UDP_BASE + instance))


def runtime_dir() -> Path:
    """Per-user directory of the lock files: $XDG_RUNTIME_DIR/atdm-sitl/ports, else a per-uid
    directory under the system's temporary directory."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    root = Path(base) / "atdm-sitl" if base else Path(tempfile.gettempdir()) / f"atdm-sitl-{os.getuid()}"
    path = root / "ports"
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    return path


def _bindable(proto: str, port: int) -> bool:
    kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, kind) as s:
        if proto == "tcp":
            # The HIL server sets SO_REUSEADDR too: a connection of the last case in TIME_WAIT is no clash.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class InstanceLease:
    """Instance N's ports, held until :meth:`release` (or the end of a ``with`` block, or the process)."""

    def __init__(self, instance: int, fds: list[int]) -> None:
        self.instance = instance
        self._fds = fds

    @property
    def held(self) -> bool:
        return bool(self._fds)

    def release(self) -> None:
        for fd in self._fds:
            os.close(fd)  # closing the descriptor drops its flock
        self._fds = []

    def __enter__(self) -> InstanceLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"InstanceLease(instance={self.instance}, held={self.held})"


def _try_lock(directory: Path, port: int) -> int | None:
    fd = os.open(directory / f"{port}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return None
        raise
    return fd


def try_lease(instance: int, directory: Path | None = None) -> InstanceLease | None:
    """Instance N's ports if every one is free now (lock and bind), else None (nothing held)."""
    directory = directory or runtime_dir()
    fds: list[int] = []
    for proto, port in instance_ports(instance):
        fd = _try_lock(directory, port)
        if fd is None or not _bindable(proto, port):
            if fd is not None:
                os.close(fd)
            for held in fds:
                os.close(held)
            return None
        fds.append(fd)
    return InstanceLease(instance, fds)


def lease_instance(
    instances: Iterable[int] = DEFAULT_INSTANCES,
    *,
    deadline_s: float = 60.0,
    directory: Path | None = None,
    poll_s: float = 0.2,
) -> InstanceLease:
    """The first instance of ``instances`` whose ports are all free; waits for one up to ``deadline_s``
    wall seconds, then raises :class:`DeadlineError`."""
    candidates = list(instances)
    directory = directory or runtime_dir()
    end = time.monotonic() + deadline_s
    while True:
        for n in candidates:
            lease = try_lease(n, directory)
            if lease is not None:
                return lease
        if time.monotonic() >= end:
            raise DeadlineError(
                f"no free instance among {candidates[0]}..{candidates[-1]} within {deadline_s:g} s "
                f"(every one's ports are leased or bound; lock files in {directory})"
            )
        time.sleep(poll_s)
