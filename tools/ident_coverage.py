#!/usr/bin/env python3
"""Coverage of `ident`'s 95 % intervals (rate-plant inertia, motor tau, delay) on flights with known truth.

Each flight draws a motor lag tau in [20, 80] ms, an actuator delay in [0, 30] ms (rounded to the 2 ms physics
step) and a seed, flies a 40 s roll/pitch chirp mission in px4mix's simulator (or, with --rotorpy, in RotorPy
through tools/rotorpy_gen with its own missions, which carry no chirps), writes the ULog, reads it back and runs
the physical fit with jackknife intervals. Coverage = fraction of (flight, axis) intervals containing the truth;
a calibrated 95 % interval covers ~95 % (binomial 95 % range for n = 40 is about 88-100 %).
Truth of the delay as logged (px4mix sim): actuator delay - half a physics step (the motor lag is applied at the
end of each step). The recorder stamps the rate after a step with the step's end time since session 3 (before, it
stamped the start time and the logged delay was one controller period shorter). RotorPy: (round(delay / dt) + 1)
dt, the generator's ESC buffer holding every command one control step on top of the configured delay (session 3
compared with round(delay / dt) dt and read that step as a +2-4 ms estimation bias).

Quantities: inertia, tau, delay and delay + tau (effective_lag_s), per axis (--axes, default roll,pitch,yaw);
``--inertia-min/--inertia-max`` draw each of RotorPy's Ixx, Iyy, Izz independently (x0.6-1.6 in session 4), which
makes the gyroscopic moment w x I w matter. RotorPy flights are cached in the generator's cache
(~/.cache/px4mix-rotorpy, keyed by config and generator code): ``--generate-only`` fills it in the background, a
later run with the same --seed/--n reads them back. The JSON summary gives coverage and widths overall and per axis.

RotorPy flights fly RotorPy's SE3 controller with softer attitude gains than its defaults (kp_att 310, kd_att 57
limit-cycle into motor saturation with any actuator delay on top of the 50 ms rotor lag: 50 % of in-air samples
saturated at 12 ms delay); ``--kp-att 60 --kd-att 16`` (damping ~1) flies 80 ms lag + 30 ms delay unsaturated.
The gains go to RotorPy's controller through the generator's quad_params overrides (NominalVehicle.overrides),
which leave the logged PX4 parameters unchanged. Each row gives the in-air fraction of samples with a motor at
0 or 1 (ident drops those).

  python tools/ident_coverage.py [--n 20] [--seed 0] [--rotorpy [--kp-att 60 --kd-att 16 --duration 60]]
"""

from __future__ import annotations

import argparse
import json
import math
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
    I = sc.vehicle.inertia_kgm2
    return {"roll": I[0], "pitch": I[1], "yaw": I[2]}, tau, d_log


def _rotorpy_flight(path, tau, delay, seed, kp_att=60.0, kd_att=16.0, duration_s=60.0, inertia_scale=None):
    """One RotorPy flight (cached by its config in the generator's cache). ``inertia_scale`` (3,) multiplies the
    preset's Ixx, Iyy, Izz: the vehicle is that heavy in RotorPy, its SE3 controller knows it (its moments are
    I times the gains, so the closed loop keeps its shape), and the logged SIH_I* say so (ident never reads them:
    its inertia comes from K and the allocation's CA_ROTORn_*)."""
    from tools.rotorpy_gen import FlightConfig, NominalVehicle
    from tools.rotorpy_gen.suites import generate_flight

    over = {"kp_att": kp_att, "kd_att": kd_att}
    if inertia_scale is not None:
        base = NominalVehicle().rotorpy_params()
        over.update({k: float(base[k]) * float(f) for k, f in zip(("Ixx", "Iyy", "Izz"), inertia_scale)})
    cfg = FlightConfig(f"cov{seed}", seed=seed, duration_s=duration_s, effects=(
        {"name": "motor_lag", "params": {"tau_s": tau}}, {"name": "actuator_delay", "params": {"delay_s": delay}}),
        vehicle={"overrides": over})
    generate_flight(cfg, path)
    p = NominalVehicle(overrides=over).px4_params()
    # RotorPy delay: the ESC command is held back round(delay / dt) control steps, plus the one step every flight
    # has (tools/rotorpy_gen/fly.py: the command computed at step k enters the buffer after x_{k-1} is popped, so it
    # drives the rotors over [t_{k+1}, t_{k+2}); the torque setpoint stamped t_k first moves the rate stamped
    # t_{k+2}; a zero delay in ident's model moves the next sample): truth = (round(delay / dt) + 1) dt
    return ({"roll": p["SIH_IXX"], "pitch": p["SIH_IYY"], "yaw": p["SIH_IZZ"]}, tau,
            (round(delay * cfg.rate_hz) + 1) / cfg.rate_hz)


