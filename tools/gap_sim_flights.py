#!/usr/bin/env python3
"""px4mix.sim flights with withheld effects for `px4mix gap`: the issue-7 benchmark's random rich missions and
effect draws, kept for tools/gap_suites.py (several effects, onsets, calibration) and tests/test_gap_sim.py.
The two-generator benchmark (RotorPy and px4mix) is tools/gap_benchmark.py.

Flies random rich missions in px4mix.sim with exactly one effect (or none), writes each flight as a ULog that
carries only the NOMINAL parameters (the effect is withheld; the truth goes to the sidecar), reads it back with
px4mix.logs.read_log and runs px4mix.gap.diagnose_gap on it. Prints a confusion matrix, top-1 accuracy, the
false-positive rate on `none` flights, the mean held-out shrink of correctly named effects and the diagnosis time
per 3 minutes of log.

--perturbed makes the generator differ from the diagnoser's own simulator: another vehicle (quad500,
THR_MDL_FAC 0.3), physics at 1000 Hz instead of 500 Hz, sensor noise x0.5..2, ground effect by Cheeseman-Bennett
instead of Sanchez-Cuevas, wind with stronger gusts. Flights of one mission fly as one vectorised batch.

  python tools/gap_sim_flights.py --missions 3 --none-per-mission 2            # the full run (BENCHMARKS.md)
  python tools/gap_sim_flights.py --missions 1 --effects thrust_scale,motor_weak --boot 50   # a quick look
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from px4mix.gap import diagnose_gap
from px4mix.gap.effects import EffectName
from px4mix.logs import read_log
from px4mix.logs.sidecar import read_truth_sidecar
from px4mix.sim import make_effect, scenario_from_dict, simulate_batch
from px4mix.sim.recorder import build_flightlog, write_outputs

EFFECTS = [e.value for e in EffectName]


def random_mission(rng: np.random.Generator, duration_s: float, compact: bool = False) -> list[dict]:
    """Low hovers (1.5-3.5 rotor radii), high hovers, fast legs, yaw turns, doublets on every axis, a thrust chirp,
    a figure eight: rich enough to separate the effects' signatures (REFERENCE.md section 6 confounders).
    ``compact``: a ~90 s version (no figure eight, one leg set, shorter hovers) for the tests."""
    u = rng.uniform
    if compact:
        pts = [[round(u(-15, 15), 1), round(u(-15, 15), 1), round(u(2, 4), 1)] for _ in range(3)]
        return [{"type": "takeoff", "height_m": 2.0, "duration_s": 3.0},
                {"type": "hover", "duration_s": round(u(5, 7), 1), "height_m": round(u(0.15, 0.22), 3)},
                {"type": "waypoints", "points": pts, "speed_mps": round(u(5, 8), 1), "pause_s": 0.5},
                {"type": "doublet", "axis": "roll", "amplitude": 1.2, "repeats": 2},
                {"type": "doublet", "axis": "yaw", "amplitude": 1.2, "repeats": 2},
                {"type": "chirp", "axis": "thrust", "amplitude": 0.06, "duration_s": 6.0},
                {"type": "hover", "duration_s": round(u(5, 7), 1), "height_m": round(u(0.2, 0.3), 3), "north_m": 0.0,
                 "east_m": 0.0},
                {"type": "land"}]
    m = [{"type": "takeoff", "height_m": round(u(1.5, 3.0), 2), "duration_s": 3.0},
         {"type": "hover", "duration_s": round(u(5, 8), 1), "height_m": round(u(0.15, 0.22), 3)},
         {"type": "hover", "duration_s": round(u(4, 6), 1), "height_m": round(u(0.25, 0.4), 3)}]
    pool = []
    speed = u(4.0, 8.0)
    pts = [[round(u(-20, 20), 1), round(u(-20, 20), 1), round(u(2, 5), 1)] for _ in range(4)]
    pool.append({"type": "waypoints", "points": pts, "speed_mps": round(speed, 1), "pause_s": 1.0})
    pool.append({"type": "figure8", "size_m": round(u(10, 16), 1), "speed_mps": round(u(3, 6), 1), "laps": 1})
    pool.append({"type": "yaw_turn", "angle_deg": float(rng.choice([-180, 180, 270])), "rate_dps": 60})
    for ax in ("roll", "pitch", "yaw"):
        pool.append({"type": "doublet", "axis": ax, "amplitude": round(u(0.8, 1.5), 2), "repeats": 2})
    pool.append({"type": "doublet", "axis": "thrust", "amplitude": round(u(0.06, 0.1), 3), "repeats": 3})
    pool.append({"type": "chirp", "axis": "thrust", "amplitude": round(u(0.04, 0.07), 3), "duration_s": 8.0})
    pool.append({"type": "hover", "duration_s": round(u(5, 10), 1), "height_m": round(u(3, 6), 1)})
    order = rng.permutation(len(pool))
    m += [pool[i] for i in order]
    pts = [[round(u(-25, 25), 1), round(u(-25, 25), 1), round(u(2, 5), 1)] for _ in range(3)]
    m.append({"type": "waypoints", "points": pts, "speed_mps": round(u(5, 9), 1), "pause_s": 1.0})
    m.append({"type": "hover", "duration_s": round(u(4, 6), 1), "height_m": round(u(0.15, 0.3), 3), "north_m": 0.0,
              "east_m": 0.0})
    m.append({"type": "land"})
    return m


def draw_effect(name: str, rng: np.random.Generator, n_motors: int, perturbed: bool) -> tuple[list, dict]:
    """(sim effects, truth label) for one withheld effect with a random magnitude."""
    u = rng.uniform
    sign = rng.choice([-1.0, 1.0])
    if name == "none":
        return [], {"effect": "none", "motor": None}
    if name == "ground_effect":
        model = "cheeseman_bennett" if perturbed else "sanchez_cuevas"
        return [make_effect(name, {"model": model})], {"effect": name, "motor": None}
    if name == "rotor_drag":
        return [make_effect(name, {"c": u(0.7e-4, 2e-4)})], {"effect": name, "motor": None}
    if name == "frame_drag":
        return [make_effect(name, {"c": u(0.02, 0.05)})], {"effect": name, "motor": None}
    if name == "blade_flapping":
        return [make_effect(name, {"k_flap": u(1e-5, 3e-5)})], {"effect": name, "motor": None}
    if name == "mass_change":  # a payload carried throughout (drop_s = inf)
        return [make_effect("payload_drop", {"mass_kg": u(0.08, 0.2)})], {"effect": name, "motor": None}
    if name == "wind":
        gust = u(0.8, 1.5) if perturbed else u(0.2, 0.8)
        return [make_effect(name, {"speed": u(4.0, 8.0), "heading_deg": u(0, 360), "gust_sigma": gust})], \
            {"effect": name, "motor": None}
    if name == "battery_sag":
        return [make_effect(name, {"soc0": u(0.5, 1.0), "capacity_mah": u(800, 1500),
                                   "r_cell_ohm": u(0.01, 0.03)})], {"effect": name, "motor": None}
    if name == "motor_weak":
        m = int(rng.integers(n_motors)) + 1  # PX4's 1-based Motor N, as the verdict reports it
        return [make_effect(name, {"motor": m, "eta": u(0.75, 0.92)})], {"effect": name, "motor": m}
    if name == "com_offset":
        return [make_effect(name, {"x": sign * u(0.008, 0.03), "y": rng.choice([-1, 1]) * u(0.0, 0.03)})], \
            {"effect": name, "motor": None}
    if name == "motor_lag":
        return [make_effect(name, {"tau_s": u(0.08, 0.15)})], {"effect": name, "motor": None}
    if name == "actuator_delay":
        return [make_effect(name, {"delay_s": u(0.012, 0.05)})], {"effect": name, "motor": None}
    if name == "thrust_scale":
        return [make_effect(name, {"eps": sign * u(0.04, 0.12)})], {"effect": name, "motor": None}
    raise SystemExit(f"unknown effect {name}")


def fly_mission(k: int, names: list[str], args, out_dir: Path) -> list[dict]:
    rng = np.random.default_rng([args.seed, k])
    vehicle = "quad500" if args.perturbed else "sih_quadx"
    doc = {"name": f"gap_bench_{k}", "vehicle": vehicle, "seed": int(args.seed * 1000 + k),
           "mission": random_mission(rng, args.duration, getattr(args, "compact", False))}
    if args.perturbed:
        doc["physics"] = {"rate_hz": 1000.0}
    sc = scenario_from_dict(doc)
    sc = replace(sc, duration_s=None)
    effects, labels = [], []
    for name in names:
        e, lab = draw_effect(name, rng, sc.vehicle.rotor_count, args.perturbed)
        effects.append(e)
        labels.append(lab)
    seeds = [int(args.seed * 100000 + k * 100 + i) for i in range(len(names))]
    t0 = time.perf_counter()
    res = simulate_batch(sc, effects, seeds)
    sim_wall = time.perf_counter() - t0
    rows = []
    for b, (name, lab) in enumerate(zip(names, labels)):
        single = res.vehicle(b)
        noise_scale = float(rng.uniform(0.5, 2.0)) if args.perturbed else 1.0
        single.flightlog = build_flightlog(single, seed=seeds[b], noise_scale=noise_scale)
        path = out_dir / f"m{k}_{b:02d}_{name}.ulg"
        write_outputs(single, path)
        flog = read_log(path)
        truth = read_truth_sidecar(path)
        t1 = time.perf_counter()
        r = diagnose_gap(flog, n_boot=args.boot, seed=args.seed)
        diag_s = time.perf_counter() - t1
        v = r["verdict"]
        pred = v["effect"]
        correct = pred == lab["effect"] and (lab["motor"] is None or v.get("motor") == lab["motor"])
        rows.append({"mission": k, "truth": lab["effect"], "truth_motor": lab["motor"], "predicted": pred,
                     "predicted_motor": v.get("motor"), "confidence": v["confidence"], "correct": bool(correct),
                     "ambiguous_with": v.get("ambiguous_with", []),
                     "shrink": r["shrink"].get("fraction"), "replay": r["shrink"].get("replay"),
                     "log_s": flog.duration_s,
                     "best_heldout_reduction": next((e["heldout_reduction"] for e in r["effects"]
                                                     if e.get("heldout_reduction") is not None), None), "diagnose_s": diag_s, "noise_scale": noise_scale,
                     "truth_effects": truth.get("effects") if truth else None,
                     "params": next((e.get("summary") for e in r["effects"] if e["name"] == pred), None),
                     "fit_params": next((e.get("params") for e in r["effects"] if e["name"] == lab["effect"]), None)})
        print(f"  mission {k} {name:15s} -> {pred:15s} motor {v.get('motor')!s:4s} conf {v['confidence']:.2f} "
              f"shrink {_f(r['shrink'].get('fraction'))} diag {diag_s:.1f} s / {flog.duration_s:.0f} s log  "
              f"{rows[-1]['params'] or ''}  [truth {_truth(truth)}]", file=sys.stderr, flush=True)
    print(f"  mission {k}: {len(names)} flights simulated in {sim_wall:.1f} s", file=sys.stderr, flush=True)
    return rows


def _truth(truth: dict | None) -> str:
    if not truth:
        return "?"
    parts = []
    for e in truth.get("effects", []):
        p = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in e["params"].items()
             if k not in ("gust_length", "drag_c", "k_b", "z_min_over_r", "down", "efficiency", "exponent", "z")}
        parts.append(f"{e['name']} {p}")
    return "; ".join(parts) or "none"


def _f(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def summarise(rows: list[dict]) -> dict:
    labels = EFFECTS + ["none"]
    cols = labels + ["ambiguous"]
    conf = {t: {p: 0 for p in cols} for t in labels}
    for r in rows:
        p = r["predicted"] if r["predicted"] in cols else "none"
        if r["truth"] == "motor_weak" and p == "motor_weak" and not r["correct"]:
            p = "ambiguous"  # wrong motor: counted as a miss
        conf[r["truth"]][p] += 1
    eff_rows = [r for r in rows if r["truth"] != "none"]
    none_rows = [r for r in rows if r["truth"] == "none"]
    shr = [r["shrink"] for r in eff_rows if r["correct"] and r["shrink"] is not None]
    per3 = [r["diagnose_s"] * 180.0 / max(r["log_s"], 1.0) for r in rows]
    return {
        "flights": len(rows),
        "top1_accuracy": float(np.mean([r["correct"] for r in eff_rows])) if eff_rows else None,
        "top1_accuracy_incl_none": float(np.mean([r["correct"] for r in rows])) if rows else None,
        "none_false_positive_rate": float(np.mean([r["predicted"] != "none" for r in none_rows])) if none_rows else None,
        "mean_heldout_shrink_correct": float(np.mean(shr)) if shr else None,
        "min_heldout_shrink_correct": float(np.min(shr)) if shr else None,
        "diagnose_s_per_3min_mean": float(np.mean(per3)) if per3 else None,
        "diagnose_s_per_3min_max": float(np.max(per3)) if per3 else None,
        "confusion": conf,
    }


def print_summary(s: dict, out=sys.stdout) -> None:
    labels = [t for t in s["confusion"] if sum(s["confusion"][t].values())]
    cols = list(next(iter(s["confusion"].values())).keys())
    short = {c: c.replace("ground_effect", "ground").replace("actuator_delay", "delay").replace("battery_sag", "battery")
             .replace("thrust_scale", "thrust").replace("motor_weak", "weak").replace("com_offset", "com")
             .replace("rotor_drag", "drag").replace("motor_lag", "lag").replace("ambiguous", "ambig") for c in cols}
    print("confusion (rows truth, columns verdict):", file=out)
    print(f"{'':16s}" + "".join(f"{short[c]:>8s}" for c in cols), file=out)
    for t in labels:
        print(f"{t:16s}" + "".join(f"{s['confusion'][t][c]:8d}" for c in cols), file=out)
    for k in ("flights", "top1_accuracy", "top1_accuracy_incl_none", "none_false_positive_rate",
              "mean_heldout_shrink_correct", "min_heldout_shrink_correct", "diagnose_s_per_3min_mean",
              "diagnose_s_per_3min_max"):
        v = s[k]
        print(f"{k:32s} {v:.3f}" if isinstance(v, float) else f"{k:32s} {v}", file=out)


def run(args) -> dict:
    names = [n for n in args.effects.split(",") if n] if args.effects else list(EFFECTS)
    names += ["none"] * args.none_per_mission
    rows = []
    with tempfile.TemporaryDirectory(prefix="gap_bench_") as tmp:
        out_dir = Path(args.keep) if args.keep else Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        for k in range(args.missions):
            rows.extend(fly_mission(k, names, args, out_dir))
    s = summarise(rows)
    s["rows"] = rows
    s["args"] = vars(args)
    return s


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=3, help="random missions; each flies every effect once")
    p.add_argument("--effects", default="", help="comma-separated subset of effects (default: all nine)")
    p.add_argument("--none-per-mission", type=int, default=2, help="effect-free flights per mission")
    p.add_argument("--perturbed", action="store_true", help="generator differs from the diagnoser's simulator")
    p.add_argument("--duration", type=float, default=180.0, help="target flight length, s (informational)")
    p.add_argument("--boot", type=int, default=100, help="bootstrap resamples per diagnosis")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--compact", action="store_true", help="~90 s missions (the tests' small version)")
    p.add_argument("--json", help="write rows and summary here")
    p.add_argument("--keep", help="keep the ULogs (and truth sidecars) in this directory")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    s = run(args)
    s["wall_s"] = time.perf_counter() - t0
    print_summary(s)
    print(f"wall time {s['wall_s']:.0f} s")
    if args.json:
        from px4mix.gap.diagnose import sanitize
        from px4mix.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(sanitize(s), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
