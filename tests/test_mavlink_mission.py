"""The mission protocol (missions, fences, rally points) over an in-memory link, and AUTO.MISSION / AUTO.RTL flown
on the real simulator backend (no sockets): items reached in order within their radii, speed change, DO_JUMP,
pause and resume, RTL altitudes and the landing at home."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.geo import global_from_ned
from px4mix.mavlink.mission_protocol import RETRY_S
from px4mix.mavlink.modes import FlightMode, MissionType
from px4mix.mavlink.navigator import MissionState
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle
from px4mix.vehicle import preset
from test_mavlink_support import Client, KinematicBackend, run

REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan


def item(seq, cmd, n=0.0, e=0.0, alt=5.0, p1=0.0, p2=0.0, p3=0.0, p4=NAN, frame=REL, mission_type=0):
    lat, lon, _ = global_from_ned([n, e, 0.0])
    return mav.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, int(round(lat * 1e7)),
                                                int(round(lon * 1e7)), alt, mission_type)


def upload(veh, client, items, mission_type=0, drop_first_request=False, max_s=5.0):
    """Answer the vehicle's MISSION_REQUEST_INTs until its MISSION_ACK; returns (ack type, requested seqs)."""
    client.received.clear()
    client.send(mav.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    requested, dropped = [], not drop_first_request
    for _ in range(int(max_s / 0.004)):
        run(veh, 0.004, client)
        for m in client.of_type("MISSION_REQUEST_INT"):
            requested.append(m.seq)
            if not dropped:
                dropped = True
                continue
            client.send(items[m.seq])
        acks = client.of_type("MISSION_ACK")
        client.received = [m for m in client.received if m.get_type() not in ("MISSION_REQUEST_INT",)]
        if acks:
            return acks[-1].type, requested
    raise AssertionError("no MISSION_ACK")


def download(veh, client, mission_type=0):
    client.received.clear()
    client.send(mav.MAVLink_mission_request_list_message(1, 1, mission_type))
    run(veh, 0.008, client)
    count = client.of_type("MISSION_COUNT")[-1].count
    out = []
    for seq in range(count):
        client.send(mav.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
        run(veh, 0.008, client)
        out.append(client.of_type("MISSION_ITEM_INT")[-1])
    client.send(mav.MAVLink_mission_ack_message(1, 1, 0, mission_type))
    return out


@pytest.fixture
def kin():
    a, b = memory_link_pair()
    veh = MavlinkVehicle(KinematicBackend(), [a])
    return veh, Client(b)


def _plan():
    return [item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5),
            item(1, mav.MAV_CMD_NAV_WAYPOINT, 25, 0, 5, p2=1.0),
            item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=3.0, frame=mav.MAV_FRAME_MISSION),
            item(3, mav.MAV_CMD_NAV_WAYPOINT, 25, 15, 6, p2=1.0, p4=90.0),
            item(4, mav.MAV_CMD_NAV_LOITER_TIME, 10, 15, 6, p1=2.0),
            item(5, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mav.MAV_FRAME_MISSION)]


