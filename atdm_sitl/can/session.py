"""``CanSession``: the arm's buses for one simulator run — the MuJoCo arm driven over CAN and TTL.

It builds the :class:`~atdm_sitl.can.rig.ActuatorRig` of the vehicle file, attaches a
:class:`~atdm_sitl.can.plant_drive.CanArmDrive` to the plant (so the device models' torques turn
the capstans), serves the CAN buses over socketcand on ``host:port`` and each TTL bus on a pty,
writes ``out_dir/buses.json`` (see :func:`atdm_sitl.can.serve.bus_endpoints`; at once, or with
``publish=False`` when :meth:`CanSession.publish` is called), and logs every CAN frame with
python-can's writer for ``can_log``'s suffix (.blf, .asc, .log) when one is given.

The devices run on simulation time: they answer only while something steps the plant. A HIL session
(:class:`atdm_sitl.sim.session.Session`) therefore publishes ``buses.json`` when the flight stack
engages lockstep, so a client that finds the file is answered.

It is driven entirely through the plant's physics step: each ``plant.step()`` calls the drive,
which pumps the transports (socketcand, ptys), advances the buses to the step's end and steps the
devices — nothing to call per step, no thread of its own besides the transports' socket threads.

How the runner uses it (``atdm-sitl run``)::

    plant = Plant(vehicle, variant, ...)
    with CanSession(plant, vehicle, out_dir, can_log=args.can_log) as can_session:  # writes buses.json
        ...  # the usual loop: plant.step() paced in real time; hosts connect per buses.json
    # close() (by the with): socket threads joined (2 s deadline each), log flushed, drive detached

Hosts then connect from other processes: ``can.Bus(interface="socketcand", host=..., port=...,
channel="can0")`` with :class:`~atdm_sitl.can.drivers.innfos.InnfosDriver`, and
``DynamixelDriver(buses["ptys"]["ttl0"])`` (or the ISO-TP gateway on the CAN bus).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from atdm_sitl.can.plant_drive import CanArmDrive, serial_qdd_params
from atdm_sitl.can.pty_bus import PtyBus
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.can.serve import bus_endpoints, open_can_log
from atdm_sitl.can.socketcand import SocketcandServer
from atdm_sitl.can.wire import BusStats

BUSES_JSON = "buses.json"


class CanSession:
    """See the module docstring. Not thread-safe: construct, step (through the plant) and close it
    from the simulation thread."""

    def __init__(
        self,
        plant,
        vehicle,
        out_dir: Path,
        can_log: Path | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        seed: int = 0,
        publish: bool = True,
    ) -> None:
        self.plant = plant
        self._previous_drive = plant.drive
        # The serial arm's drives are tuned for the joints they turn (CanArmDrive's contract).
        qdd = serial_qdd_params(vehicle) if plant.variant == "serial" else None
        self.rig = ActuatorRig(
            vehicle, rng=np.random.default_rng(seed), physics_dt_s=plant.physics_dt_s, qdd_params=qdd
        )
        self._closers: list = [self.rig.close]
        self.server: SocketcandServer | None = None
        self.ptys: dict[str, PtyBus] = {}
        self.logger = None
        try:
            self.drive = CanArmDrive(plant, self.rig, lockstep=False)
            self._closers.append(self._detach)
            if can_log is not None:
                self.logger = open_can_log(Path(can_log), self.rig.network)
                self._closers.append(self.logger.stop)
            self.server = SocketcandServer(self.rig.network, host, port)
            self._closers.append(self.server.close)
            self.rig.add_io(self.server)
            for ch, ttl in self.rig.ttl.items():
                pty = PtyBus(ttl)
                self.ptys[ch] = pty
                self._closers.append(pty.close)
                self.rig.add_io(pty)
            out_dir = Path(out_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            self.buses_json = out_dir / BUSES_JSON
            self.published = False
            if publish:
                self.publish()
        except BaseException:
            self.close()
            raise
        self._closed = False

    def publish(self) -> None:
        """Write ``buses.json``: from now on clients that read it are answered."""
        self.buses_json.write_text(json.dumps(self.endpoints(), indent=2) + "\n", encoding="utf-8")
        self.published = True

    @property
    def port(self) -> int:
        """The socketcand server's TCP port on 127.0.0.1."""
        assert self.server is not None  # made in __init__; None only while it is being built
        return self.server.port

    def endpoints(self) -> dict:
        """The content of ``buses.json``."""
        assert self.server is not None
        return bus_endpoints(self.rig, self.server, self.ptys)

    def stats(self) -> dict[str, BusStats]:
        """Cumulative wire counters per CAN channel (diff two samples for the bus load)."""
        return {ch: m.stats() for ch, m in self.rig.network.media.items()}

    def _detach(self) -> None:
        self.drive.close()
        self.plant.drive = self._previous_drive

    def close(self) -> None:
        """Stop the transports (each joins its threads within its own deadline), flush the log,
        give the plant its previous drive back. Idempotent."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        errors = []
        for fn in reversed(self._closers):
            try:
                fn()
            except OSError as exc:  # a transport already torn down: keep closing the others
                errors.append(exc)
        self._closers.clear()
        if errors:
            raise errors[0]

    def __enter__(self) -> CanSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
