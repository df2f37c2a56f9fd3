"""Shared fixtures. Tests use the real model, real loopback sockets and real clients."""

from __future__ import annotations

import pytest

from atdm_sitl.vehicle.config import VehicleConfig, load_vehicle
from tests.support import leaks

leaks.load_process_wide_libraries()


@pytest.fixture(scope="session")
def vehicle() -> VehicleConfig:
    return load_vehicle()


@pytest.fixture(autouse=True)
def no_leaks(request: pytest.FixtureRequest):
    """Fails a test that leaves a thread, a file descriptor or a child process behind.

    Function-scoped and autouse, so pytest sets it up after the session- and module-scoped
    fixtures this test uses (their resources are in the snapshot) and tears it down after the
    test's own function-scoped fixtures (their teardown has run when it looks).
    """
    marker = request.node.get_closest_marker("allow_leaks")
    if marker is not None and not (marker.args and isinstance(marker.args[0], str) and marker.args[0].strip()):
        raise pytest.UsageError(f'{request.node.nodeid}: @pytest.mark.allow_leaks("why") needs its reason')
    before = leaks.snapshot()
    yield
    if marker is not None:
        return
    left = leaks.wait_for_leaks(before)
    if left:
        pytest.fail(leaks.describe(left), pytrace=False)
