#!/usr/bin/env python3
"""Issue-11 suites for `px4mix gap` on px4mix's own generator: one effect at a time, two effects at once and
faults with an onset, each flight written as a ULog with the nominal parameters only (effects withheld), read back
and diagnosed. Prints top-1 (primary), recall of every true effect in the reported set, `none` false positives,
onset error, held-out shrink, time per 3 minutes of log, and the reliability table + ECE of the confidence.

--perturbed: another vehicle (quad500), physics at 1000 Hz, sensor noise x0.5..2, Cheeseman-Bennett ground
effect, stronger gusts (tools/gap_sim_flights.py's perturbations). --json keeps every row (the calibration fit in
px4mix.gap.confidence reads them: python tools/gap_suites.py --fit-calibration rows.json ...).

  python tools/gap_suites.py --suite two --missions 2 --perturbed --json two.json
  python tools/gap_suites.py --dir /tmp/rp_pairs --json rp.json      # diagnose ULogs + truth sidecars of any
                                                                      # generator (tools/rotorpy_gen/generate.py)
  python tools/gap_suites.py --fit-calibration a.json b.json          # logistic fit of the confidence evidence
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _bench():
    spec = importlib.util.spec_from_file_location("gap_sim_flights", HERE / "gap_sim_flights.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gap_sim_flights"] = mod
    spec.loader.exec_module(mod)
    return mod


SINGLE = ["thrust_scale", "motor_weak", "com_offset", "ground_effect", "rotor_drag", "frame_drag", "wind",
          "battery_sag", "motor_lag", "actuator_delay", "blade_flapping", "mass_change"]
# pairs whose members a rich flight can tell apart (not nested: wind nests the drags, battery_sag thrust_scale)
PAIRS = [("wind", "motor_weak"), ("com_offset", "thrust_scale"), ("ground_effect", "motor_weak"),
         ("rotor_drag", "com_offset"), ("battery_sag", "motor_weak"), ("blade_flapping", "thrust_scale"),
         ("mass_change", "com_offset"), ("actuator_delay", "wind"), ("motor_lag", "com_offset"),
         ("frame_drag", "motor_weak")]
ONSET = ["motor_fault", "payload_drop"]


def draw(bench, name: str, rng, n_motors: int, perturbed: bool, duration_s: float):
    """(sim effects, truth labels) for one named case; onset cases carry onset_s in sim time."""
    if name == "motor_fault":
        m = int(rng.integers(n_motors)) + 1
        start = float(rng.uniform(0.35, 0.8) * duration_s)
        e = bench.make_effect("motor_weak", {"motor": m, "eta": float(rng.uniform(0.6, 0.85)), "start": start})
        return [e], [{"effect": "motor_weak", "motor": m, "onset_s": start}]
    if name == "payload_drop":
        drop = float(rng.uniform(0.3, 0.7) * duration_s)
        e = bench.make_effect("payload_drop", {"mass_kg": float(rng.uniform(0.1, 0.25)), "drop_s": drop})
        return [e], [{"effect": "mass_change", "motor": None, "onset_s": drop}]
    if name == "none":
        return [], []
    if name == "translational_lift":  # not in the diagnoser's library: the right answer is unknowable
        return [bench.make_effect(name, {"k_h": float(rng.uniform(2e-3, 4e-3))})], [{"effect": name, "motor": None,
                                                                                    "onset_s": None}]
    if name.startswith("small_"):  # near the detection threshold: where confidence must fall
        base = name[len("small_"):]
        u = rng.uniform
        p = {"thrust_scale": {"eps": float(rng.choice([-1, 1]) * u(0.005, 0.02))},
             "motor_weak": {"motor": int(rng.integers(n_motors)) + 1, "eta": u(0.96, 0.99)},
             "com_offset": {"x": float(rng.choice([-1, 1]) * u(0.001, 0.004)), "y": 0.0},
             "rotor_drag": {"c": u(1e-5, 3e-5)}, "wind": {"speed": u(0.5, 1.5), "heading_deg": u(0, 360)},
             "motor_lag": {"tau_s": u(0.065, 0.075)}, "actuator_delay": {"delay_s": u(0.006, 0.012)},
             "frame_drag": {"c": u(0.002, 0.006)}}[base]
        lab = {"effect": base, "motor": p.get("motor") if base == "motor_weak" else None, "onset_s": None}
        return [bench.make_effect(base, p)], [lab]
    effs, lab = bench.draw_effect(name, rng, n_motors, perturbed)
    return effs, [{**lab, "onset_s": None}]


def cases_for(suite: str) -> list[list[str]]:
    if ":" in suite:  # "custom:a+b,c": the listed cases only
        return [c.split("+") for c in suite.split(":", 1)[1].split(",")]
    if suite == "single":
        return [[n] for n in SINGLE] + [["none"]] * 2
    if suite == "two":
        return [list(p) for p in PAIRS]
    if suite == "hard":  # threshold magnitudes and an effect outside the library: the calibration's tuning set
        return [["small_" + n] for n in ("thrust_scale", "motor_weak", "com_offset", "rotor_drag", "wind",
                                         "motor_lag", "actuator_delay", "frame_drag")] + \
            [["translational_lift"], ["translational_lift", "com_offset"], ["none"]]
    if suite == "onset":
        return [[n] for n in ONSET] * 2 + [["none"]]
    raise SystemExit(f"unknown suite {suite}")


def fly(k: int, suite: str, args, out_dir: Path, bench) -> list[dict]:
    from px4mix.gap import diagnose_gap
    from px4mix.logs import read_log
    from px4mix.sim import scenario_from_dict, simulate_batch
    from px4mix.sim.recorder import build_flightlog, write_outputs

    rng = np.random.default_rng([args.seed, k, hash(suite) % 1000])
    vehicle = "quad500" if args.perturbed else "sih_quadx"
    doc = {"name": f"gap_suite_{suite}_{k}", "vehicle": vehicle, "seed": int(args.seed * 1000 + k),
           "mission": bench.random_mission(rng, 180.0, args.compact)}
    if args.perturbed:
        doc["physics"] = {"rate_hz": 1000.0}
    sc = replace(scenario_from_dict(doc), duration_s=None)
    cases = cases_for(suite)
    from px4mix.sim.scenario import compile_mission

    duration = compile_mission(sc, 0.01).duration_s  # onsets are drawn inside the mission
    effects, truths = [], []
    for names in cases:
        es, ts = [], []
        for n in names:
            e, t = draw(bench, n, rng, sc.vehicle.rotor_count, args.perturbed, duration)
            es += e
            ts += t
        effects.append(es)
        truths.append(ts)
    seeds = [int(args.seed * 100000 + k * 100 + i) for i in range(len(cases))]
    res = simulate_batch(sc, effects, seeds)
    rows = []
    for b, (names, truth) in enumerate(zip(cases, truths)):
        single = res.vehicle(b)
        noise = float(rng.uniform(0.5, 2.0)) if args.perturbed else 1.0
        single.flightlog = build_flightlog(single, seed=seeds[b], noise_scale=noise)
        path = out_dir / f"{suite}_m{k}_{b:02d}_{'+'.join(names)}.ulg"
        write_outputs(single, path)
        flog = read_log(path)
        t_off = _log_time_offset(single, flog)
        t1, c1 = time.perf_counter(), time.process_time()
        r = diagnose_gap(flog, n_boot=args.boot, seed=args.seed)
        rows.append(score_row(r, truth, names, suite, k, time.perf_counter() - t1, flog.duration_s, t_off, noise))
        rows[-1]["diagnose_cpu_s"] = time.process_time() - c1
        x = rows[-1]
        print(f"  {suite} m{k} {'+'.join(names):28s} -> {x['primary']:15s} {x['primary_motor']!s:4s} also "
              f"{','.join(x['also']) or '-':22s} conf {x['confidence']:.2f} right {x['primary_right']!s:5s} "
              f"all {x['all_found']!s:5s} onset err {_f(x['onset_error_s'])} shrink {_f(x['shrink'])} "
              f"{x['diagnose_s']:.1f} s ({x['diagnose_cpu_s']:.1f} s CPU)", file=sys.stderr, flush=True)
    return rows


def truth_labels(truth: dict | None) -> list[dict]:
    """Diagnoser labels of a truth sidecar's effects (px4mix.sim or tools/rotorpy_gen): a payload carried the
    whole flight is a mass_change, one dropped is a mass_change with an onset; motor = PX4 Motor N."""
    out = []
    for e in (truth or {}).get("effects", []):
        name, p = e["name"], e.get("params", {})
        onset = e.get("onset_s")
        if onset is None:
            sched = e.get("schedule") or {}
            onset = sched.get("start_s") or None
        if name == "payload_drop":
            name = "mass_change"
            onset = p.get("drop_s") if p.get("drop_s") not in (None, float("inf")) else None
        out.append({"effect": name, "motor": int(p["motor"]) if name == "motor_weak" else None, "onset_s": onset})
    return out


def diagnose_dir(directory: str, args) -> list[dict]:
    from px4mix.gap import diagnose_gap
    from px4mix.logs import read_log
    from px4mix.logs.sidecar import read_truth_sidecar

    rows = []
    for path in sorted(Path(directory).glob("*.ulg")):
        truth = read_truth_sidecar(path)
        labels = truth_labels(truth)
        flog = read_log(path)
        t1, c1 = time.perf_counter(), time.process_time()
        r = diagnose_gap(flog, n_boot=args.boot, seed=args.seed)
        names = [x["effect"] + ("@onset" if x["onset_s"] else "") for x in labels] or ["none"]
        rows.append(score_row(r, labels, names, Path(directory).name, 0, time.perf_counter() - t1, flog.duration_s,
                              0.0, (truth or {}).get("noise_scale")))
        rows[-1]["diagnose_cpu_s"] = time.process_time() - c1
        rows[-1]["log"] = str(path)
        rows[-1]["supported"] = r["verdict"].get("supported", True)
        x = rows[-1]
        print(f"  {path.stem:34s} -> {x['primary']:15s} {x['primary_motor']!s:4s} also {','.join(x['also']) or '-':22s}"
              f" conf {x['confidence']:.2f} right {x['primary_right']!s:5s} all {x['all_found']!s:5s} onset err "
              f"{_f(x['onset_error_s'])} shrink {_f(x['shrink'])} {x['diagnose_cpu_s']:.1f} s CPU"
              + ("" if x["supported"] else "  UNSUPPORTED: " + r["verdict"]["reason"][:120]), file=sys.stderr,
              flush=True)
    return rows


def _log_time_offset(single, flog) -> float:
    """Log time minus simulator time (the ULog's timestamps may not start at the simulator's t = 0)."""
    from px4mix.flightlog import SignalName

    t_sim = np.asarray(single.trace["t_s"])
    s = flog[SignalName.MOTOR_OUTPUT]
    return float(s.t_s[0] - t_sim[0]) if abs(float(s.t_s[0] - t_sim[0])) > 1e-3 else 0.0


def score_row(r: dict, truth: list[dict], names, suite, k, diag_s, log_s, t_off, noise) -> dict:
    v = r["verdict"]
    reported = ([{"effect": v["effect"], "motor": v.get("motor"), "onset_s": v.get("onset_s")}]
                if v["effect"] not in ("none", "ambiguous") else [])
    if v["effect"] == "ambiguous":
        reported += [{"effect": e, "motor": v.get("motor"), "onset_s": None} for e in v.get("ambiguous_with", [])]
    reported += [{"effect": a["effect"], "motor": a.get("motor"), "onset_s": a.get("onset_s")} for a in v.get("also", [])]

    def match(t, rep):
        return rep["effect"] == t["effect"] and (t.get("motor") is None or rep.get("motor") == t["motor"])

    primary = reported[0] if v["effect"] not in ("none", "ambiguous") and reported else None
    if not truth:
        right = v["effect"] == "none"
    else:
        right = primary is not None and any(match(t, primary) for t in truth)
    found = [any(match(t, rep) for rep in reported) for t in truth]
    onset_err = None
    for t in truth:
        if t.get("onset_s") is not None:
            rep = next((x for x in reported if match(t, x)), None)
            if rep is not None and rep.get("onset_s") is not None:
                onset_err = abs(rep["onset_s"] - (t["onset_s"] + t_off))
    ev = v.get("confidence_evidence") or {}
    return {"suite": suite, "mission": k, "case": "+".join(names), "truth": truth, "primary": v["effect"],
            "primary_motor": v.get("motor"), "also": [a["effect"] for a in v.get("also", [])],
            "confidence": v["confidence"], "confidence_raw": v.get("confidence_raw", v["confidence"]),
            "evidence": ev, "primary_right": bool(right), "all_found": bool(all(found)) if truth else None,
            "found": found, "onset_error_s": onset_err, "shrink": r["shrink"].get("fraction"),
            "replay": r["shrink"].get("replay"), "diagnose_s": diag_s, "log_s": log_s, "noise_scale": noise,
            "shares": [v.get("share")] + [a["share"] for a in v.get("also", [])],
            "forward": (r.get("selection") or {}).get("forward"),
            "effects": [{k: e.get(k) for k in ("name", "heldout_reduction", "ci", "selection_freq", "share", "onset_s")}
                        for e in r.get("effects", [])]}


def _f(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def summarise(rows: list[dict]) -> dict:
    from px4mix.gap.calibration import expected_calibration_error, reliability_table

    eff = [r for r in rows if r["truth"]]
    none = [r for r in rows if not r["truth"]]
    two = [r for r in eff if len(r["truth"]) >= 2]
    ons = [r["onset_error_s"] for r in eff if any(t.get("onset_s") is not None for t in r["truth"])]
    shr = [r["shrink"] for r in eff if r["primary_right"] and r["shrink"] is not None]
    per3 = [r["diagnose_s"] * 180.0 / max(r["log_s"], 1.0) for r in rows]
    per3_cpu = [r.get("diagnose_cpu_s", np.nan) * 180.0 / max(r["log_s"], 1.0) for r in rows]
    recall = {}
    for r in eff:
        for t, f in zip(r["truth"], r["found"]):
            recall.setdefault(t["effect"], []).append(f)
    conf = np.array([r["confidence"] for r in rows])
    right = np.array([r["primary_right"] for r in rows])
    return {
        "flights": len(rows),
        "top1_primary": float(np.mean([r["primary_right"] for r in eff])) if eff else None,
        "none_false_positive_rate": float(np.mean([r["primary"] != "none" for r in none])) if none else None,
        "both_found_two_effect": float(np.mean([r["all_found"] for r in two])) if two else None,
        "recall_by_effect": {k: float(np.mean(v)) for k, v in sorted(recall.items())},
        "onset_error_s": {"n": len(ons), "found": sum(o is not None for o in ons),
                          "mean": float(np.mean([o for o in ons if o is not None])) if any(o is not None for o in ons) else None,
                          "max": float(np.max([o for o in ons if o is not None])) if any(o is not None for o in ons) else None,
                          "within_0.5s": float(np.mean([o is not None and o <= 0.5 for o in ons])) if ons else None},
        "mean_heldout_shrink_right": float(np.mean(shr)) if shr else None,
        "diagnose_s_per_3min_mean": float(np.mean(per3)) if per3 else None,
        "diagnose_s_per_3min_max": float(np.max(per3)) if per3 else None,
        "diagnose_cpu_s_per_3min_mean": float(np.mean(per3_cpu)) if per3 else None,
        "diagnose_cpu_s_per_3min_max": float(np.max(per3_cpu)) if per3 else None,
        "ece": expected_calibration_error(conf, right) if rows else None,
        "reliability": reliability_table(conf, right, bins=(0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0)) if rows else [],
        "primary_confusion": _confusion(rows),
    }


def _confusion(rows):
    out = {}
    for r in rows:
        t = "+".join(x["effect"] for x in r["truth"]) or "none"
        p = r["primary"] + ("+" + "+".join(r["also"]) if r["also"] else "")
        out.setdefault(t, {}).setdefault(p, 0)
        out[t][p] += 1
    return out


def print_summary(s: dict, out=sys.stdout) -> None:
    for k in ("flights", "top1_primary", "none_false_positive_rate", "both_found_two_effect",
              "mean_heldout_shrink_right", "diagnose_s_per_3min_mean", "diagnose_s_per_3min_max",
              "diagnose_cpu_s_per_3min_mean", "diagnose_cpu_s_per_3min_max", "ece"):
        v = s[k]
        print(f"{k:30s} {v:.3f}" if isinstance(v, float) else f"{k:30s} {v}", file=out)
    print(f"{'onset_error_s':30s} {s['onset_error_s']}", file=out)
    print(f"{'recall_by_effect':30s} {s['recall_by_effect']}", file=out)
    print("reliability (confidence bin: n, mean confidence, fraction right):", file=out)
    for b in s["reliability"]:
        if b["n"]:
            print(f"  [{b['lo']:.1f}, {b['hi']:.1f}) n {b['n']:3d}  conf {b['mean_confidence']:.2f}  right "
                  f"{b['accuracy']:.2f}", file=out)
    print("verdicts (truth -> primary+also: count):", file=out)
    for t, d in s["primary_confusion"].items():
        print(f"  {t:28s} " + ", ".join(f"{p}: {n}" for p, n in d.items()), file=out)


def _rows_with_evidence(paths: list[str]) -> list[dict]:
    rows = [r for p in paths for r in json.loads(Path(p).read_text())["rows"] if r.get("evidence")]
    for r in rows:  # rows from before the evidence carried these
        r["evidence"].setdefault("shrink", r.get("shrink") or 0.0)
        r["evidence"].setdefault("best_heldout", max([e.get("heldout_reduction") or 0.0 for e in r.get("effects") or []]
                                                     or [0.0]))
    return rows


def check_calibration(paths: list[str], coef: dict | None = None) -> dict:
    """The confidence px4mix.gap.confidence (or ``coef``) gives each row's evidence: reliability table and ECE."""
    from px4mix.gap import confidence as C
    from px4mix.gap.calibration import expected_calibration_error, reliability_table

    coef = coef or {"EFFECT": C.EFFECT_COEF, "NONE": C.NONE_COEF}
    rows = _rows_with_evidence(paths)
    conf = []
    for r in rows:
        f = r["evidence"]
        none = r["primary"] == "none"
        x = C.none_design(f) if none else C.effect_design(f)
        conf.append(1 / (1 + np.exp(-float(np.dot(coef["NONE" if none else "EFFECT"], x)))))
    right = np.array([r["primary_right"] for r in rows])
    bins = (0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0)
    return {"n": len(rows), "ece": expected_calibration_error(np.array(conf), right),
            "ece_raw": expected_calibration_error(np.array([r["evidence"]["raw"] for r in rows]), right),
            "table": reliability_table(np.array(conf), right, bins)}


