"""Missions: the stored plan as typed items, and the server side of the MAVLink mission protocol.

Pure: :class:`MissionServer` is a state machine fed with decoded messages and a wall-clock time in
seconds (for re-requests); it returns the messages to send. No sockets, no clocks, no threads.

Protocol (https://mavlink.io/en/services/mission.html; client side checked in MAVSDK
``core/mavlink_mission_transfer_client.cpp``, server side in PX4 ``src/modules/mavlink/
mavlink_mission.cpp``):

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) ... each MISSION_ITEM_INT(seq) answered by the
  request for seq+1; MISSION_ACK(ACCEPTED) only after the last item (MAVSDK treats an ACK before
  the last item as a protocol error). If the client stays silent for :data:`RE_REQUEST_S` we
  request the same seq again (MAVSDK re-sends and counts a retry); after :data:`TRANSFER_TIMEOUT_S`
  of silence the transfer is abandoned (PX4: 5 s). A plain MISSION_REQUEST is never sent (MAVSDK
  NACKs it on non-ArduPilot autopilots). A count of 0 clears the mission.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT;
  the client's MISSION_ACK ends it.
- MISSION_CLEAR_ALL -> MISSION_ACK(ACCEPTED). MISSION_SET_CURRENT(seq) -> accepted if seq < count
  (the caller then reports MISSION_CURRENT with that seq).
- Only mission_type MISSION (0) is stored; fence and rally plans are refused with
  MAV_MISSION_UNSUPPORTED.

Items: MAVSDK expands one MissionItem into several MAVLink items (``MissionImpl::
assemble_mavlink_messages``): NAV_WAYPOINT (16) in frame GLOBAL_RELATIVE_ALT_INT (6) with p1 hold
s, p2 acceptance radius m, p4 yaw deg; DO_CHANGE_SPEED (178) and NAV_DELAY (93) in frame MISSION
(2); camera/gimbal items; NAV_RETURN_TO_LAUNCH (20). :func:`nav_item` turns each stored item into
a typed navigation item; commands we cannot act on become :class:`SkipItem` (accepted, skipped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from atdm_sitl.mavlink.codec import mavlink

# MAV_CMD
CMD_NAV_WAYPOINT = 16
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_NAV_DELAY = 93
CMD_DO_CHANGE_SPEED = 178
# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
#: Frames whose z is relative to home (the others of ours are MSL).
RELATIVE_FRAMES = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
POSITION_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT)
#: Commands that carry a position and therefore need a global frame.
POSITIONAL_COMMANDS = (CMD_NAV_WAYPOINT, CMD_NAV_LAND, CMD_NAV_TAKEOFF)

MISSION_TYPE_MISSION = 0
#: Silence after which the next item is requested again (the checklist: 0.5 s).
RE_REQUEST_S = 0.5
#: Silence after which a transfer is abandoned (PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT, 5 s).
TRANSFER_TIMEOUT_S = 5.0
#: Most items we store (PX4 on SITL stores 500 in its dataman file; plenty for the studies).
MAX_ITEMS = 500


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored item, exactly the MISSION_ITEM_INT fields (x/y are deg*1e7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_msg(cls, msg) -> MissionItem:
        return cls(
            int(msg.seq),
            int(msg.frame),
            int(msg.command),
            int(msg.current),
            int(msg.autocontinue),
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            int(msg.x),
            int(msg.y),
            float(msg.z),
        )

    def _command_fields(self) -> tuple[int, int, int, int, int, float, float, float, float]:
        """The fields MISSION_ITEM and MISSION_ITEM_INT share, in their order: all but x, y, z."""
        p = (self.param1, self.param2, self.param3, self.param4)
        return (self.seq, self.frame, self.command, self.current, self.autocontinue, *p)

    def to_msg(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, *self._command_fields(), self.x, self.y, self.z, MISSION_TYPE_MISSION
        )

    def to_float_msg(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_message:
        """The legacy MISSION_ITEM (float lat/lon) for a plain MISSION_REQUEST."""
        scale = 1e-7 if self.frame in POSITION_FRAMES else 1.0
        return mavlink.MAVLink_mission_item_message(
            target_system,
            target_component,
            *self._command_fields(),
            self.x * scale,
            self.y * scale,
            self.z,
            MISSION_TYPE_MISSION,
        )


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """A complete uploaded mission. ``plan_id`` changes with every upload/clear."""

    items: tuple[MissionItem, ...]
    plan_id: int


# ---- typed navigation items -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GlobalTarget:
    """A position: lat/lon in degrees (NaN = "here"), altitude in metres, relative to home or MSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    alt_relative: bool


@dataclass(frozen=True, slots=True)
class WaypointItem:
    seq: int
    target: GlobalTarget
    hold_s: float
    acceptance_radius_m: float  # <= 0: use NAV_ACC_RAD
    yaw_deg: float  # NaN: keep heading


