#!/usr/bin/env python3
"""Do ident's suggested rate-loop gains keep their stated margins on the TRUE plant? (issue 16 item 6, RotorPy.)

For each RotorPy flight of an ``ident_coverage.py --rotorpy`` set (same --seed/--n/--inertia-*: read back from
the generator's cache) ident identifies roll, pitch and yaw, px4mix.ident.gains suggests PX4 rate-PID gains from
the identified K, tau and delay with its stated margins (PM >= 45 deg, GM >= 6 dB), and the same PID is closed
around the true plant of that flight: K_true = (N m per unit of the log's allocation) / I_true, tau_true and
delay_true as RotorPy flew them (ident_coverage's truth, delay incl. the generator's one-step ESC hold).
Reported per (flight, axis): stated and true phase / gain margins, closed-loop stability on the truth.

  python tools/ident_gains_check.py [--n 10] [--seed 51] [--inertia-min 0.6 --inertia-max 1.6] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--seed", type=int, default=51)
    ap.add_argument("--inertia-min", type=float, default=0.6)
    ap.add_argument("--inertia-max", type=float, default=1.6)
    ap.add_argument("--out")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import control

    from px4mix.ident.data import Loop
    from px4mix.ident.gains import _loop, suggest_gains
    from px4mix.ident.run import IdentConfig, identify, moment_per_unit
    from px4mix.logs import read_log
    from tools.ident_coverage import _rotorpy_flight

    rng = np.random.default_rng(args.seed)
    tmp = tempfile.mkdtemp()
    rows = []
    for i in range(args.n):
        tau = float(rng.uniform(0.02, 0.08))
        delay = float(rng.uniform(0.0, 0.03))
        scale = rng.uniform(args.inertia_min, args.inertia_max, 3)
        path = os.path.join(tmp, f"f{i}.ulg")
        inertia, tau_t, delay_t = _rotorpy_flight(path, tau, delay, args.seed * 1000 + i, 60.0, 16.0, 60.0, scale)
        flog = read_log(path)
        res = identify([flog], IdentConfig(loop=Loop.RATE, models=("arx",), block_s=6.0))
        sugg = suggest_gains(res, flog)
        for ax, s in sugg["axes"].items():
            k_true = moment_per_unit(flog, ax)[0] / inertia[ax]
            L = _loop(k_true, tau_t, delay_t, s["P"], s["I"], s["D"])
            gm, pm, _, _ = control.margin(L)
            stable = bool(np.all(np.real(control.poles(control.feedback(L, 1))) < 0))
            row = {"flight": i, "axis": ax, "P": s["P"], "I": s["I"], "D": s["D"], "crossover_hz": s["crossover_hz"],
                   "stated_pm_deg": s["phase_margin_deg"], "stated_gm_db": s["gain_margin_db"],
                   "true_pm_deg": float(pm), "true_gm_db": float(20 * math.log10(gm)) if gm and np.isfinite(gm)
                   else None, "stable_on_truth": stable,
                   "identified": {k: res["axes"][ax]["physical"][k] for k in ("K", "tau_s", "delay_s")},
                   "truth": {"K": k_true, "tau_s": tau_t, "delay_s": delay_t}}
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    pm_err = [r["true_pm_deg"] - r["stated_pm_deg"] for r in rows]
    summary = {"n": len(rows), "stable_on_truth": int(sum(r["stable_on_truth"] for r in rows)),
               "true_pm_ge_45": int(sum(r["true_pm_deg"] >= 45.0 for r in rows)),
               "true_gm_ge_6": int(sum((r["true_gm_db"] or math.inf) >= 6.0 for r in rows)),
               "median_pm_true_minus_stated_deg": float(np.median(pm_err)) if rows else None,
               "min_true_pm_deg": float(min(r["true_pm_deg"] for r in rows)) if rows else None,
               "min_true_gm_db": float(min((r["true_gm_db"] or math.inf) for r in rows)) if rows else None,
               "loadavg": round(os.getloadavg()[0], 1)}
    print(json.dumps(summary, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"summary": summary, "rows": rows, "args": vars(args)}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
