"""pytest fixtures for host code that drives the arm's actuators: your INNFOS or Dynamixel driver
against the simulated rig, through python-can and ``dynamixel_sdk`` exactly as on hardware.

Installed with the package (the ``pytest11`` entry point ``atdm_sitl``); nothing is imported until a
test asks for a fixture, so pytest runs that do not use it are unaffected. The guide with a worked
example is docs/testing-your-driver.md. Fixtures (function scope, each torn down with everything it
started: threads joined, sockets and ptys closed):

``atdm_rig``
    :class:`atdm_sitl.can.harness.RigBench`: the vehicle's actuator rig with a socketcand server on
    127.0.0.1 (``can.Bus(**atdm_rig.socketcand_config("can0"))``), a pty per TTL bus, in-process
    ``atdm_sim`` handles (``atdm_rig.sim_bus("can0")``, paused clock only), the device models
    (``atdm_rig.devices["elbow"]``), ``atdm_rig.endpoints()`` (what ``buses.json`` holds).
``rig_clock``
    :class:`atdm_sitl.can.harness.RigClock`: ``advance(seconds)``, ``pause()``, ``resume(speed)``, ``now_s``.
``atdm_frames``
    :class:`atdm_sitl.can.frame_log.FrameLog`: every CAN frame and TTL packet since the rig started.
``atdm_faults``
    :class:`atdm_sitl.can.rig_faults.RigFaults`: bus-off, dropped / corrupted / delayed frames,
    alarms, over-temperature, supply voltage, a cut cable, an unplugged drive.
``atdm_dynamixel_pty``
    :class:`DynamixelPty`: the TTL bus's pty path, baud rate and servo IDs, for ``dynamixel_sdk``.
``atdm_vehicle``
    The vehicle configuration the rig is built from (session scope; override it in your
    conftest.py to test another vehicle file).

The marker ``@pytest.mark.atdm_rig(seed=0, clock="realtime", speed=1.0, physics_dt_s=1e-3)``
configures the rig of one test: ``clock="manual"`` starts it paused.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

_MARKER = "atdm_rig"
_OPTIONS = ("seed", "clock", "speed", "physics_dt_s")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "atdm_rig(seed=0, clock='realtime', speed=1.0, physics_dt_s=1e-3): the atdm_rig fixture's rig "
        "for this test (clock='manual': paused, advanced by rig_clock.advance)",
    )


@dataclass(frozen=True)
class DynamixelPty:
    """A TTL bus on a pseudo-terminal: ``dynamixel_sdk.PortHandler(path)`` opens it like a U2D2."""

    path: str
    channel: str
    baud_bit_s: int
    ids: tuple[int, ...]


@pytest.fixture(scope="session")
def atdm_vehicle():
    from atdm_sitl.vehicle.loader import load_vehicle

    return load_vehicle()


@pytest.fixture
def atdm_rig(request: pytest.FixtureRequest, atdm_vehicle):
    from atdm_sitl.can.harness import RigBench

    options: dict = {}
    marker = request.node.get_closest_marker(_MARKER)
    if marker is not None:
        if marker.args:
            raise pytest.UsageError(f"{request.node.nodeid}: @pytest.mark.{_MARKER} takes keyword arguments only")
        unknown = set(marker.kwargs) - set(_OPTIONS)
        if unknown:
            raise pytest.UsageError(
                f"{request.node.nodeid}: @pytest.mark.{_MARKER}: unknown option(s) {', '.join(sorted(unknown))} "
                f"(options: {', '.join(_OPTIONS)})"
            )
        options = dict(marker.kwargs)
    bench = RigBench(atdm_vehicle, **options)
    try:
        yield bench
    finally:
        bench.close()


@pytest.fixture
def rig_clock(atdm_rig):
    return atdm_rig.clock


@pytest.fixture
def atdm_frames(atdm_rig):
    return atdm_rig.frames


@pytest.fixture
def atdm_faults(atdm_rig):
    return atdm_rig.faults


@pytest.fixture
def atdm_dynamixel_pty(atdm_rig) -> DynamixelPty:
    """The first TTL bus (``ttl0`` in the default vehicle file). The pty is served by the simulation
    thread, so the SDK gets its status packets while the clock runs (the default)."""
    rig = atdm_rig.rig
    if not atdm_rig.ptys:
        raise pytest.UsageError("the vehicle file has no TTL bus")
    channel = sorted(atdm_rig.ptys)[0]
    ttl = rig.ttl[channel]
    return DynamixelPty(atdm_rig.pty_path(channel), channel, ttl.baud_bit_s, tuple(s.device_id for s in ttl.servos))