@dataclass(frozen=True, slots=True)
class TakeoffItem:
    seq: int
    target: GlobalTarget  # alt NaN: use MIS_TAKEOFF_ALT
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class LandItem:
    seq: int
    target: GlobalTarget  # lat/lon NaN or 0: land here


@dataclass(frozen=True, slots=True)
class ReturnToLaunchItem:
    seq: int


@dataclass(frozen=True, slots=True)
class DelayItem:
    seq: int
    delay_s: float


@dataclass(frozen=True, slots=True)
class ChangeSpeedItem:
    seq: int
    speed_m_s: float  # <= 0 or NaN: back to MPC_XY_CRUISE


@dataclass(frozen=True, slots=True)
class SkipItem:
    """An item accepted but not acted on (camera, gimbal, VTOL transition, ...)."""

    seq: int
    command: int


NavItem = WaypointItem | TakeoffItem | LandItem | ReturnToLaunchItem | DelayItem | ChangeSpeedItem | SkipItem


def _target(item: MissionItem) -> GlobalTarget:
    if item.x == 0 and item.y == 0:
        lat = lon = math.nan  # PX4 and MAVSDK use 0/0 for "current position" (e.g. NAV_LAND here)
    else:
        lat, lon = item.x * 1e-7, item.y * 1e-7
    return GlobalTarget(lat, lon, item.z, item.frame in RELATIVE_FRAMES)


