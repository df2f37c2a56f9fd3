"""Co-locating the lockstep ends on one core (atdm_sitl.sim.affinity): policy, per-thread pinning and
what a real session pins (the simulation thread and the embedded autopilot's HIL thread, nothing else)."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from atdm_sitl.errors import UsageError
from atdm_sitl.sim import affinity

pytestmark = pytest.mark.skipif(not affinity.supported() or len(os.sched_getaffinity(0)) < 2,
                                reason="needs sched_setaffinity and at least 2 usable CPUs")


def test_policy_auto_co_locates_only_our_own_flight_stacks_on_a_machine_with_room():
    allowed = sorted(os.sched_getaffinity(0))
    quiet, busy = 0.2, len(allowed) + 3.0
    assert affinity.resolve_lockstep_cpu("auto", "embedded", load_1min=quiet) == allowed[-1]
    assert affinity.resolve_lockstep_cpu("auto", "echo", load_1min=quiet) == allowed[-1]
    assert affinity.resolve_lockstep_cpu("auto", "px4", load_1min=quiet) is None
    assert affinity.resolve_lockstep_cpu("auto", "external", load_1min=quiet) is None
    assert affinity.resolve_lockstep_cpu("auto", "embedded", load_1min=busy) is None  # oversubscribed
    assert affinity.resolve_lockstep_cpu("none", "embedded", load_1min=quiet) is None
    assert affinity.resolve_lockstep_cpu(allowed[0], "px4", load_1min=busy) == allowed[0]  # explicit: always
    with pytest.raises(UsageError, match="may only use CPUs"):
        affinity.resolve_lockstep_cpu(max(allowed) + 1, "embedded")


@pytest.mark.parametrize("text, want", [("auto", "auto"), (" NONE ", "none"), ("1", 1)])
def test_parse_lockstep_cpu(text, want):
    assert affinity.parse_lockstep_cpu(text) == want


@pytest.mark.parametrize("text", ["", "fast", "-1", "1.5"])
def test_parse_lockstep_cpu_refuses_bad_input(text):
    with pytest.raises(UsageError):
        affinity.parse_lockstep_cpu(text)


def test_thread_pin_confines_the_calling_thread_only_and_restores():
    full = affinity.thread_cpus()
    cpu = max(full)
    seen: dict[str, frozenset[int]] = {}
    release = threading.Event()

    def helper(name: str) -> None:
        seen[name] = affinity.thread_cpus()
        release.wait(5.0)
        seen[name + "_later"] = affinity.thread_cpus()

    before = threading.Thread(target=helper, args=("before",))
    before.start()
    with affinity.ThreadPin(cpu):
        assert affinity.thread_cpus() == {cpu}
        inside = threading.Thread(target=helper, args=("inside",))
        inside.start()
        release.set()
        inside.join(5.0)
    before.join(5.0)
    assert affinity.thread_cpus() == full  # restored
    assert seen["before"] == seen["before_later"] == full  # a helper started earlier is untouched
    assert seen["inside"] == {cpu}  # threads started by a pinned thread inherit its mask (why we pin late)


def test_session_pins_the_simulation_thread_and_the_autopilots_hil_thread_only(tmp_path: Path, vehicle):
    """A real session with the embedded autopilot: during the loop the simulation thread and the
    autopilot's main (HIL) thread share one core; the autopilot's other threads (ground link) and the
    caller's thread after the session keep every core."""
    from atdm_sitl.sim.runner import RunOptions, run_session

    full = affinity.thread_cpus()
    cpu = max(full)
    observed: list[tuple] = []
    state = {}

    def on_start(plant) -> None:
        state["ticks"] = 0

    def on_tick(plant) -> None:
        state["ticks"] += 1
        if state["ticks"] == 400:  # connected and in lockstep by now
            logs = [p for p in (tmp_path / "run").glob("run.log")]
            pid = _autopilot_pid(logs[0])
            tids = affinity.thread_ids(pid)
            observed.append((affinity.thread_cpus(), pid,
                             {tid: affinity.thread_cpus(tid) for tid in tids}))

    # An explicit core: "auto" would not pin on a loaded machine (the CI host may be one).
    summary = run_session(RunOptions(autopilot="embedded", out_dir=tmp_path / "run", instance=47, duration_s=3.0,
                                     lockstep_cpu=cpu), vehicle, on_start=on_start, on_tick=on_tick)
    assert summary.ended_by == "duration" and summary.lockstep_ticks > 100
    assert observed, "the session never reached 400 ticks"
    sim_thread, pid, threads = observed[0]
    assert sim_thread == {cpu}
    assert threads[pid] == {cpu}  # the autopilot's HIL loop (its main thread)
    others = [mask for tid, mask in threads.items() if tid != pid]
    assert others and all(mask == full for mask in others)  # ground link etc. untouched
    assert affinity.thread_cpus() == full  # the caller's thread is restored after the session
    assert "lockstep cpu" in (tmp_path / "run" / "run.log").read_text()


def _autopilot_pid(run_log: Path) -> int:
    import re

    m = re.search(r"pid (\d+)\) share it", run_log.read_text())
    assert m, run_log.read_text()[-2000:]
    return int(m.group(1))
