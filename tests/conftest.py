"""Shared fixtures. Tests use the real model, real loopback sockets and real clients."""

from __future__ import annotations

import pytest

from atdm_sitl.vehicle.config import VehicleConfig
from atdm_sitl.vehicle.loader import load_vehicle
from tests.support import leaks

leaks.load_process_wide_libraries()


@pytest.fixture(scope="session")
def vehicle() -> VehicleConfig:
    return load_vehicle()


@pytest.fixture(scope="module", autouse=True)
def no_module_leaks(request: pytest.FixtureRequest):
    """Fails a module whose tests and module-scoped fixtures, together, leave something behind.

    Autouse, so pytest sets it up before the module's other module-scoped fixtures and tears it
    down after them; what a single test was already blamed for is not counted again.
    """
    baseline = leaks.snapshot()
    yield baseline
    left, _ = leaks.wait_for_leaks(baseline)
    if left:
        pytest.fail(leaks.describe(left, f"{request.node.name} (its module-scoped fixtures)"), pytrace=False)


@pytest.fixture(autouse=True)
def no_leaks(request: pytest.FixtureRequest, no_module_leaks: leaks.Snapshot):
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
        leaks.adopt(no_module_leaks, before, leaks.snapshot())
        return
    left, after = leaks.wait_for_leaks(before)
    if left:
        leaks.adopt(no_module_leaks, before, after)
        pytest.fail(leaks.describe(left), pytrace=False)


def pytest_configure(config: pytest.Config) -> None:
    # The CAN fixtures are a plugin installed with the package (the pytest11 entry point); an
    # environment whose installed metadata predates it, or that turns plugin autoload off, gets it here.
    if not config.pluginmanager.has_plugin("atdm_sitl"):
        from atdm_sitl.can import pytest_plugin

        config.pluginmanager.register(pytest_plugin, "atdm_sitl")
