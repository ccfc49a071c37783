"""The hostile MAVLink sender of the serve campaign (runs in its own process; see tools/fuzz/serve.py).

Blocks of one category each, seeded: steady blocks at ``steady_rate`` packets/s, flood blocks (one message the
vehicle parses, as fast as ``flood_rate`` allows). The first half of the packets goes to a vehicle without
signing, the second half after ``signing_on`` is set (the vehicle then requires the shared key).
Nothing here is a valid command for the vehicle: valid-looking commands go to other system ids, are unsigned
or badly signed once signing is on, or are replays of the client's own stream (sysid 255, link 1) with
timestamps older than the client's; NaN/inf fields make the rest invalid. So the mission the client flies is
disturbed only if the vehicle mishandles bad input.
"""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")

NAN, INF = math.nan, math.inf


def _enc(sysid=250, compid=190, key: bytes | None = None, link_id: int = 7, ts: int | None = None):
    from pymavlink.dialects.v20 import common as mav

    from px4mix.mavlink.signing import signing_timestamp_now

    e = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        e.signing.secret_key = key
        e.signing.link_id = link_id
        e.signing.timestamp = ts if ts is not None else signing_timestamp_now()
        e.signing.sign_outgoing = True
    return e


def _pack(enc, msg) -> bytes:
    return bytes(msg.pack(enc))


def _hostile_msgs(rng, mav, target: int):
    """Messages the vehicle parses with NaN/inf in float fields and limits in ints (invalid for the vehicle)."""
    v = rng.choice((NAN, INF, -INF))
    # not NAV_LAND / NAV_TAKEOFF: MAVLink reads NaN there as "use the default", so those would be valid commands
    c = rng.choice((mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                    mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 65535, 0, 31000))
    return rng.choice((
        lambda: mav.MAVLink_command_long_message(target, 1, c, rng.randrange(256), v, v, v, v, v, v, v),
        lambda: mav.MAVLink_command_int_message(target, 1, rng.choice((0, 1, 255)), c, 0, 0, v, v, v, v,
                                                rng.choice((-2**31, 2**31 - 1)), rng.choice((-2**31, 2**31 - 1)), v),
        lambda: mav.MAVLink_param_set_message(target, 1, rng.choice((b"MPC_XY_P", b"SIH_MASS", b"\xff" * 16, b"")),
                                              v, rng.randrange(256)),
        lambda: mav.MAVLink_param_request_read_message(target, 1, rng.choice((b"\xff\xfe", b"", b"X" * 16)),
                                                       rng.choice((-32768, 32767, 65535 // 2))),
        lambda: mav.MAVLink_set_position_target_local_ned_message(0, target, 1, rng.randrange(256), 0, v, v, v, v, v,
                                                                  v, v, v, v, v, v),
        lambda: mav.MAVLink_set_attitude_target_message(0, target, 1, rng.randrange(256), [v, v, v, v], v, v, v, v),
        # group 0 (motors) is left out: NaN there is PX4's "motor off", a valid command, not bad input
        lambda: mav.MAVLink_set_actuator_control_target_message(0, rng.randrange(1, 256), target, 1, [v] * 8),
        lambda: mav.MAVLink_timesync_message(rng.choice((-2**63, 2**63 - 1, 0)), rng.choice((-2**63, 2**63 - 1))),
        lambda: mav.MAVLink_heartbeat_message(255, 255, 255, 2**32 - 1, 255, 255),
    ))()


def _valid_cmds(mav, target: int):
    """Real commands (they would disturb the flight if obeyed): only ever sent so that they must be refused."""
    return [mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
            mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_NAV_LAND, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN),
            mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0),
            mav.MAVLink_param_set_message(target, 1, b"MPC_XY_P", 0.0, 9),
            mav.MAVLink_set_position_target_local_ned_message(0, target, 1, 1, 0b0000_1111_1111_1000, 50, 50, -30,
                                                              0, 0, 0, 0, 0, 0, 0, 0),
            mav.MAVLink_set_attitude_target_message(0, target, 1, 7, [0.7071, 0.7071, 0, 0], 0, 0, 0, 1.0)]


FLOOD_KINDS = ("heartbeat", "param_request_list", "param_request_read", "request_message", "timesync",
               "unknown_command", "mission_request_list", "set_position_target_other", "garbage")


def _flood_pool(rng, mav, kind: str, signed_key: bytes | None, n: int = 400) -> list[bytes]:
    enc = _enc(key=signed_key) if signed_key is not None else _enc()
    make = {
        "heartbeat": lambda: mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        "param_request_list": lambda: mav.MAVLink_param_request_list_message(1, 1),
        "param_request_read": lambda: mav.MAVLink_param_request_read_message(1, 1, b"SIH_MASS", -1),
        "request_message": lambda: mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0,
                                                                    0, 0, 0, 0),
        "timesync": lambda: mav.MAVLink_timesync_message(0, rng.getrandbits(62)),
        "unknown_command": lambda: mav.MAVLink_command_long_message(1, 1, 31010 + rng.randrange(10), 0, 0, 0, 0, 0, 0,
                                                                    0, 0),
        "mission_request_list": lambda: mav.MAVLink_mission_request_list_message(1, 1, 0),
        "set_position_target_other": lambda: mav.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, 1, 0, 1, 1, -1, 0, 0, 0, 0, 0, 0, 0, 0),
    }
    if kind == "garbage":
        return [rng.randbytes(rng.randrange(1, 280)) for _ in range(n)]
    return [_pack(enc, make[kind]()) for _ in range(n)]


