"""Pacing arithmetic with an injected clock (no wall-time assertions)."""

from __future__ import annotations

import pytest

from atdm_sitl.sim.pacing import Pacer


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += s


def test_unpaced_never_sleeps():
    c = FakeClock()
    p = Pacer(None, clock=c.clock, sleep=c.sleep)
    for t in range(0, 1_000_000, 4000):
        p.wait(t)
    assert c.slept == []


@pytest.mark.parametrize("speed", [0.5, 1.0, 4.0])
def test_holds_sim_time_at_speed_times_wall_time(speed):
    c = FakeClock()
    p = Pacer(speed, clock=c.clock, sleep=c.sleep)
    p.reset(0)
    for t in range(4000, 2_000_001, 4000):
        c.now += 0.0001  # the simulation itself costs 0.1 ms a tick
        p.wait(t)
    assert c.now - 100.0 == pytest.approx(2.0 / speed, abs=1e-9)


def test_a_stall_re_anchors_instead_of_racing():
    c = FakeClock()
    p = Pacer(1.0, max_lag_s=0.5, clock=c.clock, sleep=c.sleep)
    p.reset(0)
    p.wait(4000)
    c.now += 3.0  # the peer stalled for 3 s of wall time
    p.wait(8000)  # far behind: re-anchor here
    c.slept.clear()
    p.wait(12000)
    assert c.slept == [pytest.approx(0.004)]  # paced again from the stall, not catching up 3 s


def test_speed_must_be_positive():
    with pytest.raises(ValueError):
        Pacer(0.0)
