"""Mission feasibility on upload as PX4's navigator checks it (px4mix.mavlink.feasibility): the upload is
acknowledged ACCEPTED, the reason is announced by a critical STATUSTEXT, and AUTO.MISSION / arming in it is
refused with that reason until the plan (or a parameter it depends on) is fixed."""

from __future__ import annotations

import copy

import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle
from test_mavlink_mission import item, upload
from test_mavlink_support import Client, KinematicBackend, run

MIS = mav.MAV_FRAME_MISSION


@pytest.fixture
def kin():
    a, b = memory_link_pair()
    veh = MavlinkVehicle(KinematicBackend(), [a])
    return veh, Client(b)


def _seq(plan):
    """Copies numbered 0..n-1 (the cases reuse items in other positions)."""
    out = []
    for i, m in enumerate(plan):
        m = copy.copy(m)
        m.seq = i
        out.append(m)
    return out


def _mission_mode(veh, client):
    client.received.clear()
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    run(veh, 0.008, client)
    return client.acks(mav.MAV_CMD_DO_SET_MODE)[-1]


GOOD = [item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5), item(1, mav.MAV_CMD_NAV_WAYPOINT, 20, 0, 5),
        item(2, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MIS)]


@pytest.mark.parametrize("plan,params,reason", [
    ([item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=2.5), GOOD[1]], {},
     "Mission rejected: Takeoff altitude too low! (2.5 m, minimum 3.0 m)"),
    ([GOOD[1], item(1, mav.MAV_CMD_NAV_TAKEOFF, alt=5)], {}, "Mission rejected: takeoff not first waypoint item"),
    ([item(0, mav.MAV_CMD_NAV_LAND)], {}, "Mission rejected: starts with landing"),
    ([item(0, mav.MAV_CMD_NAV_WAYPOINT, 700, 700, 10)], {}, "First waypoint too far away: 989m, 900 max"),
    (GOOD, {"GF_MAX_HOR_DIST": 15.0},
     "Mission rejected: Geofence violation for waypoint 2 (20 m from home > GF_MAX_HOR_DIST 15 m)"),
    (GOOD, {"GF_MAX_VER_DIST": 4.0},
     "Mission rejected: Geofence violation for waypoint 1 (5 m above home > GF_MAX_VER_DIST 4 m)"),
    (GOOD, {"MIS_TKO_LAND_REQ": 2}, "Mission rejected: Landing waypoint/pattern required."),
    (GOOD[1:], {"MIS_TKO_LAND_REQ": 1}, "Mission rejected: Takeoff waypoint required."),
])
def test_infeasible_mission_is_accepted_announced_and_refused(kin, plan, params, reason):
    veh, client = kin
    for name, v in params.items():
        veh.params.set(name, v)
    result, _ = upload(veh, client, _seq(plan))
    assert result == mav.MAV_MISSION_ACCEPTED  # PX4: the protocol accepts, the navigator rejects
    assert reason in client.statustexts()
    assert _mission_mode(veh, client) == mav.MAV_RESULT_DENIED
    assert f"Switching to mission rejected: {reason}" in client.statustexts()
    assert veh.commander.mode.name != "MISSION"


def test_feasible_mission_flies_and_a_fix_makes_a_rejected_one_startable(kin):
    veh, client = kin
    plan = [item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=2.5), GOOD[1], GOOD[2]]
    upload(veh, client, _seq(plan))
    assert _mission_mode(veh, client) == mav.MAV_RESULT_DENIED
    veh.params.set("NAV_ACC_RAD", 1.0)  # the takeoff at 2.5 m is now 1.5 m above the acceptance radius
    assert _mission_mode(veh, client) == mav.MAV_RESULT_ACCEPTED
    assert not [t for t in client.statustexts() if "rejected" in t]
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.02, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_ACCEPTED] and veh.commander.armed
    # the default PX4 multicopter acceptance radius is 2 m (rc.mc_defaults), not the fixed-wing 10 m
    assert veh.params.get("NAV_ACC_RAD") == 1.0 and veh.params.entry("MIS_DIST_1WP").value == 900.0


def test_arming_in_mission_mode_rechecks_with_the_current_parameters(kin):
    veh, client = kin
    upload(veh, client, _seq(GOOD))
    assert _mission_mode(veh, client) == mav.MAV_RESULT_ACCEPTED
    veh.params.set("GF_MAX_HOR_DIST", 10.0)  # set after the mode switch: the arming check sees it
    client.received.clear()
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.02, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_DENIED] and not veh.commander.armed
    assert any(t.startswith("Arming denied: mission invalid: Mission rejected: Geofence violation for waypoint 2")
               for t in client.statustexts())
    veh.params.set("GF_ACTION", 0)  # PX4 checks the mission against the fence only when it acts on it
    client.received.clear()
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.02, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_ACCEPTED]
