#!/usr/bin/env python3
"""Withheld-effect benchmark for `px4mix gap` on two generators (issue 11).

  --generator rotorpy   flights of RotorPy (an independent simulator) via tools/rotorpy_gen: its own rigid body,
                        SE3 controller, motor lag, aerodynamics and Dryden wind; PX4 parameters describe only the
                        nominal vehicle (incl. SIH_KDV); effects and onsets in the truth sidecar
  --generator px4mix    flights of px4mix.sim (the diagnoser's own simulator: an upper bound, not evidence)
Suites (--suites): ``single`` (every effect alone, --per-effect flights each, plus --none clean flights), ``pairs``
(two effects at once), ``onset`` (a motor losing efficiency, a payload drop, a thrust loss mid-flight), ``default``
(RotorPy only: PX4's default logger profile, 10 Hz motor outputs). The suite is generated once per run in <= 2
worker processes (RotorPy flights are cached on disk), then diagnosed in <= 2 workers. Prints and writes (--json,
--markdown) the confusion matrix, top-1, recall of every true effect in the reported set, `none` false positives,
onset error, held-out shrink, the reliability table with the expected calibration error, and time per log.

  python tools/gap_benchmark.py --generator rotorpy --json out/rp.json --markdown out/rp.md
  python tools/gap_benchmark.py --generator px4mix --suites single --per-effect 3 --none 6
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tools.gap_scoring import markdown, parse_result, score_flight, summarise  # noqa: E402


# --- px4mix generator ---------------------------------------------------------------------------------------------

def px4mix_mission(rng: np.random.Generator, duration_s: float) -> list[dict]:
    """Takeoff, a low hover (ground effect), legs, a figure-8, doublets, a thrust chirp, a climb, landing (~duration)."""
    u = rng.uniform
    m = [{"type": "takeoff", "height_m": 2.0, "duration_s": 3.0},
         {"type": "hover", "duration_s": round(u(3, 5), 1), "height_m": round(u(0.2, 0.3), 3)},
         {"type": "hover", "duration_s": 2.0, "height_m": round(u(1.5, 2.5), 2)}]
    pool = [lambda: {"type": "waypoints", "points": [[round(u(-8, 8), 1), round(u(-8, 8), 1), round(u(1.5, 4), 1)]
                                                     for _ in range(2)], "speed_mps": round(u(2.5, 5), 1), "pause_s": 0.5},
            lambda: {"type": "figure8", "size_m": round(u(6, 10), 1), "speed_mps": round(u(2.5, 4), 1), "laps": 1},
            lambda: {"type": "doublet", "axis": str(rng.choice(["roll", "pitch", "yaw"])), "amplitude": round(u(0.8, 1.3), 2),
                     "repeats": 2},
            lambda: {"type": "chirp", "axis": "thrust", "amplitude": round(u(0.04, 0.07), 3), "duration_s": 5.0},
            lambda: {"type": "yaw_turn", "angle_deg": float(rng.choice([-120, 90, 180])), "rate_dps": 60},
            lambda: {"type": "hover", "duration_s": round(u(3, 5), 1), "height_m": round(u(2, 4), 1)}]
    est, k = 14.0, 0
    order = rng.permutation(len(pool))
    while est < duration_s - 10.0:
        seg = pool[order[k % len(pool)]]()
        k += 1
        m.append(seg)
        est += {"waypoints": 9.0, "figure8": 12.0, "doublet": 4.0, "chirp": 5.0, "yaw_turn": 3.5}.get(seg["type"], 4.0)
    m += [{"type": "hover", "duration_s": 3.0, "height_m": 0.25, "north_m": 0.0, "east_m": 0.0}, {"type": "land"}]
    return m


def _motor_one_based_in_px4mix_sim() -> bool:
    """px4mix's motor_weak:motor= is switching from 0-based to PX4's 1-based numbering (issue 11): probe it."""
    from px4mix.errors import ConfigError
    from px4mix.sim import make_effect

    try:
        make_effect("motor_weak", {"motor": 0})
        return False
    except ConfigError:
        return True


def px4mix_effect(name: str, rng: np.random.Generator, onset_s: float | None = None) -> tuple[dict, dict]:
    """(px4mix effect values incl. start, truth {name, motor 1-based, onset_s}) with a random magnitude; a payload
    is scored as the library's mass_change."""
    u = rng.uniform
    sgn = float(rng.choice([-1.0, 1.0]))
    motor = None
    vals: dict = {
        "ground_effect": lambda: {},
        "rotor_drag": lambda: {"c": u(0.7e-4, 2e-4)},
        "frame_drag": lambda: {"c": u(0.02, 0.05)},
        "translational_lift": lambda: {"k_h": u(2e-3, 4e-3)},
        "wind": lambda: {"speed": u(3.0, 7.0), "heading_deg": u(0, 360), "gust_sigma": u(0.2, 0.8)},
        "battery_sag": lambda: {"soc0": u(0.4, 0.9), "capacity_mah": u(600, 1200), "r_cell_ohm": u(0.015, 0.03)},
        "motor_lag": lambda: {"tau_s": u(0.09, 0.15)},
        "com_offset": lambda: {"x": sgn * u(0.01, 0.03), "y": float(rng.choice([-1, 1])) * u(0.0, 0.03)},
        "thrust_scale": lambda: {"eps": sgn * u(0.05, 0.12)},
        "actuator_delay": lambda: {"delay_s": u(0.02, 0.05)},
        "payload_drop": lambda: {"mass_kg": u(0.15, 0.3)},
    }.get(name, lambda: {})()
    if name == "motor_weak":
        motor = int(rng.integers(1, 5))
        vals = {"motor": motor if _motor_one_based_in_px4mix_sim() else motor - 1, "eta": u(0.72, 0.9)}
    if onset_s is not None:
        if name == "payload_drop":
            vals["drop_s"] = onset_s
        else:
            vals["start"] = onset_s
    return vals, {"name": "mass_change" if name == "payload_drop" else name, "motor": motor, "onset_s": onset_s}


