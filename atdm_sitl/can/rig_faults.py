"""Faults a test injects into a running rig, each at the lowest seam that has it.

- Wire (:mod:`.medium`): a controller forced bus-off (:meth:`.medium.CanMedium.force_bus_off`), a
  :class:`.wire.FaultPlan` of dropped / corrupted (error frame + retransmission) / delayed frames
  per bus, a drive unplugged from its bus (detached: it neither hears nor answers).
- Devices (:mod:`.devices`): an alarm latched in a drive (``inject_alarm``: any INNFOS alarm bit or
  XM430 hardware error, held or not), over-temperature through the thermal state (the model then
  trips at its protect temperature, on its own path), the QDD's supply voltage.
- Load (:class:`.rig.RigidCapstanLoad`): a cut cable — the link and its spring leave the capstan
  and the device is told its load is lost, as the MuJoCo drive tells it from the plant.

Every fault runs through :meth:`.harness.RigClock.in_sim`: in the simulation thread while the clock
runs (the call returns once it has taken effect), at once while it is paused. ``duration_s`` ends a
fault after that much simulation time (:meth:`.rig.ActuatorRig.call_at`).
"""

from __future__ import annotations

from atdm_sitl.arm.transmission import ROLES
from atdm_sitl.can.devices.qdd_ne30 import QddNe30
from atdm_sitl.can.medium import CanMedium
from atdm_sitl.can.wire import FaultPlan, Node
from atdm_sitl.errors import UsageError


