"""Protocol-level tests of the MAVLink vehicle over an in-memory link (no sockets, kinematic test double)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.errors import ConfigError
from px4mix.mavlink.modes import FlightMode, LandedState
from px4mix.mavlink.params import ParamType, decode_wire_value, encode_wire_value
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle
from test_mavlink_support import Client, KinematicBackend, run


@pytest.fixture
def setup():
    a, b = memory_link_pair()
    backend = KinematicBackend()
    veh = MavlinkVehicle(backend, [a])
    client = Client(b)
    return veh, client, backend


def test_heartbeat_identifies_a_px4_quadrotor_from_compid_1(setup):
    veh, client, _ = setup
    run(veh, 2.1, client)
    hbs = client.of_type("HEARTBEAT")
    assert 2 <= len(hbs) <= 4  # 1 Hz
    hb = hbs[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & 128
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER (hold)
    assert FlightMode.from_custom_mode(hb.custom_mode) == FlightMode.HOLD


def test_default_stream_rates_and_set_message_interval(setup):
    veh, client, _ = setup
    run(veh, 2.0, client)
    n_att = len(client.of_type("ATTITUDE_QUATERNION"))
    assert 95 <= n_att <= 105  # 50 Hz default
    for name in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "HIGHRES_IMU", "BATTERY_STATUS", "EXTENDED_SYS_STATE",
                 "ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW", "ALTITUDE", "GPS_RAW_INT", "SYS_STATUS", "ATTITUDE"):
        assert client.of_type(name), name
    client.received.clear()
    client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 10_000)  # 100 Hz
    client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, -1)  # off
    client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 10_000)  # no such stream
    run(veh, 1.0, client)
    assert client.acks(mav.MAV_CMD_SET_MESSAGE_INTERVAL) == [0, 0, mav.MAV_RESULT_UNSUPPORTED]
    assert 98 <= len(client.of_type("ATTITUDE")) <= 101
    assert len(client.of_type("HIGHRES_IMU")) <= 1  # at most one already queued before the ACK
    client.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE)
    run(veh, 0.01, client)
    mi = client.of_type("MESSAGE_INTERVAL")[-1]
    assert (mi.message_id, mi.interval_us) == (mav.MAVLINK_MSG_ID_ATTITUDE, 10_000)


def test_every_command_long_is_acked_and_unknown_ones_are_unsupported(setup):
    veh, client, _ = setup
    client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    client.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    client.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # on the ground: refused with a reason
    client.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, 47.0, 8.0, 500.0)
    client.command(mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 5.0)  # not a vehicle command here
    run(veh, 0.004, client)  # one tick: answers must come in the same tick (well within 0.5 s)
    assert client.acks(mav.MAV_CMD_REQUEST_MESSAGE) == [0, 0]
    assert client.acks(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == [0]
    assert client.acks(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == [mav.MAV_RESULT_TEMPORARILY_REJECTED]
    assert client.acks(mav.MAV_CMD_DO_REPOSITION) == [mav.MAV_RESULT_TEMPORARILY_REJECTED]
    assert client.acks(mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST) == [mav.MAV_RESULT_UNSUPPORTED]
    texts = client.statustexts()
    assert "RTL rejected: not armed" in texts and "Reposition rejected: not flying" in texts
    assert f"Command {mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST} unsupported" in texts
    av = client.of_type("AUTOPILOT_VERSION")
    assert len(av) == 2 and av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    home = client.of_type("HOME_POSITION")[-1]
    assert home.latitude == round(47.397742e7) and home.altitude == 488000
    ack = client.of_type("COMMAND_ACK")[0]
    assert (ack.target_system, ack.target_component) == (255, 190)


def test_commands_for_other_systems_are_ignored_and_counted(setup):
    veh, client, _ = setup
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=2)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=42)
    run(veh, 0.1, client)
    assert client.of_type("COMMAND_ACK") == [] and not veh.commander.armed
    assert veh.stats.other_target == 2
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=0, target_component=0)  # broadcast
    run(veh, 0.01, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [0] and veh.commander.armed


def test_param_wire_encoding_is_px4_bytewise_for_int32():
    wire = encode_wire_value(4, ParamType.INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", 4)  # the int's bytes, not 4.0
    assert decode_wire_value(wire, ParamType.INT32) == 4.0
    assert encode_wire_value(0.3, ParamType.REAL32) == pytest.approx(0.3)
    assert decode_wire_value(encode_wire_value(-7, ParamType.INT32), 6) == -7.0


def test_param_list_read_and_set(setup):
    veh, client, backend = setup
    client.send(mav.MAVLink_param_request_list_message(1, 1))
    run(veh, 0.5, client)
    values = client.of_type("PARAM_VALUE")
    count = values[0].param_count
    assert count == len(veh.params) > 50
    assert sorted(v.param_index for v in values) == list(range(count))  # each exactly once
    by_name = {v.param_id: v for v in values}
    rc = by_name["CA_ROTOR_COUNT"]
    assert rc.param_type == mav.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", rc.param_value))[0] == 4
    assert by_name["SIH_MASS"].param_value == pytest.approx(1.0)
    names = [v.param_id for v in sorted(values, key=lambda v: v.param_index)]
    assert names == sorted(names)  # PX4 order

    client.received.clear()
    client.send(mav.MAVLink_param_set_message(1, 1, b"THR_MDL_FAC", 0.3, mav.MAV_PARAM_TYPE_REAL32))
    client.send(mav.MAVLink_param_set_message(1, 1, b"THR_MDL_FAC", 2.0, mav.MAV_PARAM_TYPE_REAL32))  # refused
    client.send(mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", encode_wire_value(4, ParamType.INT32),
                                              mav.MAV_PARAM_TYPE_INT32))
    client.send(mav.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    client.send(mav.MAVLink_param_request_read_message(1, 1, b"", 0))
    run(veh, 0.01, client)
    pv = client.of_type("PARAM_VALUE")
    assert [p.param_id for p in pv] == ["THR_MDL_FAC", "THR_MDL_FAC", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", names[0]]
    assert pv[0].param_value == pytest.approx(0.3) and pv[1].param_value == pytest.approx(0.3)  # 2.0 refused
    assert veh.params["COM_OBL_RC_ACT"] == 4
    assert backend.applied == {"THR_MDL_FAC": pytest.approx(0.3), "COM_OBL_RC_ACT": 4.0}
    assert pv[3].param_value == pytest.approx(2.5)


def test_read_only_and_unknown_params_are_refused(setup):
    veh, client, _ = setup
    client.send(mav.MAVLink_param_set_message(1, 1, b"MAV_SYS_ID", encode_wire_value(7, ParamType.INT32), 6))
    client.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    run(veh, 0.01, client)
    pv = client.of_type("PARAM_VALUE")
    assert len(pv) == 1 and decode_wire_value(pv[0].param_value, 6) == 1.0
    with pytest.raises(ConfigError, match="read-only"):
        veh.params.set("MAV_SYS_ID", 3)


def test_arm_takeoff_hold_land_and_auto_disarm(setup):
    veh, client, _ = setup
    client.command(mav.MAV_CMD_NAV_TAKEOFF)  # not armed yet
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 4.0)  # AMSL, PX4 style
    run(veh, 0.05, client)
    assert client.acks(mav.MAV_CMD_NAV_TAKEOFF) == [mav.MAV_RESULT_TEMPORARILY_REJECTED, 0]
    assert veh.commander.mode == FlightMode.TAKEOFF
    run(veh, 5.0, client)
    assert veh.commander.mode == FlightMode.HOLD
    assert veh.state.position_ned_m[2] == pytest.approx(-4.0, abs=0.2)
    assert veh.commander.landed_state == LandedState.IN_AIR
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # refused in the air
    client.command(mav.MAV_CMD_NAV_LAND)
    run(veh, 0.05, client)
    assert client.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM)[-1] == mav.MAV_RESULT_DENIED
    hb = client.of_type("HEARTBEAT")[-1]
    assert hb.custom_mode == FlightMode.LAND.custom_mode and hb.base_mode & 128
    run(veh, 4.0 / 0.7 + 1.0, client)
    assert veh.commander.landed_state == LandedState.ON_GROUND and veh.commander.armed
    run(veh, 2.5, client)  # COM_DISARM_LAND = 2 s
    assert not veh.commander.armed and veh.commander.events.auto_disarms == 1
    assert client.of_type("EXTENDED_SYS_STATE")[-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND


def test_offboard_needs_setpoints_and_fails_safe_to_hold(setup):
    veh, client, _ = setup
    set_offboard = (mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    client.command(*set_offboard)
    run(veh, 0.01, client)
    assert client.acks(mav.MAV_CMD_DO_SET_MODE) == [mav.MAV_RESULT_TEMPORARILY_REJECTED]
    mask = 0b0000_1101_1111_1000  # position + yaw

    def stream(seconds, north):
        for _ in range(int(seconds / 0.05)):
            client.send(mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, north, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0))
            run(veh, 0.05, client)

    stream(0.2, 0.0)
    client.command(*set_offboard)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    stream(4.0, 2.0)
    assert client.acks(mav.MAV_CMD_DO_SET_MODE)[-1] == 0 and veh.commander.mode == FlightMode.OFFBOARD
    assert np.allclose(veh.state.position_ned_m, [2.0, 0.0, -3.0], atol=0.05)
    run(veh, 0.9, client)  # < COM_OF_LOSS_T = 1 s: still offboard
    assert veh.commander.mode == FlightMode.OFFBOARD
    run(veh, 0.3, client)
    assert veh.commander.mode == FlightMode.HOLD and veh.commander.events.offboard_failsafes == 1
    run(veh, 1.0, client)
    assert np.allclose(veh.state.position_ned_m, [2.0, 0.0, -3.0], atol=0.05)  # holds where it was
    assert FlightMode.from_custom_mode(client.of_type("HEARTBEAT")[-1].custom_mode) == FlightMode.HOLD


def test_attitude_rates_and_actuator_offboard_setpoints_reach_the_backend(setup):
    veh, client, backend = setup
    q = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]
    client.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0, 0, 0, 0.6))
    run(veh, 0.01, client)
    sp = veh.commander._offboard_sp
    assert sp.thrust == pytest.approx(0.6) and np.allclose(sp.q_wxyz, q)
    client.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.4))
    run(veh, 0.01, client)
    sp = veh.commander._offboard_sp
    assert np.allclose(sp.rates_frd_radps, [0.1, -0.2, 0.3]) and sp.thrust == pytest.approx(0.4)
    client.send(mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.1, 0.2, 0.3, 0.4, 0, 0, 0, 0]))
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 6)
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.2, client)
    assert veh.commander.mode == FlightMode.OFFBOARD
    assert np.allclose(backend.s.motor_commands, [0.1, 0.2, 0.3, 0.4], atol=1e-6)
    aos = client.of_type("ACTUATOR_OUTPUT_STATUS")[-1]
    assert np.allclose(aos.actuator[:4], [1100, 1200, 1300, 1400], atol=0.01)  # 1000 + 1000 * command


def test_offboard_type_masks_and_frames():
    from px4mix.mavlink import offboard
    from px4mix.mavlink.modes import OffboardControl

    vel_only = 0b0000_1101_1100_0111  # ignore position, accel, yaw, yaw rate
    m = mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, mav.MAV_FRAME_BODY_NED, vel_only,
                                                          0, 0, 0, 1.0, 0.0, 0.5, 0, 0, 0, 0, 0)
    sp, control = offboard.position_target(m, yaw_now_rad=math.pi / 2)  # facing east
    assert control == OffboardControl.VELOCITY and all(math.isnan(p) for p in sp.position_ned_m)
    assert np.allclose(sp.velocity_ned_mps, [0.0, 1.0, 0.5], atol=1e-12)  # body-forward = east
    assert math.isnan(sp.yaw_rad)
    m.coordinate_frame = mav.MAV_FRAME_GLOBAL_INT
    assert offboard.position_target(m, 0.0) is None  # unsupported frame: ignored
    m = mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b0000_1111_1111_1111, 0, 0, 0, 0, 0, 0, 0,
                                                          0, 0, 0, 0)
    assert offboard.position_target(m, 0.0) is None  # nothing controlled
    q0 = mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
    assert offboard.attitude_target(q0) is None  # zero quaternion
    act = mav.MAVLink_set_actuator_control_target_message(0, 1, 1, 1, [0.5] * 8)
    assert offboard.actuator_target(act, 4) is None  # group 1 is not motors


def test_command_int_takeoff_uses_z_as_amsl_altitude(setup):
    veh, client, _ = setup
    client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.send(mav.MAVLink_command_int_message(1, 1, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_TAKEOFF, 0, 0,
                                                0, 0, 0, math.nan, 0, 0, 488.0 + 3.0))
    run(veh, 4.0, client)
    assert client.acks(mav.MAV_CMD_NAV_TAKEOFF) == [0]
    assert veh.state.position_ned_m[2] == pytest.approx(-3.0, abs=0.2)