def px4mix_suite(suites: list[str], args) -> list[dict]:
    from px4mix.sim.effects import EffectName

    rng = np.random.default_rng([args.seed, 5])
    names = [e for e in (args.effects.split(",") if args.effects else [n.value for n in EffectName]) if e]
    flights = []

    def add(kind, tag, drawn):
        k = len(flights)
        flights.append({"name": f"px4mix_{k:03d}_{tag}", "kind": kind, "seed": int(args.seed * 1000 + k),
                        "mission": px4mix_mission(np.random.default_rng([args.seed, k, 9]), args.duration),
                        "effects": [(n, v) for n, (v, _) in drawn], "truth": [t for _, (_, t) in drawn]})

    if "single" in suites:
        for _ in range(args.per_effect):
            for n in names:
                add("single", n, [(n, px4mix_effect(n, rng))])
        for _ in range(args.none):
            add("none", "none", [])
    if "pairs" in suites:
        from tools.rotorpy_gen.suites import PAIRS

        for a, b in PAIRS:
            if a in names and b in names:
                add("pair", f"{a}+{b}", [(a, px4mix_effect(a, rng)), (b, px4mix_effect(b, rng))])
    if "onset" in suites:
        for n in ("motor_weak", "payload_drop", "thrust_scale"):
            for _ in range(args.per_effect):
                t = round(float(rng.uniform(0.35, 0.7)) * args.duration, 2)
                add("onset", f"{n}@onset", [(n, px4mix_effect(n, rng, onset_s=t))])
    return flights


def _px4mix_fly(f: dict, out_dir: str) -> str:
    from px4mix.sim import make_effect, scenario_from_dict, simulate
    from px4mix.sim.recorder import write_outputs

    _nice()
    sc = scenario_from_dict({"name": f["name"], "vehicle": "sih_quadx", "seed": f["seed"], "mission": f["mission"]})
    effs = [make_effect(n, v) for n, v in f["effects"]]
    res = simulate(sc, effects=effs, seed=f["seed"])
    path = Path(out_dir) / f"{f['name']}.ulg"
    write_outputs(res, path)
    return str(path)


def _px4mix_job(f: dict, out_dir: str, boot: int, seed: int) -> dict:
    if f.get("ulog"):  # flown earlier (--generate-only), diagnosed now
        _nice()
        return _diagnose(f["ulog"], f, boot, seed)
    return _diagnose(_px4mix_fly(f, out_dir), f, boot, seed)


PX4MIX_INDEX = "px4mix_flights.json"


