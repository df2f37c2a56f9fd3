"""The actuator rig as a test bench for host code: its buses served, a clock, a frame log, faults.

:class:`RigBench` is what the pytest plugin (:mod:`atdm_sitl.can.pytest_plugin`) hands a test as
``atdm_rig``; it works as a context manager without pytest too. It holds

- the :class:`~atdm_sitl.can.rig.ActuatorRig` of the vehicle file on its stand-in load,
- a socketcand server on 127.0.0.1 (``can.Bus(**bench.socketcand_config("can0"))``) and a pty per
  TTL bus (for ``dynamixel_sdk``), both served from the simulation thread,
- :class:`RigClock`: real time (a simulation thread paces the rig) or paused (the test steps it with
  ``advance``; in-process ``atdm_sim`` handles from :meth:`RigBench.sim_bus` then step it in lockstep
  while they wait),
- :class:`~atdm_sitl.can.frame_log.FrameLog`: every frame on every bus,
- :class:`~atdm_sitl.can.rig_faults.RigFaults`: bus-off, dropped / corrupted / delayed frames,
  drive alarms, over-temperature, a cut cable, an unplugged drive.

Device state belongs to the simulation thread: while the clock runs, change it through
:meth:`RigClock.in_sim` (the faults do), never directly from the test.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from atdm_sitl.can.frame_log import FrameLog
from atdm_sitl.can.pty_bus import PtyBus
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.can.rig_faults import RigFaults
from atdm_sitl.can.serve import bus_endpoints
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.can.socketcand import SocketcandServer
from atdm_sitl.errors import DeadlineError, UsageError

#: How long stopping the simulation thread, or a call handed to it, may take (wall seconds).
JOIN_TIMEOUT_S = 5.0


class RigClock:
    """The rig's time: run in real time by a thread of its own, or paused and advanced by the test.

    ``advance(seconds)`` moves simulation time on by ``seconds`` either way: paused, it steps the rig
    in the calling thread (deterministic, as fast as the machine goes); running, it waits for the
    simulation thread to get there. ``speed`` scales real time (2.0: twice as fast)."""

    def __init__(self, rig: ActuatorRig, *, speed: float = 1.0, in_use: Callable[[], str | None] | None = None) -> None:
        """``in_use()``: why the rig may not run on its own now (None: it may)."""
        if speed <= 0:
            raise UsageError(f"clock speed must be > 0 (got {speed})")
        self.rig = rig
        self._in_use = in_use
        self.speed = speed
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._sim_ident: int | None = None

    @property
    def now_s(self) -> float:
        return self.rig.now_ns / 1e9

    @property
    def now_ns(self) -> int:
        return self.rig.now_ns

    @property
    def running(self) -> bool:
        return self._thread is not None

    def resume(self, speed: float | None = None) -> None:
        """Let the rig run in real time (x ``speed``) in a simulation thread."""
        if speed is not None:
            if speed <= 0:
                raise UsageError(f"clock speed must be > 0 (got {speed})")
            self.speed = speed
        if self._thread is not None:
            return
        why = self._in_use() if self._in_use is not None else None
        if why:
            raise UsageError(f"the clock cannot run in real time: {why}")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="atdm-rig-clock", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        """Stop the simulation thread (joined); time stands still until :meth:`advance`."""
        t = self._thread
        if t is None:
            return
        self._stop.set()
        t.join(JOIN_TIMEOUT_S)
        if t.is_alive():
            raise DeadlineError(f"the rig's simulation thread did not stop within {JOIN_TIMEOUT_S} s")
        self._thread = None
        self._raise_error()

    def advance(self, seconds: float) -> None:
        """Simulation time moves on by ``seconds`` (whole physics steps, at least one if > 0)."""
        if seconds < 0:
            raise UsageError(f"time runs forward (asked to advance {seconds} s)")
        target = self.rig.now_ns + round(seconds * 1e9)
        if self._thread is None:
            while self.rig.now_ns < target:
                self.rig.step()
            return
        deadline = time.monotonic() + seconds / self.speed * 10 + JOIN_TIMEOUT_S
        while self.rig.now_ns < target:
            self._raise_error()
            if self._thread is None or not self._thread.is_alive():
                raise UsageError("the clock was paused while advance() waited for it")
            if time.monotonic() > deadline:
                raise DeadlineError(f"the rig did not reach {target / 1e9:.3f} s (at {self.now_s:.3f} s)")
            time.sleep(min(0.002, seconds / self.speed))

    def in_sim(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn()`` where device and bus state may be changed: in the simulation thread at the
        start of its next step while the clock runs (waiting for it), or here while it is paused."""
        if self._thread is None or threading.get_ident() == self._sim_ident:
            return fn()
        done = threading.Event()
        box: dict[str, Any] = {}

        def call() -> None:
            try:
                box["value"] = fn()
            except BaseException as exc:
                box["error"] = exc
            finally:
                done.set()

        self.rig.call_soon(call)
        if not done.wait(JOIN_TIMEOUT_S):
            self._raise_error()
            raise DeadlineError(f"the simulation thread did not run a call within {JOIN_TIMEOUT_S} s")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def _run(self) -> None:
        self._sim_ident = threading.get_ident()
        dt_s = self.rig.dt_ns / 1e9
        t0, steps = time.monotonic(), 0
        try:
            while not self._stop.is_set():
                self.rig.step()
                steps += 1
                lag = t0 + steps * dt_s / self.speed - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -0.1:  # fell behind (a loaded machine): pace from here, do not sprint
                    t0, steps = time.monotonic(), 0
        except BaseException as exc:
            self._error = exc
        finally:
            self._sim_ident = None

    def _raise_error(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc


class RigBench:
    """See the module docstring. ``clock``: ``"realtime"`` (the default: host code with wall-clock
    timeouts works as against hardware) or ``"manual"``."""

    def __init__(
        self,
        vehicle,
        *,
        seed: int = 0,
        physics_dt_s: float = 1e-3,
        clock: str = "realtime",
        speed: float = 1.0,
        host: str = "127.0.0.1",
        port: int = 0,
        socketcand: bool = True,
        ptys: bool = True,
    ) -> None:
        if clock not in ("realtime", "manual"):
            raise UsageError(f"clock must be 'realtime' or 'manual' (got {clock!r})")
        self.vehicle = vehicle
        self.rig = ActuatorRig(vehicle, rng=np.random.default_rng(seed), physics_dt_s=physics_dt_s)
        self.server: SocketcandServer | None = None
        self.ptys: dict[str, PtyBus] = {}
        self._sim_buses: list[SimCanBus] = []
        self._closed = False
        try:
            self.clock = RigClock(self.rig, speed=speed, in_use=self._open_sim_buses)
            self.frames = FrameLog(self.rig)
            self.faults = RigFaults(self.rig, self.clock)
            if socketcand:
                self.server = SocketcandServer(self.rig.network, host, port)
                self.rig.add_io(self.server)
            if ptys:
                for ch, ttl in self.rig.ttl.items():
                    self.ptys[ch] = PtyBus(ttl)
                    self.rig.add_io(self.ptys[ch])
            if clock == "realtime":
                self.clock.resume()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ what a host connects to
    @property
    def devices(self) -> dict:
        """Device models by role (``elbow``, ``wrist_roll``, ...): read them freely, change them
        through :meth:`RigClock.in_sim` or :attr:`faults`."""
        return self.rig.devices

    @property
    def channels(self) -> list[str]:
        return sorted(self.rig.network.media)

    @property
    def host(self) -> str:
        return self._server().host

    @property
    def port(self) -> int:
        return self._server().port

    def socketcand_config(self, channel: str = "can0") -> dict:
        """``can.Bus(**config)`` keyword arguments for ``channel`` through the socketcand server."""
        if channel not in self.rig.network.media:
            raise UsageError(f"no CAN channel {channel!r} (channels: {', '.join(self.channels)})")
        return {"interface": "socketcand", "host": self.host, "port": self.port, "channel": channel}

    def pty_path(self, channel: str = "ttl0") -> str:
        """The pty of TTL bus ``channel``: give it to ``dynamixel_sdk.PortHandler``."""
        try:
            return self.ptys[channel].path
        except KeyError:
            raise UsageError(f"no pty for TTL bus {channel!r} (ptys: {', '.join(sorted(self.ptys))})") from None

    def sim_bus(self, channel: str = "can0", node_name: str | None = None, **kwargs) -> SimCanBus:
        """An in-process ``can.Bus(interface="atdm_sim", ...)`` handle on ``channel``; shut down with
        the bench. Only while the clock is paused: its blocking ``recv`` steps the whole rig in
        simulation time (a 5 ms timeout is 5 ms of simulated physics), in the calling thread."""
        if self.clock.running:
            raise UsageError(
                "an atdm_sim handle steps the rig itself: pause the clock first (or use socketcand_config)"
            )
        bus = SimCanBus(network=self.rig.network, channel=channel, node_name=node_name, **kwargs)
        self._sim_buses.append(bus)
        return bus

    def _open_sim_buses(self) -> str | None:
        names = [b.node.name for b in self._sim_buses if not b._is_shutdown]
        return f"atdm_sim handles {', '.join(names)} are open (they step the rig themselves)" if names else None

    def endpoints(self) -> dict:
        """What ``atdm-sitl can serve`` writes to ``buses.json``."""
        return bus_endpoints(self.rig, self._server(), self.ptys)

    def write_buses_json(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.endpoints(), indent=2) + "\n", encoding="utf-8")

    def _server(self) -> SocketcandServer:
        if self.server is None:
            raise UsageError("this bench was made without its socketcand server (socketcand=False)")
        return self.server

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Stop the clock, shut the in-process handles, the socketcand server (its threads joined)
        and the ptys, then the rig. Idempotent."""
        if self._closed:
            return
        self._closed = True
        clock = getattr(self, "clock", None)
        errors: list[BaseException] = []
        steps: list[Callable[[], None]] = []
        if clock is not None:
            steps.append(clock.pause)
        steps += [b.shutdown for b in self._sim_buses]
        if self.server is not None:
            steps.append(self.server.close)
        steps += [p.close for p in self.ptys.values()]
        steps.append(self.rig.close)
        for fn in steps:
            try:
                fn()
            except Exception as exc:  # keep closing the others, then report the first
                errors.append(exc)
        self._sim_buses.clear()
        if errors:
            raise errors[0]

    def __enter__(self) -> RigBench:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
