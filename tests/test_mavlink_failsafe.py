"""In-memory tests of the vehicle's answers and failsafes: PING, bounded message intervals, a stable hardware UID,
PARAM_SET out of range answered, a hard landing marking the vehicle crashed until a reboot, MANUAL_CONTROL flying
POSCTL / ALTCTL / STABILIZED and its loss triggering NAV_RCL_ACT (simulator backend where the vehicle flies)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.modes import FlightMode, Severity
from px4mix.mavlink.params import ParamType, decode_wire_value
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle, hardware_uid
from px4mix.vehicle import preset
from test_mavlink_support import Client, KinematicBackend, run

NAN = math.nan


def _vehicle(backend):
    a, b = memory_link_pair(capacity=100_000)
    veh = MavlinkVehicle(backend, [a])
    st = veh.stream_table(0)
    for k in list(st.interval_s):
        if k != mav.MAVLINK_MSG_ID_HEARTBEAT:
            st.interval_s[k] = 0.0
    return veh, Client(b)


def test_ping_intervals_uid_and_out_of_range_param_set():
    veh, client = _vehicle(KinematicBackend())
    client.send(mav.MAVLink_ping_message(123456, 7, 0, 0))
    client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT, 3e9)
    client.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT)
    client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    client.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 900.0, ParamType.REAL32))
    client.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, ParamType.REAL32))
    run(veh, 0.008, client)
    ping = client.of_type("PING")[-1]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123456, 7, 255, 190)
    assert client.acks(mav.MAV_CMD_SET_MESSAGE_INTERVAL) == [mav.MAV_RESULT_DENIED]
    assert client.of_type("MESSAGE_INTERVAL")[-1].interval_us == 1_000_000  # unchanged (1 Hz)
    av = client.of_type("AUTOPILOT_VERSION")[-1]
    assert av.uid == hardware_uid("sih_quadx", 1) != 0 and bytes(av.uid2[:8]) == av.uid.to_bytes(8, "little")
    assert any(av.flight_custom_version) and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP
    assert hardware_uid("sih_quadx", 1) == hardware_uid("sih_quadx", 1) != hardware_uid("quad500", 1)
    pv = [m for m in client.of_type("PARAM_VALUE") if m.param_id == "MIS_TAKEOFF_ALT"][-1]
    assert decode_wire_value(pv.param_value, pv.param_type) == pytest.approx(2.5)  # refused: the old value
    texts = client.statustexts()
    assert any(t.startswith("Param set refused: parameter MIS_TAKEOFF_ALT: 900.0 outside") for t in texts)
    assert "Param set refused: no parameter NO_SUCH_PARAM" in texts
    assert any(t.startswith("message interval 3e+09 us above") for t in texts)


def _takeoff(veh, client, alt_m: float):
    veh.params.set("MIS_TAKEOFF_ALT", alt_m)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    run(veh, alt_m / 1.5 + 3.0, client)
    assert veh.commander.mode == FlightMode.HOLD and veh.commander.in_air


def test_hard_landing_marks_the_vehicle_crashed_until_a_reboot():
    veh, client = _vehicle(SimBackend(preset("sih_quadx")))
    _takeoff(veh, client, 8.0)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # kill at 8 m
    run(veh, 3.0, client)
    fs = veh.commander.failsafes
    assert fs.crashed and not veh.commander.armed
    crash = [t for _, sev, t in veh.statustexts if sev == Severity.EMERGENCY]
    assert len(crash) == 1 and crash[0].startswith("Crash detected: touchdown at 1")  # ~12 m/s from 8 m
    client.received.clear()
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 1.1, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_DENIED] and not veh.commander.armed
    assert "Arming denied: crash detected, reboot to reset" in client.statustexts()
    assert client.of_type("HEARTBEAT")[-1].system_status == mav.MAV_STATE_EMERGENCY
    client.command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    run(veh, 0.5, client)
    assert not fs.crashed and np.allclose(veh.state.position_ned_m[:2], 0.0, atol=1e-6)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.1, client)
    assert veh.commander.armed
    # a normal landing is not a crash
    client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    run(veh, 8.0, client)
    client.command(mav.MAV_CMD_NAV_LAND)
    run(veh, 14.0, client)
    assert not veh.commander.armed and not fs.crashed


def _sticks(client, x=0, y=0, z=500, r=0):
    client.send(mav.MAVLink_manual_control_message(1, x, y, z, r, 0))


def _fly_sticks(veh, client, seconds, **sticks):
    for _ in range(int(seconds / 0.05)):  # MANUAL_CONTROL at 20 Hz, as a joystick through QGC/MAVSDK
        _sticks(client, **sticks)
        run(veh, 0.05, client)


def test_manual_control_flies_posctl_altctl_stabilized_and_its_loss_returns():
    veh, client = _vehicle(SimBackend(preset("sih_quadx")))
    _takeoff(veh, client, 3.0)
    c = veh.commander
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 3, 0)  # POSCTL
    _fly_sticks(veh, client, 0.5)
    assert c.mode == FlightMode.POSCTL
    p0 = veh.state.position_ned_m.copy()
    _fly_sticks(veh, client, 3.0, x=500)  # half forward: 5 m/s north (heading 0)
    assert veh.state.velocity_ned_mps[0] == pytest.approx(5.0, abs=0.6)
    _fly_sticks(veh, client, 3.0)  # centred: brakes and holds
    assert np.hypot(*veh.state.velocity_ned_mps[:2]) < 0.3 and veh.state.position_ned_m[0] - p0[0] > 10.0
    z0 = veh.state.position_ned_m[2]
    _fly_sticks(veh, client, 2.0, z=1000)  # full throttle: climb at MPC_Z_VEL_MAX_UP
    assert z0 - veh.state.position_ned_m[2] > 3.0
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 2, 0)  # ALTCTL: roll stick tilts, the vehicle accelerates east
    _fly_sticks(veh, client, 1.5, y=300)
    assert c.mode == FlightMode.ALTCTL and veh.state.velocity_ned_mps[1] > 2.0
    z1 = veh.state.position_ned_m[2]
    _fly_sticks(veh, client, 2.0)
    assert abs(veh.state.position_ned_m[2] - z1) < 0.5  # altitude held at centre throttle
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 7, 0)  # STABILIZED: pitch stick forward -> nose down
    _fly_sticks(veh, client, 0.5, x=400)
    w, qx, qy, qz = veh.state.q_wxyz
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx))))
    assert c.mode == FlightMode.STABILIZED and math.degrees(pitch) == pytest.approx(-0.4 * 35.0, abs=3.0)
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 3, 0)
    _fly_sticks(veh, client, 1.0)
    run(veh, 1.0, client)  # sticks lost for > COM_RC_LOSS_T: NAV_RCL_ACT 2 returns
    assert c.mode == FlightMode.RTL
    assert "Failsafe: Manual control lost: returning" in [t for _, _, t in veh.statustexts]
