"""The arm's actuator rig: every bus and device of the vehicle file, stepped in lockstep.

The device side of the plant. One physics step, written once::

    rig.advance_buses(t + dt)                        # calls, transports, CAN and TTL wire events
    torques = rig.step_devices(dt, shaft, shaft_dot)  # every device's loops and thermal state
    load.integrate(dt, torques)                       # the plant: MuJoCo (plant_drive) or a stand-in

:class:`RigidCapstanLoad` is the stand-in load used by ``atdm-sitl can serve``, the closed-loop test
and the benchmark: per actuator a capstan inertia (rotor reflected through the gearbox plus an
equivalent link inertia) on a torsion spring with viscous damping — a rigid joint, no MuJoCo.
In MuJoCo, :class:`atdm_sitl.can.plant_drive.CanArmDrive` runs the same two halves from the
plant's drive call.
"""

from __future__ import annotations

import heapq
import itertools
import queue
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from atdm_sitl.arm.transmission import ROLES
from atdm_sitl.can.bus_layout import BusLayout
from atdm_sitl.can.devices.qdd_ne30 import QddNe30, QddParams
from atdm_sitl.can.devices.xm430 import Xm430
from atdm_sitl.can.isotp_gateway import DynamixelGateway
from atdm_sitl.can.medium import CanMedium, CanNetwork
from atdm_sitl.can.nodes import InnfosNode
from atdm_sitl.can.ttlbus import TtlBus


@dataclass(slots=True)
class RigidCapstanLoad:
    """Independent capstans: J phi'' = tau - k phi - c phi' (semi-implicit Euler)."""

    inertia_kg_m2: np.ndarray
    stiffness_n_m_rad: np.ndarray
    damping_n_m_s_rad: np.ndarray
    phi: list = field(default_factory=lambda: [0.0] * 5)
    phi_dot: list = field(default_factory=lambda: [0.0] * 5)
    #: The drive's own part of each capstan's inertia (its rotor through the gearbox): what is left
    #: on the shaft when the cable is cut (None: the whole inertia stays).
    rotor_inertia_kg_m2: np.ndarray | None = None
    #: Per actuator: its cable is cut (:meth:`cut`).
    broken: list = field(default_factory=lambda: [False] * 5)
    _j: list = field(default_factory=list, repr=False)
    _k: list = field(default_factory=list, repr=False)
    _c: list = field(default_factory=list, repr=False)

    @classmethod
    def for_vehicle(cls, vehicle) -> RigidCapstanLoad:
        g_q, g_x = vehicle.qdd.gear_ratio, vehicle.xm430.gear_ratio
        rot_q = vehicle.qdd.rotor_inertia_kg_m2 * g_q**2
        rot_x = vehicle.xm430.rotor_inertia_kg_m2 * g_x**2
        # Our stand-in link inertias seen at the capstans (order of magnitude of the arm's links
        # through the tendon ratios) and a gentle spring like gravity about the hanging pose.
        J = np.array([rot_q + 4e-4, rot_q + 5e-5, rot_q + 5e-5, rot_x + 1e-5, rot_x + 1e-5])
        rotor = np.array([rot_q, rot_q, rot_q, rot_x, rot_x])
        return cls(J, np.array([0.05, 0.01, 0.01, 0.0, 0.0]), np.full(5, 2e-3), rotor_inertia_kg_m2=rotor)

    def cut(self, i: int) -> None:
        """Actuator ``i``'s cable breaks: the link and its spring leave the capstan, the rotor (and
        the viscous bearing) stay. The rig's caller tells the device (``set_load_lost``), as the
        MuJoCo drive does from the plant's break flags."""
        self.broken[i] = True
        if self.rotor_inertia_kg_m2 is not None:
            self._j[i] = float(self.rotor_inertia_kg_m2[i])
        self._k[i] = 0.0

    def splice(self, i: int) -> None:
        """Actuator ``i``'s cable is whole again (its link and spring back on the capstan)."""
        self.broken[i] = False
        self._j[i] = float(self.inertia_kg_m2[i])
        self._k[i] = float(self.stiffness_n_m_rad[i])

    def integrate(self, dt_s: float, torque_n_m) -> None:
        # Scalar on purpose (five values every step: numpy's per-call overhead would dominate).
        J, k, c = self._j, self._k, self._c
        phi, phi_dot = self.phi, self.phi_dot
        for i in range(len(phi)):
            phi_dot[i] += (torque_n_m[i] - k[i] * phi[i] - c[i] * phi_dot[i]) / J[i] * dt_s
            phi[i] += phi_dot[i] * dt_s

    def __post_init__(self) -> None:
        self._j = [float(x) for x in self.inertia_kg_m2]
        self._k = [float(x) for x in self.stiffness_n_m_rad]
        self._c = [float(x) for x in self.damping_n_m_s_rad]
        self.phi = [float(x) for x in self.phi]
        self.phi_dot = [float(x) for x in self.phi_dot]
        self.broken = list(self.broken)