def test_upload_download_partial_set_current_and_clear(kin):
    veh, client = kin
    plan = _plan()
    result, requested = upload(veh, client, plan)
    assert result == mav.MAV_MISSION_ACCEPTED and requested == list(range(len(plan)))
    got = download(veh, client)
    assert [(m.seq, m.command, m.x, m.y, m.z, m.param2) for m in got] == \
        [(m.seq, m.command, m.x, m.y, m.z, m.param2) for m in plan]
    # MISSION_CURRENT streams the plan (seq 0 of 6, not started)
    run(veh, 1.1, client)
    mc = client.of_type("MISSION_CURRENT")[-1]
    assert (mc.seq, mc.total, mc.mission_state) == (0, 6, MissionState.NOT_STARTED)
    # partial upload: replace item 1 by a waypoint 20 m north
    client.received.clear()
    client.send(mav.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_REQUEST_INT")[-1].seq == 1
    client.send(item(1, mav.MAV_CMD_NAV_WAYPOINT, 20, 0, 5, p2=1.0))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_ACK")[-1].type == mav.MAV_MISSION_ACCEPTED
    got = download(veh, client)
    assert len(got) == 6 and got[1].x == item(1, 16, 20, 0).x != plan[1].x and got[3].x == plan[3].x
    # set current: valid, then out of range (refused with a STATUSTEXT, MISSION_CURRENT unchanged)
    client.received.clear()
    client.send(mav.MAVLink_mission_set_current_message(1, 1, 3))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_CURRENT")[-1].seq == 3
    client.send(mav.MAVLink_mission_set_current_message(1, 1, 9))
    client.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 7)
    run(veh, 0.008, client)
    assert client.of_type("MISSION_CURRENT")[-1].seq == 3
    assert client.acks(mav.MAV_CMD_DO_SET_MISSION_CURRENT) == [mav.MAV_RESULT_DENIED]
    assert "Mission set current rejected: item 9 not in the mission (6 items)" in client.statustexts()
    # clear all plans
    client.send(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_ALL))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_ACK")[-1].type == mav.MAV_MISSION_ACCEPTED
    assert download(veh, client) == [] and veh.commander.mission.state == MissionState.NO_MISSION
    # no mission: AUTO.MISSION is refused with a reason
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    run(veh, 0.008, client)
    assert client.acks(mav.MAV_CMD_DO_SET_MODE) == [mav.MAV_RESULT_DENIED]
    assert "Switching to mission rejected: no mission uploaded" in client.statustexts()


