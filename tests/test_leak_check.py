"""The leak check of tests/conftest.py, run on a small test file in a separate pytest process.

The inner run uses the real conftest (and so the real fixture); it runs in a subprocess so what its
tests leak dies with it instead of landing in this test's own check. One inner run holds every case
(a pytest start-up costs seconds here); its report lists the failing ones in file order.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

INNER = """
import atexit
import socket
import subprocess
import threading
import time

import pytest

stop = threading.Event()
kept = []


def spin():
    stop.wait(30)


def test_starts_a_thread():
    threading.Thread(target=spin, name="left-behind", daemon=True).start()


def test_opens_a_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    kept.append(s)


def test_spawns_sleep():
    p = subprocess.Popen(["sleep", "30"])
    atexit.register(p.kill)  # after the check has looked, so no stray sleep outlives the run


def test_never_waits_for_its_child():
    kept.append(subprocess.Popen(["true"]))


@pytest.mark.allow_leaks
def test_allow_leaks_without_a_reason():
    pass


def test_drops_a_socket_in_a_cycle():
    # the check collects garbage before it judges: not at the mercy of when a collection runs
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    cycle = [s]
    cycle.append(cycle)


def test_thread_still_returning():
    threading.Thread(target=time.sleep, args=(0.5,), name="finishing").start()


def test_child_reaped_by_another_thread():
    p = subprocess.Popen(["sleep", "0.5"])
    threading.Thread(target=p.wait, name="reaper").start()


def test_closes_what_it_opens():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
    p = subprocess.Popen(["true"])
    p.wait(10)
    t = threading.Thread(target=time.sleep, args=(0.01,))
    t.start()
    t.join(10)


@pytest.mark.allow_leaks("this inner test keeps a socket for the whole run")
def test_allowed():
    kept.append(socket.socket())


@pytest.fixture(scope="module")
def leaky_module_fixture():
    t = threading.Thread(target=spin, name="module-fixture-thread", daemon=True)
    t.start()
    return t  # no teardown: the thread outlives the module


def test_uses_a_leaky_module_fixture(leaky_module_fixture):
    assert leaky_module_fixture.is_alive()
"""


@pytest.fixture(scope="module")
def inner_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, pytest.LineMatcher]:
    """The inner file run once through the real conftest (the module's tests only read its report)."""
    with pytest.MonkeyPatch.context() as mp:
        d = tmp_path_factory.mktemp("inner")
        (d / "conftest.py").write_text((REPO / "tests" / "conftest.py").read_text())
        (d / "pyproject.toml").write_text(
            textwrap.dedent(
                """
                [tool.pytest.ini_options]
                addopts = "--strict-markers -p no:cacheprovider"
                markers = ["allow_leaks(reason): may leave resources behind"]
                """
            )
        )
        (d / "test_inner.py").write_text(INNER)
        mp.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rA", "test_inner.py"],
            cwd=d,
            capture_output=True,
            text=True,
            timeout=300,
        )
    return proc, pytest.LineMatcher(proc.stdout.splitlines())


def test_reports_each_kind_of_leak_with_what_it_was(inner_run) -> None:
    proc, out = inner_run
    out.fnmatch_lines(
        [
            "*ERROR at teardown of test_starts_a_thread*",
            "*threads:*",
            "*'left-behind' (test_inner.spin, daemon)*",
            "*ERROR at teardown of test_opens_a_socket*",
            "*file descriptors:*",
            "*fd * -> socket:[[]*[]]*",
            "*ERROR at teardown of test_spawns_sleep*",
            "*child processes:*",
            "*pid *: sleep 30 *",
            "*ERROR at teardown of test_never_waits_for_its_child*",
            "*child processes:*",
            "*pid *: true [[]zombie: exited, never waited for[]]*",
            "*ERROR at setup of test_allow_leaks_without_a_reason*",
            "*allow_leaks*needs its reason*",
        ]
    )
    # The module's own report: only its fixture's thread, not what its tests were blamed for (or allowed).
    out.fnmatch_lines(
        [
            "*ERROR at teardown of test_uses_a_leaky_module_fixture*",
            "test_inner.py (its module-scoped fixtures) left these behind:",
            "  threads:",
            "    'module-fixture-thread' (test_inner.spin, daemon)",
            "=*PASSES*",
        ],
        consecutive=True,
    )
    assert proc.returncode != 0, proc.stdout


def test_lets_through_what_is_gone_in_the_grace_period_or_allowed(inner_run) -> None:
    proc, out = inner_run
    for name in (
        "test_drops_a_socket_in_a_cycle",
        "test_thread_still_returning",
        "test_child_reaped_by_another_thread",
        "test_closes_what_it_opens",
        "test_allowed",
        "test_uses_a_leaky_module_fixture",
    ):
        out.fnmatch_lines([f"PASSED test_inner.py::{name}"])
        if name != "test_uses_a_leaky_module_fixture":  # the module's report comes at its teardown
            assert f"of {name} " not in proc.stdout, proc.stdout
    # the four leaks (passed, then an error at teardown), the reasonless marker and the module's leak
    out.fnmatch_lines(["*10 passed, 6 errors*"])