class ActuatorRig:
    """Buses, devices and nodes of one vehicle. Time is integer ns, owned by :meth:`step`."""

    def __init__(
        self,
        vehicle,
        *,
        rng: np.random.Generator,
        physics_dt_s: float = 1e-3,
        load: RigidCapstanLoad | None = None,
        ttl_baud_bit_s: int = 1_000_000,
        qdd_params: dict[str, QddParams] | None = None,
    ) -> None:
        """``qdd_params``: per-role drive parameters instead of the vehicle file's (a drive tuned for
        another load, e.g. :func:`atdm_sitl.can.plant_drive.serial_qdd_params`)."""
        self.vehicle = vehicle
        self.layout = BusLayout.from_vehicle(vehicle)
        self.dt_ns = round(physics_dt_s * 1e9)
        self.now_ns = 0
        self.load = load or RigidCapstanLoad.for_vehicle(vehicle)
        self.network = CanNetwork([CanMedium(ch, rng=rng, advance=self.advance) for ch in self.layout.can])
        params = QddParams.from_config(vehicle.qdd)
        self.devices: dict[str, QddNe30 | Xm430] = {}
        self.nodes: list[InnfosNode] = []
        for ch, devs in self.layout.can.items():
            for d in devs:
                drive = QddNe30(d.device_id, (qdd_params or {}).get(d.role, params))
                self.devices[d.role] = drive
                self.nodes.append(InnfosNode(drive, self.network[ch]))
        self.ttl: dict[str, TtlBus] = {}
        for ch, devs in self.layout.ttl.items():
            servos = []
            for d in devs:
                s = Xm430(d.device_id, stall_torque_n_m=vehicle.xm430.stall_torque_n_m)
                s.table.set("baud_rate", {57600: 1, 1_000_000: 3}.get(ttl_baud_bit_s, 3))
                self.devices[d.role] = s
                servos.append(s)
            self.ttl[ch] = TtlBus(ch, servos, baud_bit_s=ttl_baud_bit_s)
        self.gateway: DynamixelGateway | None = None
        if self.layout.gateway_can is not None and self.layout.gateway_ttl is not None:
            self.gateway = DynamixelGateway(self.network[self.layout.gateway_can], self.ttl[self.layout.gateway_ttl])
        self._ordered = [self.devices[role] for role in ROLES]
        self._io: list = []  # transports polled at each step (socketcand bridges, ptys)
        self._calls: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._timers: list[tuple[int, int, Callable[[], None]]] = []  # heap of (time_ns, seq, fn)
        self._timer_seq = itertools.count()

    def add_io(self, transport) -> None:
        """A transport with ``pump(now_ns)`` (called at the start of every step, in the sim thread)."""
        self._io.append(transport)

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` in the simulation thread at the start of the next step (thread-safe).

        The way another thread (a test, a UI) changes device state — a fault, a temperature —
        without racing the step's read-modify-write of the same attributes."""
        self._calls.put(fn)

    def call_at(self, time_ns: int, fn: Callable[[], None]) -> None:
        """Run ``fn()`` at the start of the first step that begins at or after ``time_ns`` of
        simulation time (the end of a timed fault). Simulation thread only (from another thread, wrap
        it in :meth:`call_soon`)."""
        heapq.heappush(self._timers, (time_ns, next(self._timer_seq), fn))

    def _run_calls(self) -> None:
        while self._timers and self._timers[0][0] <= self.now_ns:
            heapq.heappop(self._timers)[2]()
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                return
            fn()

    def advance_buses(self, t_ns: int) -> None:
        """First half of a step: queued calls, transports, then every wire event up to ``t_ns``
        (requests reach the devices, replies the hosts). Does not move :attr:`now_ns`."""
        if self._timers or not self._calls.empty():
            self._run_calls()
        for io in self._io:
            io.pump(self.now_ns)
        self.network.step_to(t_ns)
        for bus in self.ttl.values():
            bus.step_to(t_ns)
        if self.gateway is not None:
            self.gateway.pump(t_ns)

    def step_devices(self, dt_s: float, shaft_angles_rad, shaft_rates_rad_s) -> list[float]:
        """Second half: every device's loops and thermal state over ``dt_s``, given its output shaft
        (in :data:`ROLES` order, device zero applied) -> output torques in the same order."""
        return [dev.step(dt_s, shaft_angles_rad[i], shaft_rates_rad_s[i]) for i, dev in enumerate(self._ordered)]

    def step(self) -> None:
        """One physics step of ``physics_dt_s`` on the stand-in load: wire, devices, load."""
        t = self.now_ns + self.dt_ns
        self.advance_buses(t)
        dt = self.dt_ns / 1e9
        tau = self.step_devices(dt, self.load.phi, self.load.phi_dot)
        self.load.integrate(dt, tau)
        self.now_ns = t

    def advance(self, deadline_ns: int) -> None:
        """The media's hook while a host handle waits: the whole rig steps (one physics step)."""
        self.step()

    def close(self) -> None:
        for n in self.nodes:
            n.close()
        if self.gateway is not None:
            self.gateway.close()