@pytest.mark.parametrize("bad, expected", [
    (item(1, mav.MAV_CMD_NAV_VTOL_TAKEOFF, alt=5), mav.MAV_MISSION_UNSUPPORTED),
    (item(1, mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_LOCAL_NED), mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (item(1, mav.MAV_CMD_DO_JUMP, p1=7, p2=1, frame=mav.MAV_FRAME_MISSION), mav.MAV_MISSION_INVALID_PARAM1),
    (item(1, mav.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=80, frame=mav.MAV_FRAME_MISSION), mav.MAV_MISSION_INVALID_PARAM2),
    (item(1, mav.MAV_CMD_NAV_WAYPOINT, alt=NAN), mav.MAV_MISSION_INVALID_PARAM7),
    (item(1, mav.MAV_CMD_NAV_WAYPOINT, p1=-1), mav.MAV_MISSION_INVALID_PARAM1),
    (mav.MAVLink_mission_item_int_message(1, 1, 1, REL, 16, 0, 1, 0, 0, 0, 0, 950_000_000, 0, 5, 0),
     mav.MAV_MISSION_INVALID_PARAM5_X),
])
def test_invalid_missions_get_the_right_error_and_keep_the_stored_plan(kin, bad, expected):
    veh, client = kin
    good = _plan()
    assert upload(veh, client, good)[0] == mav.MAV_MISSION_ACCEPTED
    result, _ = upload(veh, client, [good[0], bad])
    assert result == expected
    assert len(veh.missions.plans[MissionType.MISSION]) == len(good)  # refused upload: old plan kept
    assert any(t.startswith("mission upload rejected: item 1:") for t in client.statustexts())


def test_fence_rally_capacity_sequence_and_retry(kin):
    veh, client = kin
    fence = [item(i, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, 0, p1=4, mission_type=1)
             for i, (n, e) in enumerate([(-20, -20), (20, -20), (20, 20), (-20, 20)])]
    fence.append(item(4, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5, 5, 0, p1=2.0, mission_type=1))
    assert upload(veh, client, fence, mission_type=1)[0] == mav.MAV_MISSION_ACCEPTED
    f = veh.commander.failsafes.fence
    assert not f.breached((0.0, 0.0)) and f.breached((25.0, 0.0)) and f.breached((5.5, 5.0))
    bad_poly = [item(i, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, i, 0, 0, p1=2, mission_type=1) for i in range(2)]
    assert upload(veh, client, bad_poly, mission_type=1)[0] == mav.MAV_MISSION_INVALID_PARAM1
    rally = [item(0, mav.MAV_CMD_NAV_RALLY_POINT, 30, 0, 10, mission_type=2)]
    assert upload(veh, client, rally, mission_type=2)[0] == mav.MAV_MISSION_ACCEPTED
    assert np.allclose(veh.commander.rally_ned[0][:2], [30, 0], atol=0.01)
    assert download(veh, client, 2)[0].command == mav.MAV_CMD_NAV_RALLY_POINT
    client.received.clear()
    client.send(mav.MAVLink_mission_count_message(1, 1, 5000, 0))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_ACK")[-1].type == mav.MAV_MISSION_NO_SPACE
    # an item out of sequence ends the upload with INVALID_SEQUENCE
    client.received.clear()
    client.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    run(veh, 0.008, client)
    client.send(item(2, mav.MAV_CMD_NAV_WAYPOINT))
    run(veh, 0.008, client)
    assert client.of_type("MISSION_ACK")[-1].type == mav.MAV_MISSION_INVALID_SEQUENCE
    # a lost request is repeated after RETRY_S
    veh._test_clock_s = 100.0
    result, requested = upload(veh, client, _plan(), drop_first_request=True, max_s=3 * RETRY_S)
    assert result == mav.MAV_MISSION_ACCEPTED and requested[:2] == [0, 0]


def _sim_vehicle():
    a, b = memory_link_pair(capacity=100_000)
    veh = MavlinkVehicle(SimBackend(preset("sih_quadx")), [a])
    st = veh.stream_table(0)
    for k in list(st.interval_s):  # only what the test reads: the client parses little
        st.interval_s[k] = 0.0
    return veh, Client(b)


@pytest.mark.slow
def test_mission_flight_reaches_every_item_in_order_and_rtl_lands_at_home():
    veh, client = _sim_vehicle()
    plan = _plan()
    plan.insert(5, item(5, mav.MAV_CMD_DO_JUMP, p1=4, p2=1, frame=mav.MAV_FRAME_MISSION))  # loiter twice
    plan[6] = item(6, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mav.MAV_FRAME_MISSION)
    assert upload(veh, client, plan)[0] == mav.MAV_MISSION_ACCEPTED
    for name, v in (("RTL_RETURN_ALT", 8.0), ("RTL_DESCEND_ALT", 4.0), ("NAV_ACC_RAD", 1.0)):
        veh.params.set(name, v)
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c = veh.commander
    speeds, paused, rtl_alts = [], False, []
    t = 0.0
    while t < 80.0 and not (t > 5 and not c.armed):
        run(veh, 0.02, client)
        t += 0.02
        s = veh.state
        leg = c.mission.leg
        if c.mode == FlightMode.MISSION and leg is not None and leg.v >= leg.speed - 1e-6:  # cruising
            speeds.append((c.mission.current, float(np.hypot(*s.velocity_ned_mps[:2]))))
        if c.mode == FlightMode.RTL:
            rtl_alts.append(-(s.position_ned_m[2] - c.home_ned_m[2]))
        if not paused and c.mission.current == 3 and s.position_ned_m[1] > 4.0:  # pause mid-leg, then resume
            client.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 3)
            run(veh, 3.0, client)
            assert c.mode == FlightMode.HOLD and c.mission.state == MissionState.PAUSED
            assert float(np.hypot(*veh.state.velocity_ned_mps[:2])) < 0.3  # stopped
            client.command(mav.MAV_CMD_DO_PAUSE_CONTINUE, 1)
            paused = True
    assert paused and not c.armed and c.mode == FlightMode.HOLD
    seqs = [r.seq for r in c.mission.reached]
    assert seqs == [0, 1, 2, 3, 4, 4, 6]  # DO_JUMP repeats the loiter once, RTL item last
    reached = [int(m.seq) for m in client.of_type("MISSION_ITEM_REACHED")]
    assert reached == seqs
    for r in c.mission.reached:  # within the acceptance radius (horizontal) and NAV_MC_ALT_RAD (vertical)
        if r.target_ned_m:
            assert np.hypot(*(np.array(r.position_ned_m) - r.target_ned_m)[:2]) <= r.acceptance_m + 1e-6
            assert abs(r.position_ned_m[2] - r.target_ned_m[2]) <= 0.8
    loiters = [r.t_s for r in c.mission.reached if r.seq == 4]
    assert loiters[1] - loiters[0] >= 2.0  # the second loiter waits its 2 s again
    v_before = np.median([v for cur, v in speeds if cur == 1])
    v_after = np.median([v for cur, v in speeds if cur == 3])
    # cruise at MPC_XY_CRUISE 5 m/s, then at DO_CHANGE_SPEED's 3 m/s
    assert v_before == pytest.approx(5.0, rel=0.1) and v_after == pytest.approx(3.0, rel=0.1)
    assert max(rtl_alts) == pytest.approx(8.0, abs=0.4)  # RTL climbed to RTL_RETURN_ALT
    pos = veh.state.position_ned_m - c.home_ned_m
    assert np.hypot(pos[0], pos[1]) < 1.0 and abs(pos[2]) < 0.05  # landed at home
    texts = [x[2] for x in veh.statustexts]
    assert any(t.startswith("RTL: return at 8 m") for t in texts) and "RTL: landing" in texts


