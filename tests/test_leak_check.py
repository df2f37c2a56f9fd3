"""The leak check of tests/conftest.py, run on small test files in a separate pytest process.

The inner run uses the real conftest (and so the real fixture); it runs in a subprocess so what its
tests leak dies with it instead of landing in this test's own check.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def inner(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> pytest.Pytester:
    pytester.makeconftest((REPO / "tests" / "conftest.py").read_text())
    pytester.makepyprojecttoml(
        textwrap.dedent(
            """
            [tool.pytest.ini_options]
            addopts = "--strict-markers -p no:cacheprovider"
            markers = ["allow_leaks(reason): may leave resources behind"]
            """
        )
    )
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    return pytester


def run(inner: pytest.Pytester, source: str) -> pytest.RunResult:
    inner.makepyfile(test_inner=textwrap.dedent(source))
    return inner.runpytest_subprocess("-q", timeout=120)


def test_reports_a_thread_left_running(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import threading

        stop = threading.Event()

        def spin():
            stop.wait(30)

        def test_starts_a_thread():
            threading.Thread(target=spin, name="left-behind", daemon=True).start()
        """,
    )
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*threads:*", "*'left-behind' (test_inner.spin, daemon)*"])


def test_reports_a_socket_left_open(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import socket

        kept = []

        def test_opens_a_socket():
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            kept.append(s)
        """,
    )
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*file descriptors:*", "*fd * -> socket:[[]*[]]*"])


def test_collects_garbage_before_judging(inner: pytest.Pytester) -> None:
    """The garbage collector closes it before the check looks: the check must not depend on when it runs."""
    result = run(
        inner,
        """
        import socket

        def test_drops_a_socket_in_a_cycle():
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            cycle = [s]
            cycle.append(cycle)
        """,
    )
    result.assert_outcomes(passed=1)


def test_reports_a_child_process_not_reaped(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import atexit
        import subprocess

        def test_spawns_sleep():
            p = subprocess.Popen(["sleep", "30"])
            atexit.register(p.kill)  # after the check has looked, so no stray sleep outlives the run
        """,
    )
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*child processes:*", "*pid *: sleep 30 *"])


def test_grace_period_lets_a_stopping_thread_finish(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import threading
        import time

        def test_thread_still_returning():
            threading.Thread(target=time.sleep, args=(0.5,), name="finishing").start()

        def test_child_reaped_by_another_thread():
            import subprocess
            p = subprocess.Popen(["sleep", "0.5"])
            threading.Thread(target=p.wait, name="reaper").start()
        """,
    )
    result.assert_outcomes(passed=2)


def test_reports_a_child_that_exited_but_was_never_waited_for(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import subprocess

        kept = []

        def test_never_waits():
            kept.append(subprocess.Popen(["true"]))
        """,
    )
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*child processes:*", "*pid *zombie*"])


def test_clean_test_and_allow_leaks_pass(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import socket
        import threading
        import pytest

        kept = []

        def test_closes_what_it_opens():
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))

        @pytest.mark.allow_leaks("the inner test keeps a socket for the whole run")
        def test_allowed():
            kept.append(socket.socket())
        """,
    )
    result.assert_outcomes(passed=2)


def test_allow_leaks_needs_a_reason(inner: pytest.Pytester) -> None:
    result = run(
        inner,
        """
        import pytest

        @pytest.mark.allow_leaks
        def test_no_reason():
            pass
        """,
    )
    assert result.ret != 0
    result.stdout.fnmatch_lines(["*allow_leaks*needs its reason*"])
