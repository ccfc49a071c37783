"""Benchmarks of the MAVLink vehicle (BENCHMARKS.md, ## mavlink).

  python tools/bench_mavlink.py realtime --duration 60 [--flood-hz 1000]   deadline misses of the 250 Hz loop
  python tools/bench_mavlink.py lockstep --duration 30                      speed with MAVLink on vs backend alone
  python tools/bench_mavlink.py latency --n 200                             command -> ACK / heartbeat latency
  python tools/bench_mavlink.py mission [--profile F]                       lockstep speed flying a mission
  python tools/bench_mavlink.py mission-inprocess [--profile F]             the same flight over in-memory links:
        CPU per simulated second and a digest of the recorded trace (compare code versions at any machine load)

The vehicle loop runs in this process; clients (telemetry counter, latency probe, flooder) run in separate
processes so they do not share the interpreter lock with the loop. All traffic is UDP on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _client(listen_port: int, duration_s: float, out_q, takeoff: bool, probe_every_s: float = 0.0) -> None:
    """Counts telemetry by type; optionally arms + takes off; optionally probes command latency."""
    from pymavlink.dialects.v20 import common as mav

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", listen_port))
    sock.settimeout(0.01)

    class W:
        addr = None

        def write(self, d):
            if self.addr:
                sock.sendto(bytes(d), self.addr)

    w = W()
    enc = mav.MAVLink(w, srcSystem=255, srcComponent=190)
    dec = mav.MAVLink(None)
    dec.robust_parsing = True
    counts: dict[str, int] = {}
    first_t = {}
    last_t = {}
    lat_ack, lat_mode = [], []
    pending = {}
    mode_pending = None
    t_end = time.perf_counter() + duration_s
    took_off = False
    next_probe = time.perf_counter() + 3.0
    toggle = False
    while time.perf_counter() < t_end:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            data = None
        now = time.perf_counter()
        if data:
            w.addr = w.addr or addr
            for m in dec.parse_buffer(data) or []:
                t = m.get_type()
                counts[t] = counts.get(t, 0) + 1
                first_t.setdefault(t, now)
                last_t[t] = now
                if t == "COMMAND_ACK" and m.command in pending:
                    lat_ack.append(now - pending.pop(m.command))
                if t == "HEARTBEAT" and mode_pending is not None and m.custom_mode == mode_pending[0]:
                    lat_mode.append(now - mode_pending[1])
                    mode_pending = None
            dec.buf, dec.buf_index = bytearray(), 0
        if takeoff and not took_off and w.addr:
            enc.send(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            enc.send(mav.MAVLink_command_long_message(1, 1, 22, 0, *([math.nan] * 7)))
            took_off = True
        if probe_every_s > 0 and w.addr and now >= next_probe:
            next_probe = now + probe_every_s
            if toggle:  # mode change: HOLD (4|3<<8) <-> POSCTL (3), heartbeat shows it
                mode = (4 << 16) | (3 << 24) if counts.get("_mode", 0) % 2 else (3 << 16)
                counts["_mode"] = counts.get("_mode", 0) + 1
                enc.send(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, (mode >> 16) & 0xFF, (mode >> 24) & 0xFF,
                                                          0, 0, 0, 0))
                mode_pending = (mode, now)
            else:
                enc.send(mav.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
                pending[512] = now
            toggle = not toggle
    rates = {t: (counts[t] - 1) / (last_t[t] - first_t[t]) for t in counts
             if not t.startswith("_") and counts[t] > 2 and last_t[t] > first_t[t]}
    out_q.put({"counts": counts, "rates_hz": rates, "lat_ack_s": lat_ack, "lat_mode_s": lat_mode})


def _flooder(vehicle_port: int, rate_hz: float, start_after_s: float, duration_s: float, out_q) -> None:
    from pymavlink.dialects.v20 import common as mav

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class W:
        def write(self, d):
            sock.sendto(bytes(d), ("127.0.0.1", vehicle_port))

    enc = mav.MAVLink(W(), srcSystem=254, srcComponent=190)
    time.sleep(start_after_s)
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < duration_s:
        enc.send(mav.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
        n += 1
        d = t0 + n / rate_hz - time.perf_counter()
        if d > 0:
            time.sleep(d)
    out_q.put({"flood_sent": n, "flood_rate_hz": n / (time.perf_counter() - t0)})


def _links(api_port: int, gcs_port: int):
    from px4mix.mavlink.transport import UdpLink

    links = [UdpLink("api", "127.0.0.1", 0, ("127.0.0.1", api_port)).open()]
    if gcs_port:
        links.append(UdpLink("gcs", "127.0.0.1", 0, ("127.0.0.1", gcs_port)).open())
    return links


def _serve(realtime: bool, speed, duration_s: float, links, physics_rate_hz: float, vehicle: str,
           rt_priority: int | None = None):
    from px4mix.mavlink.server import make_clock, serve
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.sim.scenario import PhysicsConfig
    from px4mix.vehicle import preset

    backend = SimBackend(preset(vehicle), physics=PhysicsConfig(rate_hz=physics_rate_hz))
    return serve(backend, links, clock=make_clock(realtime, speed, rt_priority=rt_priority), duration_s=duration_s)


def bench_realtime(args) -> dict:
    """Two telemetry clients (API link arms and takes off, then hovers), optional flood from a third process."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    api, gcs = _free_port(), _free_port()
    wall = args.duration + 6.0
    procs = [ctx.Process(target=_client, args=(api, wall, q, True)), ctx.Process(target=_client, args=(gcs, wall, q, False))]
    links = _links(api, gcs)
    if args.flood_hz:
        procs.append(ctx.Process(target=_flooder, args=(links[0].bind_port, args.flood_hz, 5.0, args.duration - 6.0, q)))
    for p in procs:
        p.start()
    time.sleep(2.0)  # clients bound and imported
    c0 = time.process_time()
    rep = _serve(True, None, args.duration, links, args.physics_rate, args.vehicle, args.rt_priority)
    cpu = time.process_time() - c0
    results = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(10)
    c = rep.clock
    out = {"mode": "realtime 250 Hz", "rt_priority": args.rt_priority, "duration_s": args.duration, "physics_rate_hz": args.physics_rate,
           "ticks": c.ticks, "missed_deadlines": c.missed_deadlines, "missed_pct": 100 * c.missed_fraction,
           "resyncs": c.resyncs, "loop_cpu_pct": 100 * cpu / c.wall_s, "late_p50_ms": 1e3 * c.late_p50_s, "late_p99_ms": 1e3 * c.late_p99_s,
           "late_max_ms": 1e3 * c.late_max_s, "work_p99_ms": 1e3 * c.work_p99_s, "wall_s": c.wall_s,
           "rx_messages": rep.vehicle.messages, "rx_deferred_ticks": rep.vehicle.rx_deferred_ticks,
           "commands": {f"{k[0]}:{k[1]}": v for k, v in rep.vehicle.command_results.items()}}
    for r in results:
        if "flood_sent" in r:
            out.update(r)
    tel = [r for r in results if "rates_hz" in r]
    out["api_rates_hz"] = {k: round(v, 2) for k, v in sorted(tel[0]["rates_hz"].items())}
    return out