@pytest.mark.slow
def test_rtl_land_delay_reposition_orbit_and_min_takeoff():
    veh, client = _sim_vehicle()
    c = veh.commander
    veh.params.set("RTL_RETURN_ALT", 6.0)
    veh.params.set("RTL_DESCEND_ALT", 3.0)
    veh.params.set("RTL_LAND_DELAY", 1.5)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 10.0)  # 10 m AMSL: below home
    run(veh, 6.0, client)
    assert any(x[2].startswith("Using minimum takeoff altitude: 2.50 m") for x in veh.statustexts)
    assert c.mode == FlightMode.HOLD and veh.state.position_ned_m[2] == pytest.approx(-2.58, abs=0.15)
    lat, lon, _ = global_from_ned([12.0, -5.0, 0.0])
    client.send(mav.MAVLink_command_int_message(1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION,
                                                0, 0, 2.0, 1, 0, NAN, int(round(lat * 1e7)), int(round(lon * 1e7)), 4.0))
    run(veh, 4.0, client)
    assert float(np.hypot(*veh.state.velocity_ned_mps[:2])) == pytest.approx(2.0, abs=0.3)  # the asked speed
    run(veh, 6.0, client)
    assert np.allclose(veh.state.position_ned_m, [12.0, -5.0, c.home_ned_m[2] - 4.0], atol=0.3)
    client.command(mav.MAV_CMD_DO_ORBIT, 5.0, 2.0, 0, 0, NAN, NAN, NAN)  # about the current position
    run(veh, 12.0, client)
    assert c.mode == FlightMode.ORBIT
    r = float(np.hypot(*(veh.state.position_ned_m[:2] - np.array([12.0, -5.0]))))
    assert r == pytest.approx(5.0, abs=0.4) and float(np.hypot(*veh.state.velocity_ned_mps[:2])) == pytest.approx(2.0, abs=0.3)
    client.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    t, loiter_t = 0.0, []
    while c.armed and t < 40:
        run(veh, 0.05, client)
        t += 0.05
        if c.mode == FlightMode.RTL and c.rtl.phase.value == "loiter":
            loiter_t.append(t)
    assert len(loiter_t) * 0.05 == pytest.approx(1.5, abs=0.1)  # RTL_LAND_DELAY
    pos = veh.state.position_ned_m - c.home_ned_m
    assert np.hypot(pos[0], pos[1]) < 1.0 and not c.armed
