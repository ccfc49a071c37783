"""Malformed input, fuzzing, signing: the vehicle loop never crashes or stalls and keeps answering valid traffic."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.signing import MessageSigner, SignatureVerdict, compute_signature, key_from_passphrase
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle
from px4mix.vehicle import preset
from test_mavlink_support import Client, KinematicBackend, run


def _valid_messages():
    nan = math.nan
    return [
        mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, nan, nan, nan, nan, nan, nan),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, nan, nan, nan, nan, nan, nan, nan),
        mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_param_request_read_message(1, 1, b"THR_MDL_FAC", -1),
        mav.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 0.95, 9),
        mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        mav.MAVLink_timesync_message(0, 123),
    ]


def _extreme_messages():
    """Valid frames carrying NaN, inf, huge and negative values in every field a handler reads."""
    out = []
    for v in (math.nan, math.inf, -math.inf, 1e38, -1e38, -1.0, 65536.0):
        for cmd in (512, 520, 511, 510, 400, 176, 22, 21, 31000):
            out.append(mav.MAVLink_command_long_message(1, 1, cmd, 0, v, v, v, v, v, v, v))
            out.append(mav.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, v, v, v, v, -2**31, 2**31 - 1, v))
        out.append(mav.MAVLink_param_set_message(1, 1, b"THR_MDL_FAC", v, 9))
        out.append(mav.MAVLink_param_set_message(1, 1, b"MC_AIRMODE", v, 6))
        out.append(mav.MAVLink_param_request_read_message(1, 1, b"\xff\xfe", 32767))
        out.append(mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, v, v, v, v, v, v, 0, 0, 0, v, 0))
        out.append(mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, [v, v, v, v], v, v, v, v))
        out.append(mav.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], v, v, v, v))
        out.append(mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [v] * 8))
    return out


def _check_alive(veh, client):
    """After abuse, a valid request is still answered within one tick."""
    client.received.clear()
    client.send(mav.MAVLink_param_request_read_message(1, 1, b"SIH_MASS", -1))
    client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    run(veh, 0.004, client)
    assert [p.param_id for p in client.of_type("PARAM_VALUE")] == ["SIH_MASS"]
    assert client.acks(mav.MAV_CMD_REQUEST_MESSAGE) == [0] and client.of_type("AUTOPILOT_VERSION")


def test_extreme_field_values_never_crash_and_every_command_is_answered():
    a, b = memory_link_pair()
    veh = MavlinkVehicle(SimBackend(preset("sih_quadx")), [a])
    client = Client(b)
    msgs = _extreme_messages()
    for m in msgs:
        client.send(m)
        run(veh, 0.004, client)
    n_cmds = sum(1 for m in msgs if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"))
    assert len(client.of_type("COMMAND_ACK")) == n_cmds  # one ACK per command, never silence
    assert all(np.all(np.isfinite(veh.state.position_ned_m)) for _ in [0])
    assert 0.0 <= veh.params["THR_MDL_FAC"] <= 1.0 and veh.params["MC_AIRMODE"] in (0, 1, 2)
    _check_alive(veh, client)


def test_bounded_fuzz_random_and_mutated_packets():
    """3000 datagrams: random bytes, truncated / bit-flipped / spliced / id-changed valid frames, valid frames."""
    rng = random.Random(1234)
    a, b = memory_link_pair(capacity=100000)
    veh = MavlinkVehicle(SimBackend(preset("sih_quadx")), [a])
    client = Client(b)
    valid = [client.pack(m) for m in _valid_messages()]
    kinds = {"random": 0, "truncated": 0, "flipped": 0, "spliced": 0, "unknown_id": 0, "valid": 0, "empty": 0}
    for i in range(3000):
        k = rng.choice(list(kinds))
        kinds[k] += 1
        frame = bytearray(rng.choice(valid))
        if k == "random":
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
        elif k == "truncated":
            data = bytes(frame[: rng.randint(1, len(frame) - 1)])
        elif k == "flipped":
            j = rng.randrange(1, len(frame))
            frame[j] ^= 1 << rng.randrange(8)
            data = bytes(frame)
        elif k == "spliced":
            other = rng.choice(valid)
            data = bytes(frame[: rng.randint(1, len(frame))]) + other + bytes(rng.getrandbits(8) for _ in range(5))
        elif k == "unknown_id":
            frame[7:10] = rng.randrange(20000, 1 << 24).to_bytes(3, "little")
            data = bytes(frame)
        elif k == "empty":
            data = b""
        else:
            data = bytes(frame)
        client.link.send(data)
        if i % 10 == 0:
            run(veh, 0.004, client)
    run(veh, 0.1, client)
    s = veh.stats
    assert s.datagrams == 3000
    assert s.bad_data > kinds["flipped"] // 2 and s.unknown_ids > 0
    assert s.internal_errors == 0
    assert len(client.of_type("HEARTBEAT")) >= 1  # telemetry kept flowing (>= 1.3 s simulated)
    _check_alive(veh, client)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=0, max_size=280), min_size=1, max_size=8))
def test_hypothesis_any_bytes_are_survived(datagrams):
    a, b = memory_link_pair()
    veh = MavlinkVehicle(KinematicBackend(), [a])
    for d in datagrams:
        b.send(d)
    veh.tick(0.0, 0.004)
    assert veh.stats.datagrams == len(datagrams) and veh.stats.internal_errors == 0


def test_receive_budget_bounds_a_flood_per_tick():
    a, b = memory_link_pair(capacity=100000)
    veh = MavlinkVehicle(KinematicBackend(), [a], rx_budget=64)
    client = Client(b)
    pkt = client.pack(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    for _ in range(1000):
        b.send(pkt)
    veh.tick(0.0, 0.004)
    assert veh.stats.datagrams == 64 and veh.stats.rx_deferred_ticks == 1  # the rest waits for later ticks
    run(veh, 0.1, client)
    assert veh.stats.datagrams == 1000 and len(client.acks(mav.MAV_CMD_REQUEST_MESSAGE)) == 1000


# --- signing -------------------------------------------------------------------------------------------------

KEY = key_from_passphrase("px4mix test key")


def _signed_client(link, key, link_id=3):
    c = Client(link)
    c.out.signing.secret_key = key
    c.out.signing.link_id = link_id
    c.out.signing.timestamp = MessageSigner(key)._timestamp
    c.out.signing.sign_outgoing = True
    return c


def test_signing_rejects_unsigned_wrong_key_and_replay_and_signs_outgoing():
    a, b = memory_link_pair()
    veh = MavlinkVehicle(KinematicBackend(), [a], signer=MessageSigner(KEY))
    plain = Client(b)
    plain.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    wrong = _signed_client(b, key_from_passphrase("not the key"))
    wrong.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(veh, 0.01, plain)
    assert not veh.commander.armed and plain.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == []
    st_ = veh.signer.stats
    assert (st_.unsigned_rejected, st_.bad_signature_rejected) == (1, 1)

    good = _signed_client(b, KEY)
    frame = good.pack(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    b.send(frame)
    run(veh, 0.01, plain)
    assert veh.commander.armed and plain.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [0]
    b.send(frame)  # the same signed frame again: a replay
    run(veh, 0.01, plain)
    assert st_.replay_rejected == 1 and len(plain.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM)) == 1
    assert veh.stats.signing_rejected == 3

    # everything the vehicle sent is signed with the key
    raw = []
    a2, b2 = memory_link_pair()
    veh2 = MavlinkVehicle(KinematicBackend(), [a2], signer=MessageSigner(KEY))
    veh2.tick(0.0, 0.004)
    raw = [d for d, _ in b2.recv(1000)]
    assert raw and all(d[2] & 0x01 for d in raw)
    assert all(compute_signature(KEY, d[:-6]) == d[-6:] for d in raw)


def test_signature_verdicts_directly():
    s = MessageSigner(KEY)
    c = _signed_client(memory_link_pair()[1], KEY)
    frame = c.pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert s.verify(frame, 0, 255, 190) == SignatureVerdict.VALID
    assert s.verify(frame, 0, 255, 190) == SignatureVerdict.REPLAYED
    forged = bytearray(frame)
    forged[-7] ^= 0xFF  # timestamp byte changed: signature no longer matches
    assert s.verify(bytes(forged), 0, 255, 190) == SignatureVerdict.BAD_SIGNATURE
    unsigned = Client(memory_link_pair()[1]).pack(mav.MAVLink_radio_status_message(0, 0, 0, 0, 0, 0, 0))
    assert s.verify(unsigned, 109, 255, 190) == SignatureVerdict.WHITELISTED  # RADIO_STATUS, as PX4 allows
    with pytest.raises(Exception, match="32 bytes"):
        MessageSigner(b"short")
