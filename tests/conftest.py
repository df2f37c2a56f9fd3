"""Shared fixtures. Tests use the real model, real loopback sockets and real clients."""

from __future__ import annotations

import pytest

from atdm_sitl.vehicle.config import VehicleConfig
from atdm_sitl.vehicle.loader import load_vehicle


@pytest.fixture(scope="session")
def vehicle() -> VehicleConfig:
    return load_vehicle()


def pytest_configure(config: pytest.Config) -> None:
    # The CAN fixtures are a plugin installed with the package (the pytest11 entry point); an
    # environment whose installed metadata predates it, or that turns plugin autoload off, gets it here.
    if not config.pluginmanager.has_plugin("atdm_sitl"):
        from atdm_sitl.can import pytest_plugin

        config.pluginmanager.register(pytest_plugin, "atdm_sitl")
