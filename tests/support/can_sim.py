"""The CAN rig served on 127.0.0.1 and on ptys, stepped in real time in its own (simulation) thread,
for the tests that talk to it through real clients (python-can socketcand, dynamixel-sdk)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from atdm_sitl.can.serve import CanSimulator


@contextmanager
def running_can_simulator(vehicle, seed: int = 0) -> Iterator[CanSimulator]:
    sim = CanSimulator(vehicle, port=0, seed=seed)
    t = threading.Thread(target=sim.run, name="sim", daemon=True)
    t.start()
    try:
        yield sim
    finally:
        sim.stop()
        t.join(timeout=5)
        sim.close()
    assert not t.is_alive()
