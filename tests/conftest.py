"""Shared fixtures. Tests use the real model, real loopback sockets and real clients."""

from __future__ import annotations

import pytest

from atdm_sitl.vehicle.config import VehicleConfig
from atdm_sitl.vehicle.loader import load_vehicle


@pytest.fixture(scope="session")
def vehicle() -> VehicleConfig:
    return load_vehicle()