def px4mix_generate_only(suites: list[str], args) -> int:
    """Fly a px4mix suite into ``args.generate_only`` without diagnosing it (a held-out suite, generated first and
    diagnosed once at the end with ``--from-dir``): the ULogs plus an index of the flights and their truth."""
    out = Path(args.generate_only)
    out.mkdir(parents=True, exist_ok=True)
    flights = px4mix_suite(suites, args)
    with ProcessPoolExecutor(max_workers=max(1, min(args.workers, 2))) as ex:
        paths = list(ex.map(_px4mix_fly, flights, [str(out)] * len(flights)))
    for f, p in zip(flights, paths):
        f["ulog"] = p
    from px4mix.io import atomic_write_text

    atomic_write_text(out / PX4MIX_INDEX, json.dumps({"seed": args.seed, "suites": suites, "flights": flights},
                                                      indent=1, default=str) + "\n")
    print(f"flew {len(flights)} px4mix flights into {out}", file=sys.stderr)
    return 0


def px4mix_from_dir(d: str) -> list[dict]:
    flights = json.loads((Path(d) / PX4MIX_INDEX).read_text())["flights"]
    print(f"{len(flights)} px4mix flights from {d}", file=sys.stderr)
    return flights


# --- RotorPy generator -------------------------------------------------------------------------------------------

def truth_label(e: dict) -> dict:
    """The diagnoser's name for a truth-sidecar effect: a payload (carried throughout or dropped at an onset) is
    the library's ``mass_change``; motors are PX4's 1-based Motor N."""
    name = "mass_change" if e["name"] == "payload_drop" else e["name"]
    return {"name": name, "motor": e["params"].get("motor") if name == "motor_weak" else None,
            "onset_s": e.get("onset_s")}


def _rotorpy_flight(ulog: Path, name: str) -> dict:
    truth = json.loads(ulog.with_suffix(".truth.json").read_text())["truth"]
    labels = [truth_label(e) for e in truth["effects"]]
    kind = ("none" if not labels else "pair" if len(labels) > 1 else
            "onset" if labels[0]["onset_s"] is not None else "single")
    return {"name": name, "kind": kind, "truth": labels, "ulog": str(ulog), "rates": truth.get("rates_profile", "high")}


def rotorpy_from_dir(d: str) -> list[dict]:
    """Flights already generated (tools/rotorpy_gen/generate.py --out DIR): every .ulg with a truth sidecar."""
    logs = sorted(p for p in Path(d).glob("*.ulg") if p.with_suffix(".truth.json").exists())
    print(f"{len(logs)} RotorPy flights from {d}", file=sys.stderr)
    return [_rotorpy_flight(p, p.stem) for p in logs]


def rotorpy_suite(suites: list[str], args) -> list[dict]:
    from tools.rotorpy_gen.suites import generate_suite, suite_configs

    if args.from_dir:
        return rotorpy_from_dir(args.from_dir)
    cfgs = []
    for s in suites:
        cfgs += suite_configs(s, seed=args.seed, duration_s=args.duration, per_effect=args.per_effect,
                              n_none=args.none, effects=[e for e in args.effects.split(",") if e] or None)
    if args.max_flights:
        cfgs = cfgs[: args.max_flights]
    if args.cached_only:  # an interim look while a full suite is still being generated
        from tools.rotorpy_gen.suites import cache_key, code_version

        v = code_version()
        cfgs = [c for c in cfgs if (Path(args.cache) / f"{cache_key(c, v)}.ulg").exists()]
    out = Path(args.keep or args.tmp) / "rotorpy"
    t0 = time.perf_counter()
    index = generate_suite(cfgs, out, workers=args.workers, cache_dir=args.cache, progress=not args.quiet)
    print(f"generated {len(index)} RotorPy flights in {time.perf_counter() - t0:.0f} s "
          f"({sum(r['cached'] for r in index)} cached)", file=sys.stderr)
    return [_rotorpy_flight(out / row["ulog"], row["name"]) for row in index]


def _rotorpy_job(f: dict, boot: int, seed: int) -> dict:
    _nice()
    return _diagnose(f["ulog"], f, boot, seed)


# --- common ------------------------------------------------------------------------------------------------------

def _nice() -> None:
    try:
        os.nice(10)
    except OSError:
        pass


LOST_CONTROL_TILT_DEG = 45.0  # a flight tilting beyond this went out of control (a generator flaw, not an effect)