def fit_calibration(paths: list[str], check: list[str] | None = None) -> None:
    """Logistic fit of px4mix.gap.confidence's evidence on benchmark rows; prints the coefficients to paste and,
    with ``check``, the reliability table and ECE they give on rows they were not fitted on."""
    from px4mix.gap.calibration import expected_calibration_error, fit_logistic
    from px4mix.gap.confidence import effect_design, none_design

    rows = _rows_with_evidence(paths)
    coef = {}
    for kind, design in (("EFFECT", effect_design), ("NONE", none_design)):
        sel = [r for r in rows if (r["primary"] == "none") == (kind == "NONE")]
        if not sel:
            continue
        X = np.array([design(r["evidence"]) for r in sel], dtype=float)
        y = np.array([r["primary_right"] for r in sel])
        b = fit_logistic(X[:, 1:], y, ridge=1.0)
        p = 1 / (1 + np.exp(-(X @ b)))
        coef[kind] = tuple(round(float(x), 3) for x in b)
        print(f"{kind}_COEF = {coef[kind]}  # n {len(sel)}, right {y.mean():.2f}, "
              f"in-sample ECE {expected_calibration_error(p, y):.3f}")
    for label, c in (("current px4mix.gap.confidence", None), ("just fitted", coef if len(coef) == 2 else None)):
        if check and (c is not None or label.startswith("current")):
            out = check_calibration(check, c)
            print(f"check on {', '.join(check)} with {label}: n {out['n']}, ECE {out['ece']:.3f} "
                  f"(raw bootstrap frequency: {out['ece_raw']:.3f})")
            for b in out["table"]:
                if b["n"]:
                    print(f"  [{b['lo']:.1f}, {b['hi']:.1f}) n {b['n']:3d}  conf {b['mean_confidence']:.2f}  "
                          f"right {b['accuracy']:.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="two", help="single | two | onset (comma-separated for several)")
    p.add_argument("--missions", type=int, default=1)
    p.add_argument("--perturbed", action="store_true")
    p.add_argument("--compact", action="store_true", help="~90 s missions")
    p.add_argument("--boot", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    p.add_argument("--keep")
    p.add_argument("--dir", nargs="+", help="diagnose these directories of ULogs + truth sidecars instead")
    p.add_argument("--fit-calibration", nargs="+", metavar="ROWS_JSON")
    p.add_argument("--check", nargs="+", metavar="ROWS_JSON", help="with --fit-calibration: rows to check it on")
    args = p.parse_args(argv)
    if args.fit_calibration:
        fit_calibration(args.fit_calibration, args.check)
        return 0
    bench = _bench()
    t0 = time.perf_counter()
    rows = []
    if args.dir:
        for d in args.dir:
            rows += diagnose_dir(d, args)
    else:
        with tempfile.TemporaryDirectory(prefix="gap_suites_") as tmp:
            out_dir = Path(args.keep) if args.keep else Path(tmp)
            out_dir.mkdir(parents=True, exist_ok=True)
            for suite in (args.suite.split(";") if ":" in args.suite else args.suite.split(",")):
                for k in range(args.missions):
                    rows += fly(k, suite, args, out_dir, bench)
    s = summarise(rows)
    s["wall_s"] = time.perf_counter() - t0
    print_summary(s)
    print(f"wall time {s['wall_s']:.0f} s")
    if args.json:
        from px4mix.gap.diagnose import sanitize
        from px4mix.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(sanitize({**s, "rows": rows, "args": vars(args)}), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
