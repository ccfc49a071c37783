"""Hostile MAVLink at a served vehicle while a client flies missions (issue 15, part 2).

The vehicle (SimBackend, the sih_quadx preset) runs the real ``serve`` loop with the real-time clock (250 Hz) on
a UDP link on 127.0.0.1, in this process; the mission client (``CampaignClient``: the loopback-test
MissionClient plus command retries and latency/telemetry counters) is the loop's ``on_tick`` hook, so it flies
the 'short' loopback mission again and again (arm, takeoff, offboard position + attitude, land). One attacker
process sends ``--packets`` datagrams from its own socket in blocks (tools/fuzz/attack.py): random bytes,
garbled frames, CRC-valid frames with NaN/inf/extreme fields, wrong targets, unknown ids, and floods of each
message the vehicle parses; in the second half signing is on (vehicle and client share a key) and the attacker
adds unsigned, wrong-key, bad-signature and replayed frames (the client's own stream with old timestamps).
Measured per wall second: telemetry the client receives vs the rates it set, ticks and missed deadlines; per
command: latency to COMMAND_ACK and retries. Windows that overlap a flood block are reported apart.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

log = logging.getLogger("fuzz.serve")
RETRY_S = 0.5  # MAVSDK-like command timeout before a resend
MAX_TRIES = 5
TELEMETRY_SET_HZ = {"LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0, "ACTUATOR_OUTPUT_STATUS": 50.0}


def add_arguments(ap) -> None:
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--packets", type=int, default=1_000_000)
    ap.add_argument("--out", default="out/fuzz_serve")
    ap.add_argument("--steady-rate", type=float, default=1500.0, help="hostile packets/s outside floods")
    ap.add_argument("--flood-rate", type=float, default=20000.0, help="packets/s a flood block aims at")
    ap.add_argument("--flood-share", type=float, default=0.4, help="share of the packets sent in floods")
    ap.add_argument("--max-minutes", type=float, default=30.0, help="stop the attack after this long (realtime)")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")


def _make_client_class():
    from px4mix.mavlink.loopback_mission import LoopbackMission, MissionClient, Samples

    class CampaignClient(MissionClient):
        """MissionClient that retries unacknowledged commands, times them, counts telemetry per wall second and
        starts a new sortie when one ends."""

        def __init__(self, n_motors: int, hover_thrust: float, key: bytes | None, sim_time: bool = False):
            super().__init__(LoopbackMission.short(), n_motors)
            self.now = (lambda: self.t) if sim_time else time.time
            self.hover_thrust = hover_thrust
            self.key = key
            self.pending: dict[int, list] = defaultdict(list)  # cmd -> [wall first send, wall last send, tries, args]
            self.latencies_s: list[float] = []
            self.cmd = Counter()  # sent, acked_first_try, acked_after_retry, never_acked, resends
            self.telemetry: dict[int, Counter] = defaultdict(Counter)  # wall second -> message counts
            self.streaming: set[int] = set()  # wall seconds in which the client had set its stream rates
            self.sorties: list[dict] = []
            self.t_wall0 = 0.0 if sim_time else time.time()  # the time base of windows and blocks
            self._sortie_t0 = self.now()
            if key is not None:
                self.set_key(key)

        def set_key(self, key: bytes | None) -> None:
            from px4mix.mavlink.signing import signing_timestamp_now

            self.key = key
            if key is None:
                self.enc.signing.sign_outgoing = False
                return
            self.enc.signing.secret_key = key
            self.enc.signing.link_id = 1
            self.enc.signing.timestamp = max(getattr(self.enc.signing, "timestamp", 0) or 0, signing_timestamp_now())
            self.enc.signing.sign_outgoing = True

        def _command(self, cmd: int, *p: float) -> None:
            now = self.now()
            self.pending[cmd].append([now, now, 1, p])
            self.cmd["sent"] += 1
            super()._command(cmd, *p)

        def _on_message(self, m) -> None:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                from px4mix.mavlink.modes import FlightMode

                mode = FlightMode.from_custom_mode(m.custom_mode)
                state = (mode.name if mode else m.custom_mode, bool(m.base_mode & 128))
                if state != getattr(self, "_last_state", None):
                    self._last_state = state
                    self.samples.events.append((self.t, f"vehicle {state[0]}{' armed' if state[1] else ''}"))
            sec = int(self.now() - self.t_wall0)
            self.telemetry[sec][m.get_type()] += 1
            if m.get_type() == "COMMAND_ACK" and self.pending.get(m.command):
                first, _last, tries, _p = self.pending[m.command].pop(0)
                self.latencies_s.append(self.now() - first)
                self.cmd["acked_first_try" if tries == 1 else "acked_after_retry"] += 1
            super()._on_message(m)

        def _resend(self) -> None:
            import math as _m

            from pymavlink.dialects.v20 import common as mav

            now = self.now()
            for cmd, entries in self.pending.items():
                for e in list(entries):
                    if now - e[1] < RETRY_S:
                        continue
                    if e[2] >= MAX_TRIES:
                        entries.remove(e)
                        self.cmd["never_acked"] += 1
                        continue
                    e[1], e[2] = now, e[2] + 1
                    self.cmd["resends"] += 1
                    p = list(e[3]) + [_m.nan] * (7 - len(e[3]))
                    self.enc.send(mav.MAVLink_command_long_message(1, 1, cmd, e[2] - 1, *p))

        def tick(self, vehicle, t_s: float) -> None:
            self.t = t_s
            if self.phase not in ("connect",):
                self.streaming.add(int(self.now() - self.t_wall0))
            self._resend()
            super().tick(vehicle, t_s)
            if self.done:
                self.sorties.append({"t": round(self.now() - self.t_wall0, 2),
                                     "seconds": round(self.now() - self._sortie_t0, 2),
                                     "failed": self.failed,
                                     "events": [(round(t, 2), e) for t, e in self.samples.events]})
                log.info("sortie %d: %s", len(self.sorties), self.failed or "landed and disarmed")
                self._restart(t_s)

        def _restart(self, t_s: float) -> None:
            self.samples = Samples()
            self.lpos = self.att = self.hb = None
            self.acks.clear()
            self.phase = "connect"
            self.done = False
            self.failed = None
            self._sp_pos = self._sp_att = None
            self._last_sp_t = -1.0
            self._sortie_t0 = self.now()
            self.mission = type(self.mission)(**{**self.mission.__dict__, "timeout_s": t_s + 180.0})
            self._script = self._run()

    return CampaignClient


def _on_tick_factory(client, clock, windows: dict):
    def on_tick(vehicle, t_s: float) -> None:
        client.tick(vehicle, t_s)
        sec = int(time.time() - client.t_wall0)
        w = windows.get(sec)
        if w is None:  # [ticks, missed deadlines at the window's start, at its end]
            windows[sec] = w = [0, clock.missed_deadlines, clock.missed_deadlines]
        w[0] += 1
        w[2] = clock.missed_deadlines
    return on_tick


def _percentile(v, q):
    if not v:
        return None
    v = sorted(v)
    return v[min(len(v) - 1, int(q * len(v)))]


def _timed_vehicle_class():
    from px4mix.mavlink.vehicle import MavlinkVehicle

    class TimedVehicle(MavlinkVehicle):
        """The vehicle with each tick's CPU time measured (time.thread_time: what the tick itself costs, not
        what other processes on a loaded machine take): a tick that needs more CPU than the 4 ms period would
        miss its deadline on any machine."""

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.windows: dict[int, list] = {}  # sim second -> [ticks, 0, ticks over the period]
            self.cpu_s: list[float] = []

        def tick(self, t_s: float, dt_s: float) -> None:
            c0 = time.thread_time()
            super().tick(t_s, dt_s)
            cpu = time.thread_time() - c0
            self.cpu_s.append(cpu)
            w = self.windows.setdefault(int(t_s), [0, 0, 0])
            w[0] += 1
            w[2] += cpu > dt_s

    return TimedVehicle


def run_serve_lockstep(args) -> int:
    """Lockstep: simulated time, the attacker in this loop (tools/fuzz/attack.Attacker) sending each tick's share
    of its schedule over UDP to the same link the client uses, so rates and latencies are in simulated time and
    reproducible, and deadlines are judged by the CPU time of each vehicle tick."""
    from px4mix.mavlink.clock import LockstepClock
    from px4mix.mavlink.server import serve
    from px4mix.mavlink.signing import MessageSigner, key_from_passphrase
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.mavlink.transport import UdpLink
    from px4mix.vehicle import preset
    from tools.fuzz.attack import Attacker

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    key = key_from_passphrase(f"px4mix-fuzz-{args.seed}")
    vehicle = preset("sih_quadx")
    backend = SimBackend(vehicle)
    Client = _make_client_class()
    client = Client(vehicle.rotor_count, float(vehicle.hover_thrust_per_rotor_n() / vehicle.max_thrust_n), None,
                    sim_time=True)
    link = UdpLink("api", "127.0.0.1", 0, client.address).open()
    veh = _timed_vehicle_class()(backend, [link])
    attacker = Attacker(link.local_address, args.seed, args.packets, key, args.steady_rate, args.flood_rate,
                        args.flood_share)
    stop = threading.Event()
    state: dict = {"signer": None, "crash": None}
    t_wall0 = time.time()
    last_log = [t_wall0]

    def signing_on(t_s: float) -> None:
        state["signer"] = veh.signer = MessageSigner(key)
        client.set_key(key)
        state["signing_wall_s"] = t_s

    def on_tick(v, t_s: float) -> None:
        attacker.tick(t_s, 0.004, signing_on)
        client.tick(v, t_s)
        if attacker.done and t_s > attacker.done_t + 5.0:
            stop.set()
        if time.time() - last_log[0] > 60:
            last_log[0] = time.time()
            log.info("sim %.0f s, %d packets sent, %d sorties", t_s, attacker.sent, len(client.sorties))

    try:
        report = serve(backend, [link], clock=LockstepClock(0.004, None), on_tick=on_tick, stop=stop, vehicle=veh)
    except Exception as e:  # noqa: BLE001 - a crash of the loop is the campaign's worst outcome
        state["crash"] = f"{type(e).__name__}: {e}"
        log.exception("vehicle loop crashed")
        report = None
    link.close()
    client.close()
    attack = attacker.result()
    res = summarise_serve(client, veh.windows, attack, report, state, time.time() - t_wall0)
    cpu = sorted(veh.cpu_s)
    res["tick_cpu_s"] = {"p50": _percentile(cpu, 0.5), "p99": _percentile(cpu, 0.99), "max": cpu[-1] if cpu else None}
    res["mode"] = "lockstep (simulated time; deadlines = tick CPU time > 4 ms)"
    res["load_avg"] = os.getloadavg()
    (out / "serve_report.json").write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({k: v for k, v in res.items() if k not in ("blocks", "sorties")}, indent=1, default=str))
    return 0 if not state["crash"] else 1


def run_serve(args) -> int:
    os.environ.setdefault("MAVLINK20", "1")
    logging.getLogger("px4mix").setLevel(logging.WARNING)  # the vehicle logs every refused command at INFO
    if args.clock == "lockstep":
        return run_serve_lockstep(args)
    from px4mix.mavlink.server import serve
    from px4mix.mavlink.clock import RealTimeClock
    from px4mix.mavlink.signing import MessageSigner, key_from_passphrase
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.mavlink.transport import UdpLink
    from px4mix.vehicle import preset
    from tools.fuzz.attack import attacker_main

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    key = key_from_passphrase(f"px4mix-fuzz-{args.seed}")
    vehicle = preset("sih_quadx")
    backend = SimBackend(vehicle)
    hover = float(vehicle.hover_thrust_per_rotor_n() / vehicle.max_thrust_n)
    Client = _make_client_class()
    client = Client(vehicle.rotor_count, hover, None)
    link = UdpLink("api", "127.0.0.1", 0, client.address).open()
    clock = RealTimeClock(1.0 / 250.0)
    windows: dict = {}
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    signing_on = ctx.Event()
    attacker = ctx.Process(target=attacker_main, args=(link.local_address, client.address, args.seed, args.packets,
                                                         key, args.steady_rate, args.flood_rate, args.flood_share,
                                                         args.max_minutes * 60, signing_on, q), daemon=True)
    stop = threading.Event()
    state = {"signer": None, "crash": None}
    vehicle_ref = {}

    def watcher():
        """Switch signing on when the attacker reaches its signed half; stop the loop when it is done."""
        while attacker.is_alive():
            if signing_on.is_set() and state["signer"] is None and "v" in vehicle_ref:
                signer = MessageSigner(key)
                vehicle_ref["v"].signer = signer
                state["signer"] = signer
                state["signing_wall_s"] = time.time() - client.t_wall0
                pending_key.append(key)
            time.sleep(0.05)
        time.sleep(1.0)
        stop.set()

    pending_key: list = []
    base_tick = _on_tick_factory(client, clock, windows)

    def on_tick(v, t_s):
        if pending_key:  # the client starts signing in the loop's own thread
            client.set_key(pending_key.pop())
        base_tick(v, t_s)

    t0 = time.time()
    client.t_wall0 = t0
    attacker.start()
    th = threading.Thread(target=watcher, daemon=True)
    th.start()
    try:
        report = serve(backend, [link], clock=clock, on_tick=on_tick, stop=stop,
                       on_start=lambda v: vehicle_ref.__setitem__("v", v))
    except Exception as e:  # noqa: BLE001 - a crash of the loop is the campaign's worst outcome
        state["crash"] = f"{type(e).__name__}: {e}"
        log.exception("vehicle loop crashed")
        report = None
        stop.set()
    try:
        attack = q.get(timeout=60)
    except queue.Empty:
        attack = {}
    attacker.join(10)
    link.close()
    client.close()
    res = summarise_serve(client, windows, attack, report, state, time.time() - t0)
    res["load_avg"] = os.getloadavg()
    (out / "serve_report.json").write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({k: v for k, v in res.items() if k not in ("blocks", "sorties")}, indent=1, default=str))
    return 0 if not state["crash"] else 1


def summarise_serve(client, windows: dict, attack: dict, report, state: dict, wall_s: float) -> dict:
    flood_iv = [(b["t0"] - client.t_wall0, b["t1"] - client.t_wall0) for b in attack.get("blocks", []) if b["flood"]]

    def in_flood(sec: int) -> bool:
        return any(a < sec + 1 and b > sec for a, b in flood_iv)

    secs = sorted(s for s in windows if 0 < s < max(windows))  # whole seconds only
    tele = {}
    for name, hz in TELEMETRY_SET_HZ.items():
        rows = [(s, client.telemetry[s][name] / hz) for s in secs if s in client.streaming and s - 1 in client.streaming]
        for label, sel in (("outside_floods", [r for s, r in rows if not in_flood(s)]),
                           ("during_floods", [r for s, r in rows if in_flood(s)])):
            tele.setdefault(name, {})[label] = {
                "windows": len(sel), "mean_fraction_of_set_rate": round(sum(sel) / len(sel), 4) if sel else None,
                "p5_fraction": _percentile(sel, 0.05), "windows_below_95pct": sum(r < 0.95 for r in sel)}
    dl = {}
    for label, pick in (("outside_floods", lambda s: not in_flood(s)), ("during_floods", in_flood)):
        ticks = missed = 0
        for s in secs:
            if pick(s):
                w = windows[s]
                ticks += w[0]
                missed += w[2] - w[1]
        dl[label] = {"ticks": ticks, "missed": missed, "missed_fraction": round(missed / ticks, 5) if ticks else None}
    vs = report.vehicle if report is not None else None
    signer = state.get("signer")
    lat = client.latencies_s
    return {
        "wall_s": round(wall_s, 1), "crash": state.get("crash"),
        "packets_sent": attack.get("sent"), "by_category": attack.get("by_category"),
        "signing_on_after_s": state.get("signing_wall_s"),
        "vehicle": {k: getattr(vs, k) for k in ("datagrams", "messages", "bad_data", "unknown_ids", "other_target",
                                                "signing_rejected", "internal_errors", "rx_deferred_ticks")
                    if vs is not None and hasattr(vs, k)},
        "signing": {k: getattr(signer.stats, k) for k in signer.stats.__dataclass_fields__} if signer else None,
        "link": report.links["api"].__dict__ if report is not None else None,
        "clock": report.clock.as_dict() if report is not None else None,
        "telemetry": tele, "deadlines": dl,
        "commands": dict(client.cmd), "command_latency_s": {
            "n": len(lat), "p50": _percentile(lat, 0.5), "p99": _percentile(lat, 0.99), "max": max(lat) if lat else None},
        "sorties": client.sorties, "sorties_ok": sum(s["failed"] is None for s in client.sorties),
        "sorties_failed": sum(s["failed"] is not None for s in client.sorties),
        "blocks": attack.get("blocks", []),
    }


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    add_arguments(ap)
    logging.basicConfig(level=logging.INFO)
    raise SystemExit(run_serve(ap.parse_args()))