def max_tilt_deg(flog) -> float:
    """Largest roll or pitch magnitude in the log (deg), from vehicle_attitude."""
    from px4mix.flightlog import SignalName as S
    from px4mix.frames import euler_from_quat

    if not flog.has(S.ATTITUDE_Q) or not len(flog[S.ATTITUDE_Q]):
        return float("nan")
    e = np.degrees(euler_from_quat(flog[S.ATTITUDE_Q].values))
    return float(np.nanmax(np.abs(e[:, :2])))


def summarise_all(rows: list[dict]) -> dict:
    """Summary of the high-rate flights, plus the default-profile flights and the in-control subset apart."""
    from px4mix.gap.effects import EffectName

    library = {e.value for e in EffectName}
    high = [r for r in rows if r["rates"] != "default"]
    s = summarise(high, library)
    default = [r for r in rows if r["rates"] == "default"]
    s["default_profile"] = summarise(default, library) if default else None
    lost = [r["name"] for r in high if r.get("lost_control")]
    s["lost_control"] = lost
    s["in_control"] = summarise([r for r in high if not r.get("lost_control")], library) if lost else None
    return s


def report(s: dict, generator: str, head: str) -> str:
    md = markdown(s, generator, head)
    if s.get("in_control"):
        md += (f"\n{len(s['lost_control'])} high-rate flights tilted beyond {LOST_CONTROL_TILT_DEG:.0f} deg (lost control: "
               f"{', '.join(s['lost_control'])}); the same metrics without them:\n\n")
        md += markdown(s["in_control"], f"{generator}, flights that stayed in control", "")
    if s.get("default_profile"):
        md += "\n" + markdown(s["default_profile"], f"{generator}, PX4 default logger profile (10 Hz motors)", "")
    return md


def rescore(path: str, from_dir: str) -> dict:
    """Re-summarise an earlier run's rows (JSON), adding each flight's max tilt from its log in ``from_dir``."""
    from px4mix.logs import read_log

    old = json.loads(Path(path).read_text())
    rows = old["rows"]
    for r in rows:
        if "max_tilt_deg" not in r:
            r["max_tilt_deg"] = max_tilt_deg(read_log(Path(from_dir) / f"{r['name']}.ulg"))
            r["lost_control"] = r["max_tilt_deg"] > LOST_CONTROL_TILT_DEG
    s = summarise_all(rows)
    s.update({"generator": old.get("generator"), "wall_s": old.get("wall_s"), "rows": rows, "args": old.get("args"),
              "rescored_from": str(path)})
    return s


def _diagnose(path: str, f: dict, boot: int, seed: int) -> dict:
    from px4mix.errors import Px4mixError
    from px4mix.gap import diagnose_gap
    from px4mix.logs import read_log

    flog = read_log(path)
    tilt = max_tilt_deg(flog)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        r = diagnose_gap(flog, n_boot=boot, seed=seed)
    except Px4mixError as e:  # a refusal is a result too
        r = {"verdict": {"effect": "none", "confidence": 0.0, "supported": False, "reason": str(e)}}
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    parsed = parse_result(r)
    v = r.get("verdict") or {}
    return {"name": f["name"], "kind": f["kind"], "truth": f["truth"], "rates": f.get("rates", "high"),
            "parsed": parsed, "score": score_flight(f["truth"], parsed), "diagnose_s": dt, "diagnose_cpu_s": cpu,
            "kind_verdict": v.get("kind"), "confidence_raw": v.get("confidence_raw"),
            "confidence_evidence": v.get("confidence_evidence"),
            "forward": (r.get("selection") or {}).get("forward"),
            "log_s": float(flog.duration_s), "max_tilt_deg": tilt, "lost_control": tilt > LOST_CONTROL_TILT_DEG,
            "effects": [{k: e.get(k) for k in ("name", "heldout_reduction", "ci", "selection_freq", "bic_weight",
                                               "share", "onset_s", "summary")}
                        for e in (r.get("effects") or []) if isinstance(e, dict)]}