def flight_draws(n: int, seed: int, delay_max: float = 0.03, inertia_min: float = 1.0, inertia_max: float = 1.0):
    """(index, tau_s, delay_s, inertia scale (3,) or None) of each random flight, in the order the seed draws them
    (tools/gap_ident_agreement.py flies the same flights)."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        tau = float(rng.uniform(0.02, 0.08))
        delay = float(rng.uniform(0.0, delay_max))
        scale = rng.uniform(inertia_min, inertia_max, 3) if inertia_min != 1 or inertia_max != 1 else None
        yield i, tau, delay, scale


def _mean(x) -> float | None:
    return float(np.mean(x)) if len(x) else None


def _saturated_fraction(flog) -> float:
    """In-air fraction of actuator_motors samples with some motor at 0 or 1."""
    from px4mix.flightlog import SignalName as S

    d = flog[S.MOTOR_DEMAND]
    air = np.zeros(d.t_s.size, dtype=bool)
    for a, b in flog.segments.in_air:
        air |= (d.t_s >= a) & (d.t_s <= b)
    v = d.values[air]
    return round(float(((v >= 0.999) | (v <= 1e-3)).any(axis=1).mean()), 4) if v.size else float("nan")


QUANTITIES = ("inertia_kgm2", "tau_s", "delay_s", "effective_lag_s")


def _summary(rows: list[dict], k: str) -> dict:
    ok = [r for r in rows if r[k]["abs_err"] is not None]
    med = lambda x: float(np.median(x)) if len(x) else None  # noqa: E731
    return {"n": len(rows), "coverage": _mean([r[k]["covered"] for r in rows]),
            "median_rel_err": med([r[k]["rel_err"] for r in ok if r[k]["rel_err"] is not None]),
            "max_rel_err": float(np.max([r[k]["rel_err"] for r in ok if r[k]["rel_err"] is not None]))
            if ok else None,
            "median_abs_err": med([r[k]["abs_err"] for r in ok]),
            "median_ci_width": med([r[k]["ci95"][1] - r[k]["ci95"][0] for r in ok if _bounded(r[k])]),
            "median_rel_ci_width": med([(r[k]["ci95"][1] - r[k]["ci95"][0]) / abs(r["truth"][k]) for r in ok
                                        if r["truth"][k] and _bounded(r[k])]),
            "n_unbounded": int(sum(not _bounded(r[k]) for r in ok)),
            "unresolved": int(sum(r[k]["abs_err"] is None for r in rows)),
            # coverage over the estimates ident itself calls resolved (not at a search bound); since session 4 an
            # unresolved trade-off widens its intervals to the whole delay + tau trade-off instead of collapsing
            "coverage_resolved": _mean([r[k]["covered"] for r in rows if _resolved(r, k)]),
            "median_ci_width_resolved": med([r[k]["ci95"][1] - r[k]["ci95"][0] for r in ok
                                             if _resolved(r, k) and _bounded(r[k])]),
            "n_flagged_unresolved": int(sum(not _resolved(r, k) for r in rows))}


def _bounded(item: dict) -> bool:
    return all(math.isfinite(v) for v in item["ci95"])


def _resolved(row: dict, k: str) -> bool:
    """ident's own flag: inertia with K, delay + tau with K (its sum is resolved when the gain is)."""
    res = row["resolved"]
    key = {"inertia_kgm2": "K", "effective_lag_s": "K"}.get(k, k)
    return bool(res.get(key, True))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rotorpy", action="store_true")
    ap.add_argument("--kp-att", type=float, default=60.0, help="RotorPy SE3 attitude gain (RotorPy default 310)")
    ap.add_argument("--kd-att", type=float, default=16.0, help="RotorPy SE3 rate gain (RotorPy default 57)")
    ap.add_argument("--duration", type=float, default=60.0, help="RotorPy mission length, s")
    ap.add_argument("--delay-max", type=float, default=0.03, help="actuator delay drawn in [0, this] s")
    ap.add_argument("--axes", default="roll,pitch,yaw")
    ap.add_argument("--inertia-min", type=float, default=1.0, help="RotorPy: inertia scale drawn in [min, max]")
    ap.add_argument("--inertia-max", type=float, default=1.0)
    ap.add_argument("--generate-only", action="store_true", help="RotorPy: only fly (fill the generator's cache)")
    ap.add_argument("--out", help="write the JSON summary (rows included) here")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from px4mix.ident.data import Loop
    from px4mix.ident.run import IdentConfig, physical_parameters
    from px4mix.logs import read_log

    tmp = tempfile.mkdtemp()
    rows, t0 = [], time.perf_counter()
    for i, tau, delay, scale in flight_draws(args.n, args.seed, args.delay_max, args.inertia_min, args.inertia_max):
        path = os.path.join(tmp, f"f{i}.ulg")
        if args.rotorpy:
            inertia, tau_t, delay_t = _rotorpy_flight(path, tau, delay, args.seed * 1000 + i, args.kp_att,
                                                      args.kd_att, args.duration, scale)
            if args.generate_only:
                print(json.dumps({"flight": i, "tau_s": tau_t, "delay_s": delay_t, "inertia": inertia,
                                  "wall_s": round(time.perf_counter() - t0, 1)}), file=sys.stderr, flush=True)
                continue
        else:
            inertia, tau_t, delay_t = _px4mix_flight(path, tau, delay, args.seed * 1000 + i)
        flog = read_log(path)
        sat = _saturated_fraction(flog)
        for ax in args.axes.split(","):
            p = physical_parameters([flog], ax, IdentConfig(loop=Loop.RATE, block_s=6.0))
            ci = p["intervals"]
            row = {"flight": i, "axis": ax, "saturated_fraction": sat, "resolved": p.get("resolved", {}),
                   # delay + tau: the part of the phase a closed-loop flight pins down (run.py: effective_lag_s)
                   "truth": {"inertia_kgm2": inertia[ax], "tau_s": tau_t, "delay_s": delay_t,
                             "effective_lag_s": tau_t + delay_t}}
            for k in QUANTITIES:
                lo, hi = (ci.get(k) or {}).get("ci95") or (None, None)
                if p.get(k) is not None and (lo is not None or hi is not None) and (ci.get(k) or {}).get("ci95"):
                    # one open end: ident's "unbounded" (an unexcited axis' inertia is only bounded below)
                    lo = -math.inf if lo is None else lo
                    hi = math.inf if hi is None else hi
                if p.get(k) is None or lo is None or hi is None:
                    row[k] = {"estimate": p.get(k), "ci95": [lo, hi], "covered": False, "abs_err": None,
                              "rel_err": None}
                    continue
                row[k] = {"estimate": p[k], "ci95": [lo, hi], "covered": bool(lo <= row["truth"][k] <= hi),
                          "abs_err": abs(p[k] - row["truth"][k]),
                          "rel_err": abs(p[k] - row["truth"][k]) / abs(row["truth"][k]) if row["truth"][k] else None}
            rows.append(row)
        print(json.dumps(rows[-2:]), file=sys.stderr, flush=True)
    if args.generate_only:
        return 0
    summary = {k: _summary(rows, k) for k in QUANTITIES}
    summary["per_axis"] = {ax: {k: _summary([r for r in rows if r["axis"] == ax], k) for k in QUANTITIES}
                           for ax in args.axes.split(",")}
    doc = {"simulator": "rotorpy" if args.rotorpy else "px4mix", "n_intervals": len(rows), "summary": summary,
           "wall_s": round(time.perf_counter() - t0, 1), "loadavg": round(os.getloadavg()[0], 1),
           "args": vars(args)}
    print(json.dumps(doc, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({**doc, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
