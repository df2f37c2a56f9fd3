"""Test helper (not collected): a session observer made of plain functions, for tests whose state
lives in closures. A hook left None is skipped by the session, as if the observer had none."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Hooks:
    """``on_tick(plant)`` after every sensor tick, ``should_stop()`` every tick, ``on_start(session)``
    once before the flight stack starts (:class:`atdm_sitl.sim.session.SessionObserver`)."""

    on_tick: Callable[[object], None] | None = None
    should_stop: Callable[[], bool] | None = None
    on_start: Callable[[object], None] | None = None