def _steady_packet(rng, mav, kind: str, key: bytes, signing: bool, state: dict) -> bytes:
    from tools.fuzz.mutate import hostile_payload, mavlink2_frame

    if kind == "random_bytes":
        b = rng.randbytes(rng.randrange(1, 300))
        return (bytes([rng.choice((0xFD, 0xFE))]) + b) if rng.random() < 0.5 else b
    if kind == "garbled_frame":
        b = bytearray(_pack(_enc(), _hostile_msgs(rng, mav, 1)))
        for _ in range(rng.choice((1, 2, 8))):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b[: rng.randrange(1, len(b) + 1)] if rng.random() < 0.3 else b)
    if kind == "hostile_fields":  # CRC-valid, addressed to the vehicle, invalid values; signed with the key later
        return _pack(_enc(key=key if signing else None), _hostile_msgs(rng, mav, rng.choice((1, 0))))
    if kind == "hostile_payload":  # raw CRC-valid frames of parsed ids: limit ints, NaN/inf floats (never finite:
        mid = rng.choice((76, 75, 23, 20, 21, 84, 82, 111, 0, 43))  # a finite setpoint is a valid command;
        # not SET_ACTUATOR_CONTROL_TARGET (139): NaN controls in group 0 are PX4's "motor off", a valid command)
        return mavlink2_frame(mid, hostile_payload(rng, mid, finite_floats=False), sysid=250, compid=190,
                              seq=rng.randrange(256))
    if kind == "wrong_target":
        msg = rng.choice(_valid_cmds(mav, rng.choice((2, 3, 42, 254, 255))))
        return _pack(_enc(key=key if signing else None), msg)
    if kind == "unknown_ids":
        return mavlink2_frame(rng.choice((12345, 60000, 2**24 - 1, 399, 9000)), rng.randbytes(rng.randrange(0, 255)))
    # signing-on categories: valid commands to the vehicle that must be refused
    msg = rng.choice(_valid_cmds(mav, 1))
    if kind == "unsigned":
        return _pack(_enc(), msg)
    if kind == "wrong_key":
        return _pack(_enc(key=bytes(32 - len(b"wrong")) + b"wrong"), msg)
    if kind == "bad_signature":
        b = bytearray(_pack(_enc(key=key), msg))
        b[-1 - rng.randrange(6)] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == "replayed":  # the client's stream (255/190, link 1) with timestamps from before the attack began
        enc = state.setdefault("replay_enc", _enc(255, 190, key, link_id=1, ts=state["t_start_ts"] - 10_000_000))
        return _pack(enc, msg)
    if kind == "replayed_duplicate":  # one signed frame of the attacker's own stream, sent again and again
        if "dup" not in state:
            state["dup"] = _pack(_enc(249, 190, key, link_id=9), mav.MAVLink_param_request_read_message(1, 1, b"SIH_MASS", -1))
        return state["dup"]
    raise ValueError(kind)


STEADY_OPEN = ("random_bytes", "garbled_frame", "hostile_fields", "hostile_payload", "wrong_target", "unknown_ids")
STEADY_SIGNED = STEADY_OPEN + ("unsigned", "wrong_key", "bad_signature", "replayed", "replayed_duplicate")


def plan_blocks(rng, n_packets: int, flood_share: float):
    """(signed half?, category, packets, flood?) blocks adding up to ``n_packets``."""
    blocks = []
    for half in (False, True):
        budget = n_packets // 2 if not half else n_packets - n_packets // 2
        flood_budget = int(budget * flood_share)
        steady = list(STEADY_SIGNED if half else STEADY_OPEN)
        floods = list(FLOOD_KINDS)
        seq = []
        while budget > 0:
            if flood_budget > 0 and (len(seq) % 3 == 2):
                k = min(flood_budget, budget, 20_000)
                seq.append((half, floods[len(seq) % len(floods)], k, True))
                flood_budget -= k
            else:
                k = min(budget - flood_budget, 6_000) if budget > flood_budget else min(budget, 20_000)
                flood = budget <= flood_budget
                seq.append((half, rng.choice(floods) if flood else rng.choice(steady), k, flood))
                if flood:
                    flood_budget -= k
            budget -= k
        blocks += seq
    return blocks