def nav_item(item: MissionItem) -> NavItem:
    """The typed meaning of a stored item (see the module docstring)."""
    if item.command == CMD_NAV_WAYPOINT:
        return WaypointItem(item.seq, _target(item), max(0.0, item.param1), item.param2, item.param4)
    if item.command == CMD_NAV_TAKEOFF:
        return TakeoffItem(item.seq, _target(item), item.param4)
    if item.command == CMD_NAV_LAND:
        return LandItem(item.seq, _target(item))
    if item.command == CMD_NAV_RETURN_TO_LAUNCH:
        return ReturnToLaunchItem(item.seq)
    if item.command == CMD_NAV_DELAY:
        # param1 = delay in s (-1: use the time-of-day fields p2..p4, which we do not support).
        return DelayItem(item.seq, max(0.0, item.param1))
    if item.command == CMD_DO_CHANGE_SPEED:
        # param1 speed type (0 airspeed, 1 ground speed), param2 speed m/s (-1: no change).
        return ChangeSpeedItem(item.seq, item.param2)
    return SkipItem(item.seq, item.command)


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one uploaded item (ACCEPTED = 0)."""
    if item.command in POSITIONAL_COMMANDS and item.frame not in POSITION_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command in POSITIONAL_COMMANDS and not math.isfinite(item.z) and item.command != CMD_NAV_TAKEOFF:
        return mavlink.MAV_MISSION_INVALID_PARAM7
    if item.frame in POSITION_FRAMES and item.command in POSITIONAL_COMMANDS:
        if not -900_000_000 <= item.x <= 900_000_000:  # latitude, deg * 1e7
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:  # longitude, deg * 1e7
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if item.command == CMD_NAV_WAYPOINT:
        # Hold time and acceptance radius must be numbers (PX4 rejects NaN there; NaN yaw = keep heading).
        if not math.isfinite(item.param1):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not math.isfinite(item.param2):
            return mavlink.MAV_MISSION_INVALID_PARAM2
    return mavlink.MAV_MISSION_ACCEPTED


# ---- the protocol server --------------------------------------------------------------------------


@dataclass(slots=True)
class _Transfer:
    partner_sysid: int
    partner_compid: int
    kind: str  # "upload" or "download"
    count: int
    next_seq: int
    last_rx_s: float
    last_tx_s: float
    items: list[MissionItem]


class MissionServer:
    """The mission protocol, server side, for one vehicle.

    ``handle(msg, now_s)`` takes any decoded message (irrelevant ones return ``[]``) and returns the
    messages to send back to the sender; ``poll(now_s)`` returns re-requests due. After an upload or
    clear completes, :attr:`plan` is the new plan and ``take_new_plan()`` returns it once, so the
    caller can hand it to the navigator. ``set_current_requested`` likewise.
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.plan = MissionPlan((), 0)
        self._transfer: _Transfer | None = None
        self._new_plan: MissionPlan | None = None
        self._set_current: int | None = None
        self.stats_retries = 0

    # ---- outputs for the caller --------------------------------------------------------------------
    def take_new_plan(self) -> MissionPlan | None:
        plan, self._new_plan = self._new_plan, None
        return plan

    def take_set_current(self) -> int | None:
        seq, self._set_current = self._set_current, None
        return seq

    @property
    def busy(self) -> bool:
        return self._transfer is not None

    # ---- inputs -----------------------------------------------------------------------------------
    def handle(self, msg, now_s: float) -> list:
        name = msg.get_type()
        if name not in _HANDLED:
            return []
        if getattr(msg, "target_system", self.system_id) not in (self.system_id, 0):
            return []
        if getattr(msg, "target_component", self.component_id) not in (self.component_id, 0):
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", MISSION_TYPE_MISSION)
        if mission_type != MISSION_TYPE_MISSION and name != "MISSION_ACK":
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        return getattr(self, "_on_" + name.lower())(msg, src, now_s)

    def poll(self, now_s: float) -> list:
        """Re-request the awaited item after RE_REQUEST_S of silence; give up after TRANSFER_TIMEOUT_S."""
        t = self._transfer
        if t is None:
            return []
        if now_s - t.last_rx_s > TRANSFER_TIMEOUT_S:
            self._transfer = None
            return []
        if t.kind == "upload" and now_s - t.last_tx_s >= RE_REQUEST_S:
            t.last_tx_s = now_s
            self.stats_retries += 1
            return [self._request(t)]
        return []

    # ---- upload -----------------------------------------------------------------------------------
    def _on_mission_count(self, msg, src, now_s):
        count = int(msg.count)
        t = self._transfer
        retried = (
            t is not None
            and t.kind == "upload"
            and (t.partner_sysid, t.partner_compid) == src
            and t.next_seq == 0
            and t.count == count
        )
        if retried:
            assert t is not None  # retried implies it
            # MAVSDK re-sends MISSION_COUNT until item 0 is requested: same transfer, ask again.
            t.last_rx_s = t.last_tx_s = now_s
            return [self._request(t)]
        if count > MAX_ITEMS:
            self._transfer = None
            return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE)]
        if count == 0:
            self._transfer = None
            self._commit(())
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        self._transfer = _Transfer(src[0], src[1], "upload", count, 0, now_s, now_s, [])
        return [self._request(self._transfer)]

    def _on_mission_item_int(self, msg, src, now_s):
        t = self._transfer
        if t is None or t.kind != "upload" or (t.partner_sysid, t.partner_compid) != src:
            return []
        t.last_rx_s = now_s
        seq = int(msg.seq)
        if seq != t.next_seq:
            # Duplicate or out of order: ask for the one we need.
            t.last_tx_s = now_s
            return [self._request(t)]
        item = MissionItem.from_msg(msg)
        result = validate_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._transfer = None
            return [self._ack(src, result)]
        t.items.append(item)
        t.next_seq += 1
        if t.next_seq < t.count:
            t.last_tx_s = now_s
            return [self._request(t)]
        self._transfer = None
        self._commit(tuple(t.items))
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]

    def _commit(self, items: tuple[MissionItem, ...]) -> None:
        self.plan = MissionPlan(items, self.plan.plan_id + 1)
        self._new_plan = self.plan

    # ---- download ---------------------------------------------------------------------------------
    def _on_mission_request_list(self, msg, src, now_s):
        count = len(self.plan.items)
        if count:
            self._transfer = _Transfer(src[0], src[1], "download", count, 0, now_s, now_s, [])
        else:
            self._transfer = None
        return [mavlink.MAVLink_mission_count_message(src[0], src[1], count, MISSION_TYPE_MISSION)]

    def _on_mission_request_int(self, msg, src, now_s):
        item = self._download_item(msg, src, now_s)
        if item is None:
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        return [item.to_msg(src[0], src[1])]

    def _on_mission_request(self, msg, src, now_s):
        item = self._download_item(msg, src, now_s)
        if item is None:
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        return [item.to_float_msg(src[0], src[1])]

    def _download_item(self, msg, src, now_s) -> MissionItem | None:
        seq = int(msg.seq)
        if not 0 <= seq < len(self.plan.items):
            return None
        t = self._transfer
        if t is not None and t.kind == "download" and (t.partner_sysid, t.partner_compid) == src:
            t.last_rx_s = now_s
            t.next_seq = seq + 1
        return self.plan.items[seq]

    def _on_mission_ack(self, msg, src, now_s):
        t = self._transfer
        if t is not None and t.kind == "download" and (t.partner_sysid, t.partner_compid) == src:
            self._transfer = None
        return []

    # ---- clear / set current ----------------------------------------------------------------------
    def _on_mission_clear_all(self, msg, src, now_s):
        self._transfer = None
        self._commit(())
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]

    def _on_mission_set_current(self, msg, src, now_s):
        seq = int(msg.seq)
        if 0 <= seq < len(self.plan.items):
            self._set_current = seq
        # The reply is MISSION_CURRENT, sent by the caller from the navigator's state; an invalid
        # seq gets no ACK in the protocol (PX4 sends a STATUSTEXT), the client times out.
        return []

    # ---- message builders -------------------------------------------------------------------------
    def _request(self, t: _Transfer):
        return mavlink.MAVLink_mission_request_int_message(
            t.partner_sysid, t.partner_compid, t.next_seq, MISSION_TYPE_MISSION
        )

    def _ack(self, src, result: int, mission_type: int = MISSION_TYPE_MISSION):
        return mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mission_type)


_HANDLED = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    }
)
