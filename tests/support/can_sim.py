"""The CAN rig served on 127.0.0.1 and on ptys, stepped in real time in its own (simulation) thread,
for the tests that talk to it through real clients (python-can socketcand, dynamixel-sdk): the
plugin's :class:`~atdm_sitl.can.harness.RigBench` (what the ``atdm_rig`` fixture yields) as a
context manager, for fixtures of their own."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from atdm_sitl.can.harness import RigBench


@contextmanager
def running_can_simulator(vehicle, seed: int = 0) -> Iterator[RigBench]:
    with RigBench(vehicle, seed=seed, clock="realtime") as bench:
        yield bench
    assert not bench.clock.running