def bench_lockstep(args) -> dict:
    from px4mix.mavlink.backend import PositionSetpoint
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.sim.scenario import PhysicsConfig
    from px4mix.vehicle import preset

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    out = {"mode": "lockstep", "duration_sim_s": args.duration, "physics_rate_hz": args.physics_rate}
    # baseline in the same process: the backend alone, hovering (controller + mixer + plant every tick)
    b = SimBackend(preset(args.vehicle), physics=PhysicsConfig(rate_hz=args.physics_rate))
    b.set_armed(True)
    b.set_setpoint(PositionSetpoint((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), 0.0))
    n = int(min(args.duration, 20.0) / 0.004)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        b.step(0.004)
    out["backend_only_speed_x"] = n * 0.004 / (time.perf_counter() - t0)
    out["backend_only_speed_per_cpu_s"] = n * 0.004 / (time.process_time() - c0)
    api, gcs = _free_port(), _free_port()
    procs = [ctx.Process(target=_client, args=(api, args.duration + 30, q, True)),
             ctx.Process(target=_client, args=(gcs, args.duration + 30, q, False))]
    for p in procs:
        p.start()
    time.sleep(2.0)
    c0 = time.process_time()
    rep = _serve(False, None, args.duration, _links(api, gcs), args.physics_rate, args.vehicle)
    cpu = time.process_time() - c0
    for p in procs:
        p.terminate()
    out["with_mavlink_speed_x"] = rep.clock.speed
    out["with_mavlink_speed_per_cpu_s"] = rep.clock.sim_s / cpu  # what an unloaded core would give
    out["mavlink_overhead_ratio"] = out["backend_only_speed_x"] / rep.clock.speed
    out["telemetry_sent"] = int(sum(rep.vehicle.sent.values()))
    return out


