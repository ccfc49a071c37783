#!/usr/bin/env python3
"""The nn with its inputs held to the training range (session 6), held out on RotorPy flights, fold by fold.

For each group of flights of one effect (``tools/validate_fit_rotorpy_effects.py`` makes them; its flight-wise
folds: fold k tests on flight k, validates on flight k + 1, trains on the rest), the baseline and the nn (default
``--motor-inputs auto``, inputs held; validation scored held) are fitted per fold, and the same nn is scored on the
test flight held at its stored range, not held (what it would extrapolate), and held at other margins (evaluation
only). Also the fraction of test samples outside the training range, which samples carry the nn's error, and
what ``fit``'s recommendation picks. Ratios are test MSE over the baseline's on the same split, fitted in the
same process (the machine's load does not enter them).

  python tools/validate_fit_rotorpy_range.py --flights-dir /tmp/fit_s4/eff --groups weak,aero,lift --json out.json
  python tools/validate_fit_rotorpy_range.py --flights-dir /tmp/fit_s3/eff --groups ground,battery --json out2.json
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MARGINS = (0.0, 0.25, 1.0)  # evaluation-only margins beside the stored one


def _mse_rows(art, ds, idx, hold=True) -> np.ndarray:
    from px4mix.models.artifact import forward

    x = ds.features_at(art.features, idx) if art.features else None
    return ((forward(art, ds.u[idx], x, hold=hold) - ds.y[idx]) ** 2).mean(axis=1)


def fold_row(ds, veh, split, k: int, motor_inputs=None) -> dict:
    from px4mix.models.nn_range import outside_range
    from px4mix.models.pipeline import FitConfig, fit_models, recommend
    from px4mix.models.thrust_curve import fit_thrust_curve

    curve = fit_thrust_curve(ds.subset(split["train"]), veh, seed=0, n_boot=0)
    cfg = FitConfig(progress=False, models=("baseline", "nn"), motor_inputs=motor_inputs)
    res, fitted, _ = fit_models(ds, split, {"kind": "flight", "fold": k}, cfg, veh, curve)
    art, t = fitted["nn"].artifact, split["test"]
    eb = _mse_rows(fitted["baseline"].artifact, ds, t)
    en = _mse_rows(art, ds, t)
    x = ds.features_at(art.features, t)
    rng = art.meta["input_range"]
    out = (x < np.asarray(rng["feature_min"])) | (x > np.asarray(rng["feature_max"]))
    o = out.any(axis=1)
    row = {"fold": k, "test_flight": ds.flights[int(ds.flight[t[0]])],
           "val_flight": ds.flights[int(ds.flight[split["val"][0]])],
           "baseline": float(eb.mean()), "nn held": float(en.mean()), "nn not held": float(_mse_rows(art, ds, t, False).mean()),
           "per_motor_inputs": bool(art.motor_inputs), "best_epoch": res["nn"]["best_epoch"],
           "val nn/baseline": res["nn"]["mse"]["val"] / res["baseline"]["mse"]["val"],
           "outside": outside_range(art, x),
           "nn/baseline inside": float(en[~o].mean() / eb[~o].mean()) if (~o).any() else None,
           "nn/baseline outside": float(en[o].mean() / eb[o].mean()) if o.any() else None,
           "nn error share outside": float(en[o].sum() / en.sum()) if o.any() else 0.0,
           "recommended": recommend(res, {"kind": "flight"}, 3)[0]}
    for m in MARGINS:
        a2 = copy.deepcopy(art)
        a2.meta["input_range"]["margin"] = m
        row[f"nn held margin {m:g}"] = float(_mse_rows(a2, ds, t).mean())
    return row


def ownsim_logs(n: int = 5):
    """px4mix's own simulator, ground effect: session 4/5's low hovers at a different place and heading per flight
    (BENCHMARKS.md "## fitting (session 5)": /tmp/fit_s5/ownsim5.py), 250 Hz. Returns (logs, vehicle)."""
    import px4mix.sim as sim
    from px4mix.sim.scenario import ground_effect_hops, scenario_from_dict

    scs = [scenario_from_dict(ground_effect_hops(k)) for k in range(n)]
    return [sim.simulate(sc).flightlog for sc in scs], scs[0].vehicle


def run_group(paths, tag: str, n_folds: int = 3, motor_inputs=None, vehicle=None) -> dict:
    """``paths``: flight logs (files or FlightLog objects)."""
    from tools.validate_fit_rotorpy_effects import fold_splits
    from px4mix.models.dataset import DatasetConfig, build_dataset
    from px4mix.models.pipeline import load_logs, vehicle_for

    logs = load_logs(paths)
    veh, _ = vehicle_for(logs, vehicle)
    ds = build_dataset(logs, veh, DatasetConfig(wrench_source="kinematic"))
    rows = []
    for k, split in enumerate(fold_splits(ds, n_folds)):
        r = fold_row(ds, veh, split, k, motor_inputs)
        rows.append(r)
        b = r["baseline"]
        print(f"  {tag} fold {k}: nn/baseline held {r['nn held'] / b:.3f}, not held {r['nn not held'] / b:.3f}; "
              f"{100 * r['outside']['fraction']:.1f} % of the test samples outside; recommended {r['recommended']}",
              file=sys.stderr, flush=True)
    names = [n for n in rows[0] if n.startswith("nn ") and isinstance(rows[0][n], float) and "/" not in n and "share" not in n]
    return {"pooled": {n: sum(r[n] for r in rows) / sum(r["baseline"] for r in rows) for n in names},
            "per_fold": {n: [round(r[n] / r["baseline"], 3) for r in rows] for n in names},
            "outside_fraction": [round(r["outside"]["fraction"], 3) for r in rows],
            "held_fraction": [round(r["outside"]["fraction_held"], 3) for r in rows], "folds": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights-dir", default=None, help="directory with e_<group>_<k>.ulg (+ .truth.json)")
    ap.add_argument("--groups", default="weak,aero,lift",
                    help="comma list of groups (weak, aero, lift, ground, battery; ownsim: px4mix's own simulator, "
                         "ground effect, simulated here)")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--motor-inputs", default="auto", help="auto (default) or none")
    ap.add_argument("--json", default=None, help="write the results here")
    a = ap.parse_args(argv)
    mi = None if a.motor_inputs == "auto" else ()
    out = {}
    for g in a.groups.split(","):
        c0, t0 = time.process_time(), time.time()
        veh = None
        if g == "ownsim":
            paths, veh = ownsim_logs()
        else:
            paths = sorted(str(p) for p in Path(a.flights_dir or ".").glob(f"e_{g}_*.ulg"))
            if not paths:
                print(f"{a.flights_dir}: no e_{g}_*.ulg", file=sys.stderr)
                return 2
        r = run_group(paths, g, a.folds, mi, veh)
        r.update({"flights": [p if isinstance(p, str) else p.meta.path for p in paths], "cpu_s": round(time.process_time() - c0, 1), "wall_s": round(time.time() - t0, 1),
                  "load": os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())})
        out[g] = r
        print(g, json.dumps({k: r[k] for k in ("pooled", "per_fold", "outside_fraction", "cpu_s", "load")}), flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
