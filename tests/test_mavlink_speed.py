"""The lockstep speed-ups keep the wire and the schedule exactly as before (issue 13, session 3).

* ``frame_v2`` (the vehicle packs a message's payload once and frames it per link) writes the bytes pymavlink's
  own ``MAVLink.send`` writes, sequence numbers included, for every telemetry message of a flying vehicle;
* the telemetry's Python-float geodesy / Euler / body-frame helpers agree with px4mix.frames;
* ``StreamTable.due`` with its "nothing due before" shortcut returns what the plain scan returns, tick for tick,
  while intervals change.
"""

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.frames import euler_from_quat, local_ned_to_geodetic, rotate_ned_to_frd
from px4mix.mavlink import telemetry as T
from px4mix.mavlink.backend import PositionSetpoint
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.streams import DEFAULT_RATES_HZ, StreamTable
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle, frame_v2
from px4mix.vehicle import preset


class _Sink:
    def write(self, data):
        self.last = bytes(data)


def test_frames_equal_pymavlink_byte_for_byte_across_sequence_wrap():
    backend = SimBackend(preset("sih_quadx"))
    veh = MavlinkVehicle(backend, [memory_link_pair()[0]])
    backend.set_armed(True)
    backend.set_setpoint(PositionSetpoint((3.0, -2.0, -4.0), (1.0, 0.5, -0.5), 0.7))
    for _ in range(100):
        backend.step(0.004)
    state = backend.state()
    state.armed = True
    msgs = [veh.telemetry.build(i, state) for i in veh.telemetry.builders if i != mav.MAVLINK_MSG_ID_MISSION_CURRENT]
    msgs += [mav.MAVLink_statustext_message(4, b"Failsafe: Connection to ground station lost", 0, 0),
             mav.MAVLink_command_ack_message(400, 4, 0, 0, 255, 190),
             mav.MAVLink_param_value_message(b"MPC_XY_P", 0.95, 9, 321, 7),
             mav.MAVLink_mission_count_message(0, 0, 0, 0)]  # all-zero payload: one byte kept
    assert len(msgs) >= 18 and all(m is not None for m in msgs)
    sink = _Sink()
    ref = mav.MAVLink(sink, srcSystem=1, srcComponent=1)
    fast = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(300):  # > 255: the sequence number wraps
        m = msgs[k % len(msgs)]
        ref.send(m)
        assert frame_v2(fast, m) == sink.last, m.get_type()
    assert fast.seq == ref.seq and fast.total_bytes_sent == ref.total_bytes_sent
    # and pymavlink parses them back to the same fields
    dec = mav.MAVLink(None)
    back = dec.parse_buffer(frame_v2(fast, msgs[0]))
    ref.send(msgs[0])
    assert back[0].to_dict() == mav.MAVLink(None).parse_buffer(sink.last)[0].to_dict()


def test_telemetry_float_helpers_agree_with_frames():
    rng = np.random.default_rng(7)
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        ned = rng.normal(size=3) * rng.choice([0.0, 1.0, 300.0, 2e4])
        np.testing.assert_allclose(T._euler(q), euler_from_quat(q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(T._ned_to_frd(q, T.MAG_NED_GAUSS), rotate_ned_to_frd(q, T.MAG_NED_GAUSS),
                                   rtol=0, atol=1e-15)
        want = [float(v) for v in local_ned_to_geodetic(ned, T.HOME_LAT_DEG, T.HOME_LON_DEG, T.HOME_ALT_AMSL_M)]
        got = T._geodetic(*ned)
        assert abs(got[0] - want[0]) < 1e-12 and abs(got[1] - want[1]) < 1e-12 and abs(got[2] - want[2]) < 1e-9


def _due_reference(interval_s, next_due, t_s):
    out = []
    for msg_id, iv in interval_s.items():
        if iv <= 0:
            continue
        nd = next_due.get(msg_id)
        if nd is None or t_s + 1e-9 >= nd:
            out.append(msg_id)
            nxt = (nd if nd is not None else t_s) + iv
            next_due[msg_id] = nxt if nxt > t_s else t_s + iv
    return out


def test_stream_schedule_is_the_plain_scan_tick_for_tick():
    rng = np.random.default_rng(3)
    st = StreamTable()
    ref_iv, ref_next = dict(st.interval_s), {}
    ids = list(DEFAULT_RATES_HZ)
    sent = 0
    for k in range(20000):  # 80 s at 250 Hz with a stall and interval changes on the way
        t = k * 0.004 + (1.5 if k > 12000 else 0.0)
        if k % 997 == 0:
            msg_id = int(rng.choice(ids))
            us = float(rng.choice([-1.0, 0.0, 1e4, 2.5e5, 1e6, 1e3]))
            assert st.set_interval_us(msg_id, us)
            ref_iv[msg_id] = 0.0 if us < 0 else (1.0 / DEFAULT_RATES_HZ[msg_id] if us == 0 else max(us * 1e-6, 1 / 500))
            ref_next.pop(msg_id, None)
        got = st.due(t)
        assert got == _due_reference(ref_iv, ref_next, t), (k, t)
        sent += len(got)
    assert sent > 20000  # the streams really ran (some are switched off on the way)
    assert math.isfinite(st._soonest)


def test_udp_coalescing_keeps_every_frame_in_order_within_the_mtu():
    import socket

    from px4mix.mavlink.transport import COALESCE_MAX_BYTES, UdpLink

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    rx2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx2.bind(("127.0.0.1", 0))
    rx2.settimeout(2.0)
    link = UdpLink("t", remote=rx.getsockname()).open()
    link.coalesce = True
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [frame_v2(enc, mav.MAVLink_statustext_message(6, f"message {k}".encode(), 0, 0)) for k in range(40)]
    for k, f in enumerate(frames):  # frame 20 goes to a second peer: the run to the first peer is cut there
        link.send(f, rx2.getsockname() if k == 20 else None)
    assert link.stats.tx_packets < 10  # held back and coalesced (40 frames of ~60 bytes)
    link.flush()
    datagrams = []
    while True:
        try:
            datagrams.append(rx.recv(65535))
        except socket.timeout:
            break
        if sum(len(d) for d in datagrams) >= sum(len(f) for k, f in enumerate(frames) if k != 20):
            break
    assert rx2.recv(65535) == frames[20]
    assert all(len(d) <= COALESCE_MAX_BYTES for d in datagrams) and 2 <= len(datagrams) < 40
    dec = mav.MAVLink(None)
    got = [m.text for d in datagrams for m in dec.parse_buffer(d)]
    assert got == [f"message {k}" for k in range(40) if k != 20]
    assert link.stats.tx_packets == len(datagrams) + 1
    link.close()
    rx.close()
    rx2.close()