MISSION_NE_M = [(0, 0, 6), (30, 0, 6), None, (30, 25, 6), "loiter", (5, 10, 7), (2, 2, 7), "rtl"]


def _mission_client(listen_port: int, duration_s: float, out_q) -> None:
    """A ground station in its own process: uploads takeoff, 4 waypoints, a speed change, a 3 s loiter and RTL with
    the mission protocol, switches to AUTO.MISSION and arms; then drains telemetry until the vehicle stops."""
    from pymavlink import mavutil

    from px4mix.mavlink.geo import global_from_ned

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{listen_port}", source_system=255, source_component=190)
    conn.wait_heartbeat(timeout=30)
    m = mavutil.mavlink
    items = []
    for seq, it in enumerate(MISSION_NE_M):
        if it is None:
            items.append((m.MAV_CMD_DO_CHANGE_SPEED, m.MAV_FRAME_MISSION, 1, 3.0, 0, 0, 0, 0))
        elif it == "loiter":
            lat, lon, _ = global_from_ned([15, 25, 0])
            items.append((m.MAV_CMD_NAV_LOITER_TIME, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3.0, 0, lat, lon, 6, 0))
        elif it == "rtl":
            items.append((m.MAV_CMD_NAV_RETURN_TO_LAUNCH, m.MAV_FRAME_MISSION, 0, 0, 0, 0, 0, 0))
        else:
            lat, lon, _ = global_from_ned([it[0], it[1], 0])
            cmd = m.MAV_CMD_NAV_TAKEOFF if seq == 0 else m.MAV_CMD_NAV_WAYPOINT
            items.append((cmd, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 1.5, lat, lon, it[2], 0))
    for name, value in (("RTL_RETURN_ALT", 10.0), ("RTL_DESCEND_ALT", 5.0), ("NAV_ACC_RAD", 2.0)):
        conn.mav.param_set_send(1, 1, name.encode(), value, m.MAV_PARAM_TYPE_REAL32)
    conn.mav.mission_count_send(1, 1, len(items), 0)
    t_end = time.perf_counter() + 30
    acked = False
    while time.perf_counter() < t_end and not acked:
        r = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.5)
        if r is None:
            continue
        if r.get_type() == "MISSION_ACK":
            acked = r.type == 0
            break
        cmd, frame, p1, p2, lat, lon, alt, _ = items[r.seq]
        conn.mav.mission_item_int_send(1, 1, r.seq, frame, cmd, int(r.seq == 0), 1, p1, p2, 0, float("nan"),
                                       int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)
    conn.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    reached = []
    seen_armed = False
    t_end = time.perf_counter() + duration_s
    while time.perf_counter() < t_end:
        r = conn.recv_match(blocking=True, timeout=0.5)
        if r is None:
            continue
        if r.get_type() == "MISSION_ITEM_REACHED":
            reached.append(r.seq)
        elif r.get_type() == "HEARTBEAT" and r.get_srcComponent() == 1:
            armed = bool(r.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
            if seen_armed and not armed:
                break  # landed and disarmed after RTL: the flight is over
            seen_armed = seen_armed or armed
    out_q.put({"mission_acked": acked, "items_reached": reached})


def _time_the_flight(state: dict, armed: bool, t_s: float, clock_name: str, clock, stop) -> None:
    """Stamp arming and the disarm after it in simulated time and on ``clock`` (state keys t_armed / t_done and
    <clock_name>_armed / _done); the disarm sets ``stop``."""
    if armed and state["t_armed"] is None:
        state["t_armed"], state[f"{clock_name}_armed"] = t_s, clock()
    if state["t_armed"] is not None and not armed and state["t_done"] is None:
        state["t_done"], state[f"{clock_name}_done"] = t_s, clock()
        stop.set()


def bench_mission(args) -> dict:
    """Lockstep as fast as possible while a mission flies: ground station (uploads, starts) and a GCS-link telemetry
    client in separate processes, the vehicle recording its armed-period ULog as `px4mix serve` does."""
    import tempfile
    import threading

    from px4mix.mavlink.logfiles import LogStore
    from px4mix.mavlink.server import make_clock, serve
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.sim.scenario import PhysicsConfig
    from px4mix.vehicle import preset

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    api, gcs = _free_port(), _free_port()
    procs = [ctx.Process(target=_mission_client, args=(api, 120.0, q)),
             ctx.Process(target=_client, args=(gcs, 120.0, q, False))]
    for p in procs:
        p.start()
    time.sleep(3.0)
    backend = SimBackend(preset(args.vehicle), physics=PhysicsConfig(rate_hz=args.physics_rate), record=True)
    stop = threading.Event()
    state = {"t_armed": None, "t_done": None, "wall_armed": None}

    def on_tick(veh, t_s):
        _time_the_flight(state, veh.commander.armed, t_s, "wall", time.perf_counter, stop)

    with tempfile.TemporaryDirectory() as d:
        prof = None
        if args.profile:
            import cProfile
            prof = cProfile.Profile(time.process_time)  # CPU time: wall is mostly the shared machine
            prof.enable()
        c0 = time.process_time()
        rep = serve(backend, _links(api, gcs), clock=make_clock(False, None), duration_s=300.0, stop=stop,
                    on_tick=on_tick, log_store=LogStore(d))
        cpu = time.process_time() - c0
        if prof is not None:
            prof.disable()
            prof.dump_stats(args.profile)
    res = [q.get(timeout=150)]  # the ground station ends when it sees the vehicle disarm
    procs[0].join(10)
    procs[1].terminate()
    procs[1].join(10)
    mission = next(r for r in res if "items_reached" in r)
    flight_sim = (state["t_done"] or 0.0) - (state["t_armed"] or 0.0)
    flight_wall = (state.get("wall_done") or 0.0) - (state["wall_armed"] or 0.0)
    return {"mode": "lockstep, mission flying", "session_sim_s": rep.clock.sim_s, "session_wall_s": rep.clock.wall_s,
            "session_cpu_s": cpu,
            "session_speed_x": rep.clock.speed, "session_speed_per_cpu_s": rep.clock.sim_s / cpu,
            "flight_sim_s": flight_sim, "flight_wall_s": flight_wall,
            "flight_speed_x": flight_sim / flight_wall if flight_wall > 0 else None,
            "mission": mission, "telemetry_sent": int(sum(rep.vehicle.sent.values()))}


def _mission_items_int():
    """MISSION_NE_M as MISSION_ITEM_INT field tuples (seq, frame, command, p1, p2, x, y, z)."""
    from pymavlink.dialects.v20 import common as m

    from px4mix.mavlink.geo import global_from_ned

    out = []
    for seq, it in enumerate(MISSION_NE_M):
        if it is None:
            out.append((seq, m.MAV_FRAME_MISSION, m.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, 0, 0, 0))
        elif it == "loiter":
            lat, lon, _ = global_from_ned([15, 25, 0])
            out.append((seq, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_LOITER_TIME, 3.0, 0,
                        int(round(lat * 1e7)), int(round(lon * 1e7)), 6))
        elif it == "rtl":
            out.append((seq, m.MAV_FRAME_MISSION, m.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0))
        else:
            lat, lon, _ = global_from_ned([it[0], it[1], 0])
            cmd = m.MAV_CMD_NAV_TAKEOFF if seq == 0 else m.MAV_CMD_NAV_WAYPOINT
            out.append((seq, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1.5, int(round(lat * 1e7)),
                        int(round(lon * 1e7)), it[2]))
    return out


def run_mission_inprocess(physics_rate_hz: float = 500.0, vehicle: str = "sih_quadx", profile: str | None = None):
    """The `mission` flight with the ground station scripted in the loop's own thread over in-memory links (no
    sockets, no other process): deterministic, so the vehicle's CPU per simulated second and a digest of the
    flown trajectory can be compared between code versions. The API link's client parses only what the upload
    needs; both links' other datagrams are taken off the queue unread (telemetry is still built and packed)."""
    import hashlib
    import tempfile
    import threading

    import numpy as np
    from pymavlink.dialects.v20 import common as m

    from px4mix.mavlink.logfiles import LogStore
    from px4mix.mavlink.server import make_clock, serve
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.mavlink.transport import memory_link_pair
    from px4mix.sim.scenario import PhysicsConfig
    from px4mix.vehicle import preset

    api_v, api_c = memory_link_pair("api")
    gcs_v, gcs_c = memory_link_pair("gcs")

    class Sink:
        def write(self, data):
            api_c.send(bytes(data))

    enc = m.MAVLink(Sink(), srcSystem=255, srcComponent=190)
    dec = m.MAVLink(None)
    items = _mission_items_int()
    st = {"phase": "params", "reached": [], "t_armed": None, "t_done": None, "cpu_armed": None}
    stop = threading.Event()

    def on_tick(veh, t_s):
        if st["phase"] == "params":
            for name, value in (("RTL_RETURN_ALT", 10.0), ("RTL_DESCEND_ALT", 5.0), ("NAV_ACC_RAD", 2.0)):
                enc.param_set_send(1, 1, name.encode(), value, m.MAV_PARAM_TYPE_REAL32)
            enc.mission_count_send(1, 1, len(items), 0)
            st["phase"] = "upload"
        for data, _ in api_c.recv(4096):
            if st["phase"] == "upload":
                for r in dec.parse_buffer(data) or []:
                    if r.get_type() == "MISSION_REQUEST_INT":
                        seq, frame, cmd, p1, p2, x, y, z = items[r.seq]
                        enc.mission_item_int_send(1, 1, seq, frame, cmd, int(seq == 0), 1, p1, p2, 0, float("nan"),
                                                  x, y, z, 0)
                    elif r.get_type() == "MISSION_ACK":
                        enc.command_long_send(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
                        enc.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                        st["phase"] = "flying"
        gcs_c.recv(4096)
        _time_the_flight(st, veh.commander.armed, t_s, "cpu", time.process_time, stop)

    backend = SimBackend(preset(vehicle), physics=PhysicsConfig(rate_hz=physics_rate_hz), record=True)
    reached = []
    with tempfile.TemporaryDirectory() as d:
        store = LogStore(d)
        prof = None
        if profile:
            import cProfile
            prof = cProfile.Profile(time.process_time)
            prof.enable()
        c0, w0 = time.process_time(), time.perf_counter()
        rep = serve(backend, [api_v, gcs_v], clock=make_clock(False, None), duration_s=300.0, stop=stop,
                    on_tick=on_tick, log_store=store,
                    on_start=lambda veh: veh.commander.__setattr__("on_mission_reached", _chain(
                        veh.commander.on_mission_reached, reached.append)))
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        if prof is not None:
            prof.disable()
            prof.dump_stats(profile)
        store.wait()
        ulog_bytes = [e.size for e in store.entries]
    tr = backend.trace_arrays()
    h = hashlib.sha256()
    for k in sorted(tr):  # every recorded field, bit for bit
        h.update(k.encode() + np.ascontiguousarray(tr[k], dtype=np.float64).tobytes())
    flight_sim = (st["t_done"] or 0.0) - (st["t_armed"] or 0.0)
    return {"mode": "lockstep in-process, mission flying (memory links)", "session_sim_s": rep.clock.sim_s,
            "session_cpu_s": cpu, "session_wall_s": wall, "speed_per_cpu_s": rep.clock.sim_s / cpu,
            "flight_sim_s": flight_sim, "flight_cpu_s": (st.get("cpu_done") or 0.0) - (st["cpu_armed"] or 0.0),
            "items_reached": reached, "telemetry_sent": int(sum(rep.vehicle.sent.values())),
            "trace_sha256": h.hexdigest()[:16], "ulog_bytes": ulog_bytes, "final_pos_ned_m": [float(v) for v in tr["pos_ned_m"][-1]]}


def _chain(first, second):
    def both(*a):
        if first is not None:
            first(*a)
        second(a[0])
    return both


def bench_mission_inprocess(args) -> dict:
    return run_mission_inprocess(args.physics_rate, args.vehicle, args.profile)


def bench_latency(args) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    api = _free_port()
    wall = args.n * 0.05 + 6.0
    p = ctx.Process(target=_client, args=(api, wall, q, False, 0.05))
    p.start()
    time.sleep(2.0)
    _serve(True, None, wall - 1.0, _links(api, 0), args.physics_rate, args.vehicle)
    r = q.get(timeout=60)
    p.join(10)
    import numpy as np

    def stats(v):
        v = np.asarray(v) * 1e3
        return {"n": int(v.size), "p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
                "max_ms": float(v.max())} if v.size else {"n": 0}

    return {"mode": "latency (real time, 250 Hz loop)", "command_to_ack": stats(r["lat_ack_s"]),
            "mode_command_to_heartbeat": stats(r["lat_mode_s"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["realtime", "lockstep", "latency", "mission", "mission-inprocess", "all"])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds (wall for realtime, simulated for lockstep)")
    ap.add_argument("--flood-hz", type=float, default=0.0, help="realtime: COMMAND_LONG flood rate from a 3rd process")
    ap.add_argument("--n", type=int, default=200, help="latency: number of probes")
    ap.add_argument("--physics-rate", type=float, default=500.0, help="plant RK4 rate (px4mix.sim default 500 Hz)")
    ap.add_argument("--vehicle", default="sih_quadx")
    ap.add_argument("--rt-priority", type=int, help="realtime: SCHED_FIFO priority for the loop (opt-in)")
    ap.add_argument("--profile", metavar="FILE", help="mission: write a cProfile of the vehicle loop to FILE")
    args = ap.parse_args(argv)
    out = {"date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "cpu_count": os.cpu_count(),
           "loadavg_start": os.getloadavg()}
    fns = {"realtime": bench_realtime, "lockstep": bench_lockstep, "latency": bench_latency, "mission": bench_mission,
           "mission-inprocess": bench_mission_inprocess}
    for name in (fns if args.what == "all" else [args.what]):
        out[name] = fns[name](args)
    out["loadavg_end"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