class RigFaults:
    def __init__(self, rig, clock) -> None:
        self.rig = rig
        self.clock = clock

    # ------------------------------------------------------------------ naming
    def _device(self, role: str):
        try:
            return self.rig.devices[role]
        except KeyError:
            raise UsageError(f"no device {role!r} (devices: {', '.join(self.rig.devices)})") from None

    def _innfos_node(self, role: str):
        drive = self._device(role)
        for n in self.rig.nodes:
            if n.drive is drive:
                return n
        raise UsageError(f"{role!r} is not a CAN drive (the XM430s are on a TTL bus)")

    def _media(self, channel: str | None) -> list[CanMedium]:
        return list(self.rig.network.media.values()) if channel is None else [self.rig.network[channel]]

    def _nodes(self, target: str, channel: str | None) -> list[tuple[CanMedium, Node]]:
        """A device role, a node name, or ``"socketcand"`` (every socketcand client)."""
        if target in self.rig.devices:
            n = self._innfos_node(target)
            return [(n.bus.medium, n.bus.node)]
        found = [
            (m, n)
            for m in self._media(channel)
            for n in m.nodes
            if n.name == target or (target == "socketcand" and n.name.startswith("socketcand-"))
        ]
        if not found:
            raise UsageError(f"no device or node {target!r} on {channel or 'any CAN bus'} (nodes: {self.node_names()})")
        return found

    def node_names(self, channel: str | None = None) -> dict[str, list[str]]:
        """The controllers on each CAN bus now (devices ``innfos-<id>``, socketcand clients, hosts)."""
        return {m.channel: [n.name for n in m.nodes] for m in self._media(channel)}

    def _later(self, duration_s: float | None, fn) -> None:
        if duration_s is not None:
            self.rig.call_at(self.rig.now_ns + round(duration_s * 1e9), fn)

    # ------------------------------------------------------------------ wire
    def bus_off(self, target: str, *, channel: str | None = None, duration_s: float | None = None) -> None:
        """``target`` (a drive's role, a node name, or ``"socketcand"``: the clients) goes bus-off.

        Without ``duration_s`` it recovers as a controller does (auto recovery after 128 x 11
        recessive bits, 1.4 ms at 1 Mbit/s, or on ``restart`` when auto recovery is off); with it,
        it stays off for that long and then recovers."""

        def apply() -> None:
            for medium, node in self._nodes(target, channel):
                auto = node.auto_recover
                if duration_s is not None:
                    node.auto_recover = False
                medium.force_bus_off(node)
                if duration_s is not None:
                    self._later(duration_s, lambda m=medium, n=node, a=auto: self._end_bus_off(m, n, a))

        self.clock.in_sim(apply)

    @staticmethod
    def _end_bus_off(medium: CanMedium, node: Node, auto_recover: bool) -> None:
        node.auto_recover = auto_recover
        if auto_recover:
            medium.restart(node)

    def frames(
        self,
        channel: str | None = None,
        *,
        drop: float = 0.0,
        corrupt: float = 0.0,
        delay: float = 0.0,
        delay_s: float = 0.0,
        ids=None,
        senders=None,
        duration_s: float | None = None,
    ) -> None:
        """Per transmission attempt on ``channel`` (default: every CAN bus): drop the frame (lost in
        the sender's driver), corrupt it (error frame, the sender retransmits), delay it by
        ``delay_s`` before arbitration — each with its probability, drawn from the rig's seeded rng.
        ``ids``: only these frame IDs; ``senders``: only frames from these (roles or node names).
        One plan per bus: this replaces the bus's plan."""
        names = None if senders is None else frozenset(self._sender_name(s) for s in senders)
        plan = FaultPlan(
            drop_probability=drop,
            corrupt_probability=corrupt,
            delay_probability=delay,
            delay_ns=round(delay_s * 1e9),
            ids=None if ids is None else frozenset(ids),
            senders=names,
        )

        def apply() -> None:
            for m in self._media(channel):
                m.faults = plan
                self._later(duration_s, lambda m=m: self._end_plan(m, plan))

        self.clock.in_sim(apply)

    def drop(self, probability: float = 1.0, **kwargs) -> None:
        """Shorthand for :meth:`frames` with ``drop=probability``."""
        self.frames(drop=probability, **kwargs)

    def corrupt(self, probability: float = 1.0, **kwargs) -> None:
        """Shorthand for :meth:`frames` with ``corrupt=probability``."""
        self.frames(corrupt=probability, **kwargs)

    def clear_frames(self, channel: str | None = None) -> None:
        def apply() -> None:
            for m in self._media(channel):
                m.faults = None

        self.clock.in_sim(apply)

    @staticmethod
    def _end_plan(medium: CanMedium, plan: FaultPlan) -> None:
        if medium.faults is plan:  # not replaced since
            medium.faults = None

    def _sender_name(self, sender: str) -> str:
        if sender in self.rig.devices:
            return self._innfos_node(sender).bus.node.name
        return sender

    def unplug(self, role: str, *, duration_s: float | None = None) -> None:
        """Drive ``role``'s CAN cable comes off: it neither receives nor answers until :meth:`plug`."""
        node = self._innfos_node(role)

        def apply() -> None:
            node.bus.medium.detach(node.bus.node)
            self._later(duration_s, lambda: node.bus.medium.reattach(node.bus.node))

        self.clock.in_sim(apply)

    def plug(self, role: str) -> None:
        node = self._innfos_node(role)
        self.clock.in_sim(lambda: node.bus.medium.reattach(node.bus.node))

    # ------------------------------------------------------------------ devices
    def alarm(self, role: str, bits: int, *, hold: bool = False) -> None:
        """Latch alarm ``bits`` in drive ``role`` (an INNFOS :class:`~atdm_sitl.can.innfos_commands.Alarm`
        or an XM430 :class:`~atdm_sitl.can.dynamixel_codec.HardwareError`); ``hold``: the cause stays,
        so clearing (0xFE / REBOOT) does not take until :meth:`release_alarm`."""
        dev = self._device(role)
        self.clock.in_sim(lambda: dev.inject_alarm(bits, hold=hold))

    def release_alarm(self, role: str, bits: int | None = None) -> None:
        dev = self._device(role)
        self.clock.in_sim(lambda: dev.release_alarm(bits))

    def overheat(self, role: str, temp_c: float | None = None) -> None:
        """Drive ``role``'s winding at ``temp_c`` (default: 1 degC over its protect temperature /
        Temperature Limit, so the first step's cooling leaves it above): the model trips
        over-temperature at its next step and cools from there."""
        dev = self._device(role)

        def apply() -> None:
            if isinstance(dev, QddNe30):
                dev.motor_temp_c = dev.motor_protect_c + 1.0 if temp_c is None else temp_c
            else:
                dev.temp_c = dev.table.get("temperature_limit") + 1.0 if temp_c is None else temp_c

        self.clock.in_sim(apply)

    def cool(self, role: str, temp_c: float | None = None) -> None:
        """Drive ``role`` at ``temp_c`` (default: ambient), e.g. so an over-temperature alarm clears."""
        dev = self._device(role)

        def apply() -> None:
            if isinstance(dev, QddNe30):
                t = dev.p.ambient_temp_c if temp_c is None else temp_c
                dev.motor_temp_c = dev.inverter_temp_c = t
            else:
                dev.temp_c = dev.ambient_c if temp_c is None else temp_c

        self.clock.in_sim(apply)

    def supply_voltage(self, role: str, volts: float) -> None:
        """The QDD's supply at ``volts`` (outside 24-45 V: under/over-voltage alarm)."""
        dev = self._device(role)
        if not isinstance(dev, QddNe30):
            raise UsageError(f"{role!r} is not an INNFOS drive")
        self.clock.in_sim(lambda: dev.set_supply_voltage(volts))

    # ------------------------------------------------------------------ load
    def cut_cable(self, role: str) -> None:
        """Actuator ``role``'s cable breaks: its capstan runs free and the device reports its load lost
        (INNFOS ``SIM_LOAD_LOST``, XM430 hardware error ``SIM_LOAD_LOST``)."""
        self._set_cable(role, broken=True)

    def splice_cable(self, role: str) -> None:
        self._set_cable(role, broken=False)

    def _set_cable(self, role: str, *, broken: bool) -> None:
        i, dev = self._load_index(role), self._device(role)

        def apply() -> None:
            (self.rig.load.cut if broken else self.rig.load.splice)(i)
            dev.set_load_lost(broken)

        self.clock.in_sim(apply)

    def _load_index(self, role: str) -> int:
        self._device(role)
        return ROLES.index(role)