def run(args) -> dict:
    suites = [s for s in args.suites.split(",") if s]
    if args.generator == "px4mix":
        suites = [s for s in suites if s != "default"]
    with tempfile.TemporaryDirectory(prefix="gap_bench_") as tmp:
        args.tmp = tmp
        t0 = time.perf_counter()
        if args.generator == "rotorpy":
            flights = rotorpy_suite(suites, args)
        else:
            flights = px4mix_from_dir(args.from_dir) if args.from_dir else px4mix_suite(suites, args)
        if args.max_flights:
            flights = flights[: args.max_flights]
        out_dir = Path(args.keep or tmp) / args.generator
        out_dir.mkdir(parents=True, exist_ok=True)
        workers = max(1, min(args.workers, 2))
        rows = []
        with ProcessPoolExecutor(max_workers=workers) as ex:
            if args.generator == "px4mix":
                futs = [ex.submit(_px4mix_job, f, str(out_dir), args.boot, args.seed) for f in flights]
            else:
                futs = [ex.submit(_rotorpy_job, f, args.boot, args.seed) for f in flights]
            for fut in futs:
                r = fut.result()
                rows.append(r)
                if not args.quiet:
                    p = r["parsed"]
                    truth = "; ".join(f"{t['name']}{'' if t['motor'] is None else ' m' + str(t['motor'])}"
                                      f"{'' if t['onset_s'] is None else ' @' + format(t['onset_s'], '.1f')}"
                                      for t in r["truth"]) or "none"
                    rep = ", ".join(f"{x['effect']}{'' if x['motor'] is None else ' m' + str(x['motor'])}"
                                    f"{'' if x['onset_s'] is None else ' @' + format(x['onset_s'], '.1f')}"
                                    for x in p["reported"]) or p["primary"]
                    print(f"  {r['name']:36s} truth {truth:34s} -> {rep:40s} conf {p['confidence']:.2f} "
                          f"{'OK ' if r['score']['top1'] else 'x  '} diag {r['diagnose_s']:.1f} s / {r['log_s']:.0f} s",
                          file=sys.stderr, flush=True)
        wall = time.perf_counter() - t0
    s = summarise_all(rows)
    s.update({"generator": args.generator, "wall_s": wall, "rows": rows,
              "args": {k: v for k, v in vars(args).items() if k != "tmp"}})
    return s


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--generator", choices=["rotorpy", "px4mix"], default="rotorpy")
    p.add_argument("--suites", default="single,pairs,onset", help="single, pairs, onset, default (RotorPy)")
    p.add_argument("--per-effect", type=int, default=3)
    p.add_argument("--none", type=int, default=6)
    p.add_argument("--effects", default="", help="comma-separated subset of effects (default: all)")
    p.add_argument("--duration", type=float, default=40.0, help="mission length, s")
    p.add_argument("--boot", type=int, default=100, help="bootstrap resamples per diagnosis")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="worker processes (at most 2)")
    p.add_argument("--max-flights", type=int, default=0, help="only the first N flights (a quick look)")
    p.add_argument("--from-dir", help="diagnose the flights already in this directory (no generation; px4mix: "
                                      "one written by --generate-only)")
    p.add_argument("--generate-only", metavar="DIR", help="px4mix: fly the suite into DIR, do not diagnose")
    p.add_argument("--rescore", help="re-summarise the rows of an earlier --json (with --from-dir for the logs)")
    p.add_argument("--cached-only", action="store_true", help="RotorPy: only flights already in the cache")
    p.add_argument("--cache", default=None, help="RotorPy flight cache (default ~/.cache/px4mix-rotorpy)")
    p.add_argument("--keep", help="keep the ULogs here")
    p.add_argument("--json", help="write summary + rows here")
    p.add_argument("--markdown", help="write the markdown report here")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.cache is None:
        from tools.rotorpy_gen.suites import DEFAULT_CACHE

        args.cache = str(DEFAULT_CACHE)
    if args.generate_only:
        if args.generator != "px4mix":
            raise SystemExit("--generate-only is for --generator px4mix (RotorPy: tools/rotorpy_gen/generate.py)")
        return px4mix_generate_only([x for x in args.suites.split(",") if x and x != "default"], args)
    s = rescore(args.rescore, args.from_dir) if args.rescore else run(args)
    load = os.getloadavg()
    if args.rescore:
        head = f"rescored {args.rescore} ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})"
    else:
        head = (f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, wall {s['wall_s']:.0f} s, load "
                f"{load[0]:.1f}/{load[1]:.1f}, boot {args.boot}, seed {args.seed}, {args.duration:.0f} s missions, "
                f"suites {args.suites}")
    md = report(s, s.get("generator") or args.generator, head)
    print(md)
    from px4mix.io import atomic_write_text

    if args.markdown:
        atomic_write_text(args.markdown, md)
    if args.json:
        from px4mix.gap.diagnose import sanitize

        atomic_write_text(args.json, json.dumps(sanitize(s), indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
