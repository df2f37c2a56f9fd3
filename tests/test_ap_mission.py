"""Mission protocol server (pure state machine): upload, re-request, download, clear, set current,
and the typed meaning of the items MAVSDK generates."""

from __future__ import annotations

import math

import pytest

from atdm_sitl.autopilot import mission as ms
from atdm_sitl.mavlink.codec import MavCodec, mavlink

SYS, COMP = 3, 1
GCS = (245, 190)


def from_gcs(msg):
    """Round-trip through the real codec so the server sees a decoded message with a source."""
    codec = MavCodec(*GCS)
    (decoded,) = MavCodec(SYS, COMP).decode(codec.encode(msg))
    return decoded


def wp(seq, lat, lon, alt, hold=0.0, radius=1.0, yaw=math.nan):
    return mavlink.MAVLink_mission_item_int_message(
        SYS,
        COMP,
        seq,
        ms.FRAME_GLOBAL_RELATIVE_ALT_INT,
        ms.CMD_NAV_WAYPOINT,
        int(seq == 0),
        1,
        hold,
        radius,
        0.0,
        yaw,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        alt,
        0,
    )


def square_plus_rtl():
    lat0, lon0 = 47.397742, 8.545594
    d = 20.0 / 111_320.0
    items = [
        wp(i, lat0 + dy * d, lon0 + dx * d / math.cos(math.radians(lat0)), 10.0, hold=0.5)
        for i, (dy, dx) in enumerate([(1, 0), (1, 1), (0, 1), (0, 0)])
    ]
    items.append(
        mavlink.MAVLink_mission_item_int_message(
            SYS, COMP, 4, ms.FRAME_MISSION, ms.CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    return items


def upload(server, items, t=0.0):
    out = server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS, COMP, len(items), 0)), t)
    log = list(out)
    for item in items:
        (req,) = out
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == item.seq
        assert (req.target_system, req.target_component) == GCS
        t += 0.01
        out = server.handle(from_gcs(item), t)
        log += out
    return out, log


def test_upload_requests_each_item_and_acks_only_after_last():
    server = ms.MissionServer(SYS, COMP)
    items = square_plus_rtl()
    final, log = upload(server, items)
    acks = [m for m in log if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1 and log[-1] is acks[0] and acks[0].type == mavlink.MAV_MISSION_ACCEPTED
    plan = server.take_new_plan()
    assert plan is not None and len(plan.items) == 5 and server.take_new_plan() is None
    assert [i.command for i in plan.items] == [16, 16, 16, 16, 20]
    assert plan.items[1].x == items[1].x and plan.items[1].param1 == pytest.approx(0.5)


def test_silence_triggers_re_request_then_timeout():
    server = ms.MissionServer(SYS, COMP)
    items = square_plus_rtl()
    server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS, COMP, len(items), 0)), 0.0)
    server.handle(from_gcs(items[0]), 0.1)
    assert server.poll(0.3) == []
    (again,) = server.poll(0.7)
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
    # A duplicate of item 0 (client retry) is answered with the request for 1, not stored twice.
    (req,) = server.handle(from_gcs(items[0]), 0.8)
    assert req.seq == 1
    assert server.busy
    server.poll(0.8 + ms.TRANSFER_TIMEOUT_S + 0.1)
    assert not server.busy and server.take_new_plan() is None and server.plan.items == ()


def test_download_returns_what_was_uploaded():
    server = ms.MissionServer(SYS, COMP)
    items = square_plus_rtl()
    upload(server, items)
    (count,) = server.handle(from_gcs(mavlink.MAVLink_mission_request_list_message(SYS, COMP, 0)), 1.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 5
    for item in items:
        (got,) = server.handle(from_gcs(mavlink.MAVLink_mission_request_int_message(SYS, COMP, item.seq, 0)), 1.1)
        assert got.get_type() == "MISSION_ITEM_INT"
        assert (got.seq, got.frame, got.command, got.x, got.y) == (item.seq, item.frame, item.command, item.x, item.y)
    (bad,) = server.handle(from_gcs(mavlink.MAVLink_mission_request_int_message(SYS, COMP, 9, 0)), 1.2)
    assert bad.get_type() == "MISSION_ACK" and bad.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    server.handle(from_gcs(mavlink.MAVLink_mission_ack_message(SYS, COMP, 0, 0)), 1.3)
    assert not server.busy


def test_clear_all_and_zero_count_empty_the_plan():
    server = ms.MissionServer(SYS, COMP)
    upload(server, square_plus_rtl())
    first = server.take_new_plan()
    (ack,) = server.handle(from_gcs(mavlink.MAVLink_mission_clear_all_message(SYS, COMP, 0)), 2.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    cleared = server.take_new_plan()
    assert cleared.items == () and cleared.plan_id != first.plan_id


def test_set_current_and_foreign_targets():
    server = ms.MissionServer(SYS, COMP)
    upload(server, square_plus_rtl())
    server.handle(from_gcs(mavlink.MAVLink_mission_set_current_message(SYS, COMP, 2)), 3.0)
    assert server.take_set_current() == 2
    server.handle(from_gcs(mavlink.MAVLink_mission_set_current_message(SYS, COMP, 7)), 3.1)
    assert server.take_set_current() is None
    # Addressed to another vehicle: ignored.
    assert server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS + 1, COMP, 2, 0)), 3.2) == []


