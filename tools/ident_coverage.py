#!/usr/bin/env python3
"""Coverage of `ident`'s 95 % intervals (rate-plant inertia, motor tau, delay) on flights with known truth.

Each flight draws a motor lag tau in [20, 80] ms, an actuator delay in [0, 30] ms (rounded to the 2 ms physics
step) and a seed, flies a 40 s roll/pitch chirp mission in px4mix's simulator (or, with --rotorpy, in RotorPy
through tools/rotorpy_gen with its own missions, which carry no chirps), writes the ULog, reads it back and runs
the physical fit with jackknife intervals. Coverage = fraction of (flight, axis) intervals containing the truth;
a calibrated 95 % interval covers ~95 % (binomial 95 % range for n = 40 is about 88-100 %).
Truth of the delay as logged (px4mix sim): actuator delay - half a physics step (the motor lag is applied at the
end of each step). The recorder stamps the rate after a step with the step's end time since session 3 (before, it
stamped the start time and the logged delay was one controller period shorter).

  python tools/ident_coverage.py [--n 20] [--seed 0] [--rotorpy]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def _px4mix_flight(path, tau, delay, seed):
    from px4mix.sim.effects import parse_effects
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import scenario_from_dict
    from px4mix.sim.simulator import simulate

    chirps = []
    for _ in range(3):
        chirps += [{"type": "chirp", "axis": ax, "amplitude": 0.8, "f0_hz": 0.5, "f1_hz": 6.0, "duration_s": 6.0}
                   for ax in ("roll", "pitch")]
    sc = scenario_from_dict({"name": "cov", "vehicle": "sih_quadx", "seed": seed, "mission": [
        {"type": "takeoff", "height_m": 4.0, "duration_s": 3.0}, {"type": "hover", "duration_s": 1.0}, *chirps,
        {"type": "land"}]})
    res = simulate(sc, effects=parse_effects(f"motor_lag:tau_s={tau},actuator_delay:delay_s={delay}"))
    write_outputs(res, path)
    phys = sc.physics
    d_log = round(delay * phys.rate_hz) / phys.rate_hz - 0.5 / phys.rate_hz
    return {"roll": sc.vehicle.inertia_kgm2[0], "pitch": sc.vehicle.inertia_kgm2[1]}, tau, d_log


def _rotorpy_flight(path, tau, delay, seed):
    from tools.rotorpy_gen import FlightConfig, NominalVehicle
    from tools.rotorpy_gen.suites import generate_flight

    cfg = FlightConfig(f"cov{seed}", seed=seed, duration_s=60.0, effects=(
        {"name": "motor_lag", "params": {"tau_s": tau}}, {"name": "actuator_delay", "params": {"delay_s": delay}}))
    generate_flight(cfg, path, cache_dir=None)
    p = NominalVehicle().px4_params()
    return {"roll": p["SIH_IXX"], "pitch": p["SIH_IYY"]}, tau, delay  # RotorPy delay: as configured (see README)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rotorpy", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from px4mix.ident.data import Loop
    from px4mix.ident.run import IdentConfig, physical_parameters
    from px4mix.logs import read_log

    rng = np.random.default_rng(args.seed)
    tmp = tempfile.mkdtemp()
    rows, t0 = [], time.perf_counter()
    for i in range(args.n):
        tau = float(rng.uniform(0.02, 0.08))
        delay = float(rng.uniform(0.0, 0.03))
        path = os.path.join(tmp, f"f{i}.ulg")
        fly = _rotorpy_flight if args.rotorpy else _px4mix_flight
        inertia, tau_t, delay_t = fly(path, tau, delay, args.seed * 1000 + i)
        flog = read_log(path)
        for ax in ("roll", "pitch"):
            p = physical_parameters([flog], ax, IdentConfig(loop=Loop.RATE, block_s=6.0))
            ci = p["intervals"]
            row = {"flight": i, "axis": ax, "truth": {"inertia_kgm2": inertia[ax], "tau_s": tau_t, "delay_s": delay_t}}
            for k in ("inertia_kgm2", "tau_s", "delay_s"):
                lo, hi = ci[k]["ci95"]
                row[k] = {"estimate": p[k], "ci95": [lo, hi], "covered": bool(lo <= row["truth"][k] <= hi),
                          "rel_err": abs(p[k] - row["truth"][k]) / abs(row["truth"][k]) if row["truth"][k] else None}
            rows.append(row)
        print(json.dumps(rows[-2:]), file=sys.stderr, flush=True)
    summary = {k: {"coverage": float(np.mean([r[k]["covered"] for r in rows])),
                   "median_rel_err": float(np.median([r[k]["rel_err"] for r in rows if r[k]["rel_err"] is not None])),
                   "max_rel_err": float(np.max([r[k]["rel_err"] for r in rows if r[k]["rel_err"] is not None]))}
               for k in ("inertia_kgm2", "tau_s", "delay_s")}
    print(json.dumps({"simulator": "rotorpy" if args.rotorpy else "px4mix", "n_intervals": len(rows),
                      "summary": summary, "wall_s": round(time.perf_counter() - t0, 1),
                      "loadavg": round(os.getloadavg()[0], 1)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
