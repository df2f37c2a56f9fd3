"""Run the actuator rig standalone (no MuJoCo): socketcand on 127.0.0.1, a pty per TTL bus, paced in real time.

For humans (``atdm-sitl can serve``) and the cross-process tests, on the rig's stand-in load; with
MuJoCo, ``atdm-sitl run --can`` uses :class:`atdm_sitl.can.session.CanSession` instead.
Wall time is used only for pacing; the devices, buses and timestamps run on simulation time.
``buses.json`` (:func:`bus_endpoints`, the shape both write) tells clients where to connect.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from atdm_sitl.can.bus_layout import GATEWAY_RX_ID, GATEWAY_TX_ID
from atdm_sitl.can.medium import CanNetwork
from atdm_sitl.can.pty_bus import PtyBus
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.can.socketcand import SocketcandServer
from atdm_sitl.errors import UsageError

#: CAN log formats (python-can writers, chosen by the file's suffix).
LOG_SUFFIXES = (".blf", ".asc", ".log")


def open_can_log(path: Path, network: CanNetwork):
    """A python-can writer for ``path`` (.blf, .asc or .log by suffix) tapping every medium of
    ``network``; the caller stops it. Another suffix is a :class:`UsageError`."""
    import can

    if path.suffix.lower() not in LOG_SUFFIXES:
        raise UsageError(
            f"CAN log {path}: unsupported format {path.suffix or '(no suffix)'!r}; use one of {', '.join(LOG_SUFFIXES)}"
        )
    logger = can.Logger(str(path))
    for m in network.media.values():
        m.add_tap(logger.on_message_received)
    return logger


def bus_endpoints(rig: ActuatorRig, server: SocketcandServer, ptys: dict[str, PtyBus]) -> dict:
    """What ``buses.json`` holds: the socketcand endpoint, each TTL bus's pty, the gateway, device IDs."""
    devices = {}
    for ch, devs in rig.layout.can.items():
        for d in devs:
            devices[d.role] = {"kind": d.kind, "bus": ch, "device_id": d.device_id}
    for ch, devs in rig.layout.ttl.items():
        for d in devs:
            devices[d.role] = {"kind": d.kind, "bus": ch, "device_id": d.device_id}
    return {
        "socketcand": server.endpoint(),
        "ptys": {ch: p.path for ch, p in ptys.items()},
        "dynamixel_gateway": None
        if rig.gateway is None
        else {
            "can": rig.layout.gateway_can,
            "ttl": rig.layout.gateway_ttl,
            "host_to_gateway_id": GATEWAY_RX_ID,
            "gateway_to_host_id": GATEWAY_TX_ID,
        },
        "devices": devices,
    }


class CanSimulator:
    """Rig + transports. :meth:`run` paces :meth:`ActuatorRig.step` at ``speed`` x real time."""

    def __init__(
        self,
        vehicle,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        seed: int = 0,
        physics_dt_s: float = 1e-3,
        log_path: Path | None = None,
    ) -> None:
        self.rig = ActuatorRig(vehicle, rng=np.random.default_rng(seed), physics_dt_s=physics_dt_s)
        self.server = SocketcandServer(self.rig.network, host, port)
        self.rig.add_io(self.server)
        self.ptys = {ch: PtyBus(ttl) for ch, ttl in self.rig.ttl.items()}
        for p in self.ptys.values():
            self.rig.add_io(p)
        self.logger = None if log_path is None else open_can_log(log_path, self.rig.network)
        self._stop = threading.Event()

    def endpoints(self) -> dict:
        return bus_endpoints(self.rig, self.server, self.ptys)

    def write_buses_json(self, path: Path) -> None:
        path.write_text(json.dumps(self.endpoints(), indent=2) + "\n", encoding="utf-8")

    def run(self, *, duration_s: float | None = None, speed: float = 1.0) -> None:
        """Step until :meth:`stop` or ``duration_s`` of simulation time; ``speed`` 0 = as fast as possible."""
        dt = self.rig.dt_ns / 1e9
        t0 = time.monotonic()
        steps = 0
        while not self._stop.is_set():
            if duration_s is not None and steps * dt >= duration_s:
                break
            self.rig.step()
            steps += 1
            if speed > 0:
                lag = t0 + steps * dt / speed - time.monotonic()
                if lag > 0:
                    time.sleep(lag)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.server.close()
        for p in self.ptys.values():
            p.close()
        if self.logger is not None:
            self.logger.stop()
        self.rig.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m atdm_sitl.can.serve --port P --buses-json FILE [--duration S]`` (tests spawn this)."""
    import argparse

    from atdm_sitl.vehicle.loader import load_vehicle

    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--buses-json", type=Path, required=True)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--vehicle", type=Path, default=None)
    a = ap.parse_args(argv)
    sim = CanSimulator(load_vehicle(a.vehicle), port=a.port)
    try:
        sim.write_buses_json(a.buses_json)
        sim.run(duration_s=a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