def test_fence_type_and_local_frame_are_refused():
    server = ms.MissionServer(SYS, COMP)
    (ack,) = server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS, COMP, 3, 1)), 0.0)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == 1
    server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS, COMP, 1, 0)), 0.0)
    local = mavlink.MAVLink_mission_item_int_message(SYS, COMP, 0, 1, ms.CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, 0, 0, 5, 0)
    (ack,) = server.handle(from_gcs(local), 0.1)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME and server.plan.items == ()


def test_nav_item_meaning():
    items = [ms.MissionItem.from_msg(m) for m in square_plus_rtl()]
    first = ms.nav_item(items[0])
    assert isinstance(first, ms.WaypointItem) and first.target.alt_relative
    assert first.target.lat_deg == pytest.approx(items[0].x * 1e-7) and first.hold_s == pytest.approx(0.5)
    assert isinstance(ms.nav_item(items[4]), ms.ReturnToLaunchItem)
    speed = ms.MissionItem(5, ms.FRAME_MISSION, ms.CMD_DO_CHANGE_SPEED, 0, 1, 1.0, 3.0, -1, 0, 0, 0, 0)
    assert ms.nav_item(speed) == ms.ChangeSpeedItem(5, 3.0)
    delay = ms.MissionItem(6, ms.FRAME_MISSION, ms.CMD_NAV_DELAY, 0, 1, 4.0, -1, -1, -1, 0, 0, 0)
    assert ms.nav_item(delay) == ms.DelayItem(6, 4.0)
    camera = ms.MissionItem(7, ms.FRAME_MISSION, 2000, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    assert ms.nav_item(camera) == ms.SkipItem(7, 2000)
    land_here = ms.MissionItem(8, ms.FRAME_GLOBAL_RELATIVE_ALT_INT, ms.CMD_NAV_LAND, 0, 1, 0, 0, 0, math.nan, 0, 0, 0)
    land = ms.nav_item(land_here)
    assert isinstance(land, ms.LandItem) and math.isnan(land.target.lat_deg)


@pytest.mark.parametrize(
    ("item", "result"),
    [
        (wp(0, 91.0, 8.5, 10.0), mavlink.MAV_MISSION_INVALID_PARAM5_X),
        (wp(0, 47.4, 181.0, 10.0), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
        (wp(0, 47.4, 8.5, math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
        (wp(0, 47.4, 8.5, math.inf), mavlink.MAV_MISSION_INVALID_PARAM7),
        (wp(0, 47.4, 8.5, 10.0, hold=math.nan), mavlink.MAV_MISSION_INVALID_PARAM1),
        (wp(0, 47.4, 8.5, 10.0, radius=math.inf), mavlink.MAV_MISSION_INVALID_PARAM2),
    ],
    ids=["lat>90", "lon>180", "alt nan", "alt inf", "hold nan", "radius inf"],
)
def test_an_item_with_a_bad_coordinate_or_parameter_is_refused_and_nothing_is_stored(item, result):
    server = ms.MissionServer(SYS, COMP)
    upload(server, square_plus_rtl())  # a plan is there before
    before = server.take_new_plan()
    (req,) = server.handle(from_gcs(mavlink.MAVLink_mission_count_message(SYS, COMP, 1, 0)), 1.0)
    (ack,) = server.handle(from_gcs(item), 1.01)
    assert ack.get_type() == "MISSION_ACK" and ack.type == result
    assert server.take_new_plan() is None and server.plan == before  # the old plan stays