def attacker_main(vehicle_addr, client_addr, seed: int, n_packets: int, key: bytes, steady_rate: float,
                  flood_rate: float, flood_share: float, max_s: float, signing_on, q) -> None:
    from pymavlink.dialects.v20 import common as mav

    from px4mix.mavlink.signing import signing_timestamp_now

    rng = random.Random(f"serve:{seed}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    time.sleep(3.0)  # let the client connect and arm before the first block
    state = {"t_start_ts": signing_timestamp_now()}
    blocks_out, by_cat, sent = [], {}, 0
    t_begin = time.time()
    for half, kind, count, flood in plan_blocks(rng, n_packets, flood_share):
        if time.time() - t_begin > max_s:
            break
        if half and not signing_on.is_set():
            signing_on.set()
            time.sleep(1.0)  # the vehicle and client switch to signed traffic
        rate = flood_rate if flood else steady_rate
        pool = _flood_pool(rng, mav, kind, key if half and rng.random() < 0.5 else None) if flood else None
        t0 = time.time()
        n = 0
        while n < count:
            batch = min(count - n, max(1, int(rate / 200)))
            for _ in range(batch):
                pkt = pool[(n) % len(pool)] if flood else _steady_packet(rng, mav, kind, key, half, state)
                try:
                    sock.sendto(pkt, vehicle_addr)
                except (BlockingIOError, OSError):
                    pass
                n += 1
            due = t0 + n / rate
            while True:  # drain what the vehicle sends back (it learned our address), then pace
                try:
                    sock.recv(65535)
                except (BlockingIOError, OSError):
                    break
            delay = due - time.time()
            if delay > 0:
                time.sleep(delay)
        t1 = time.time()
        sent += n
        by_cat[kind] = by_cat.get(kind, 0) + n
        blocks_out.append({"kind": kind, "signed_half": half, "flood": flood, "packets": n, "t0": t0, "t1": t1,
                           "rate": round(n / max(t1 - t0, 1e-6))})
    if not signing_on.is_set():
        signing_on.set()
    time.sleep(2.0)
    q.put({"sent": sent, "by_category": by_cat, "blocks": blocks_out, "seconds": time.time() - t_begin})
    sock.close()


class Attacker:
    """The same schedule as ``attacker_main``, driven by the vehicle loop's simulated time (lockstep mode):
    ``tick(t_s, dt_s, signing_on)`` sends the packets due by the end of this tick."""

    def __init__(self, vehicle_addr, seed: int, n_packets: int, key: bytes, steady_rate: float, flood_rate: float,
                 flood_share: float, start_s: float = 3.0):
        from pymavlink.dialects.v20 import common as mav

        from px4mix.mavlink.signing import signing_timestamp_now

        self.mav = mav
        self.rng = random.Random(f"serve:{seed}")
        self.addr = vehicle_addr
        self.key = key
        self.rates = (steady_rate, flood_rate)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.plan = plan_blocks(self.rng, n_packets, flood_share)
        self.state = {"t_start_ts": signing_timestamp_now()}
        self.start_s = start_s
        self.bi = 0
        self.block_t0 = None
        self.in_block = 0
        self.pool = None
        self.signing = False
        self.resume_t = 0.0
        self.sent = 0
        self.by_cat: dict[str, int] = {}
        self.blocks: list[dict] = []
        self.done = False
        self.done_t = 0.0
        self.send_errors = 0

    def tick(self, t_s: float, dt_s: float, signing_on) -> None:
        if self.done or t_s < max(self.start_s, self.resume_t):
            return
        if self.bi >= len(self.plan):
            self.done, self.done_t = True, t_s
            self.sock.close()
            return
        half, kind, count, flood = self.plan[self.bi]
        if half and not self.signing:
            self.signing = True
            signing_on(t_s)
            self.resume_t = t_s + 1.0  # the client's signed stream is established before signed-half blocks
            return
        if self.block_t0 is None:
            self.block_t0, self.wall0 = t_s, time.time()
            self.pool = _flood_pool(self.rng, self.mav, kind, self.key if half and self.rng.random() < 0.5 else None) \
                if flood else None
        rate = self.rates[1] if flood else self.rates[0]
        due = min(count, int(round((t_s + dt_s - self.block_t0) * rate)))
        while self.in_block < due:
            pkt = self.pool[self.in_block % len(self.pool)] if flood else \
                _steady_packet(self.rng, self.mav, kind, self.key, half, self.state)
            try:
                self.sock.sendto(pkt, self.addr)
            except (BlockingIOError, OSError):
                self.send_errors += 1
            self.in_block += 1
        while True:  # what the vehicle sends back to us (it learned our address)
            try:
                self.sock.recv(65535)
            except (BlockingIOError, OSError):
                break
        if self.in_block >= count:
            self.sent += count
            self.by_cat[kind] = self.by_cat.get(kind, 0) + count
            self.blocks.append({"kind": kind, "signed_half": half, "flood": flood, "packets": count,
                                "t0": self.block_t0, "t1": t_s + dt_s, "wall_s": round(time.time() - self.wall0, 3)})
            self.bi += 1
            self.block_t0, self.in_block = None, 0

    def result(self) -> dict:
        return {"sent": self.sent, "by_category": self.by_cat, "blocks": self.blocks, "send_errors": self.send_errors}
