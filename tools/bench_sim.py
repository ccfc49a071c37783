"""Simulator benchmark: single-vehicle real-time factor (500 Hz RK4 physics, 250 Hz control), vectorised batch
vectorised batch with the random per-vehicle effects of sim-batch, and 2-process batch throughput (wall and
children's CPU time, load average), peak memory. Prints a JSON summary. To compare with older code in the same
conditions, run it again with PYTHONPATH pointing at an extracted older px4mix (``git archive REV px4mix``).

CPU timings use process CPU time (time.process_time) as well as wall time: on a shared, loaded machine the CPU
time is what one core spent, the wall time what an engineer waits. Usage:
    python tools/bench_sim.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time

from px4mix.sim import all_effects, load_scenario, simulate, simulate_batch
from px4mix.sim.batch import run_batch


def _timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def single(sc, effects, repeats):
    best = None
    for _ in range(repeats):
        res, cpu, wall = _timed(lambda: simulate(sc, effects=effects, record_log=False))
        sim_s = res.stats["sim_s"]
        row = {"sim_s": sim_s, "cpu_s": cpu, "wall_s": wall, "rt_cpu": sim_s / cpu, "rt_wall": sim_s / wall}
        if best is None or row["cpu_s"] < best["cpu_s"]:
            best = row
    return best


def vectorised(sc, B):
    effs = [all_effects() for _ in range(B)]
    res, cpu, wall = _timed(lambda: simulate_batch(sc, effs, list(range(B)), record=True, trace_every=5))
    vs = res.stats["sim_s"] * B
    return {"vehicles": B, "vehicle_s": vs, "cpu_s": cpu, "wall_s": wall, "veh_s_per_cpu_s": vs / cpu,
            "veh_s_per_wall_s": vs / wall}


def vectorised_random(sc, B, duration):
    """B vehicles with the random effects sim-batch draws (per-vehicle effect sets, schedules, payload drops)."""
    from px4mix.sim.batch import random_effects

    effs = [random_effects(s, duration, sc.vehicle.rotor_count) for s in range(B)]
    res, cpu, wall = _timed(lambda: simulate_batch(sc, effs, list(range(B)), record=False))
    vs = res.stats["sim_s"] * B
    return {"vehicles": B, "random_effects": True, "vehicle_s": vs, "cpu_s": cpu, "wall_s": wall,
            "veh_s_per_cpu_s": vs / cpu, "veh_s_per_wall_s": vs / wall}


def _children_cpu_s():
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return child.ru_utime + child.ru_stime


def processes(scenario, n, chunk, duration):
    c0, l0 = _children_cpu_s(), os.getloadavg()[0]
    index, cpu, wall = _timed(lambda: run_batch(scenario, n, workers=2, chunk=chunk, duration_s=duration,
                                                write_logs=False, randomize=True))
    child_cpu = _children_cpu_s() - c0
    return {"flights": n, "chunk": chunk, "chunk_sizes": index.get("chunk_sizes"), "workers": 2,
            "vehicle_s": index["vehicle_seconds"], "wall_s": wall, "veh_s_per_wall_s": index["vehicle_seconds"] / wall,
            "children_cpu_s": child_cpu, "veh_s_per_children_cpu_s": index["vehicle_seconds"] / child_cpu,
            "cores_busy": child_cpu / wall, "load_avg_1min_before_after": (l0, os.getloadavg()[0]),
            "children_peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    repeats = 1 if args.quick else 2
    hover = load_scenario("hover")
    if args.quick:
        hover = hover.with_duration(8)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": f"{platform.machine()}, "
           f"{os.cpu_count()} cores", "load_avg_start": os.getloadavg()}
    out["single_nominal"] = single(hover, [], repeats)  # the baseline of the same process
    out["single_all_effects"] = single(hover, all_effects(), repeats)
    out["all_effects_cost_ratio"] = out["single_all_effects"]["cpu_s"] / out["single_nominal"]["cpu_s"]
    sc20 = load_scenario("hover").with_duration(5 if args.quick else 20)
    out["vectorised"] = [vectorised(sc20, B) for B in ((16, 64) if args.quick else (64, 256))]
    out["vectorised_speedup_vs_single"] = out["vectorised"][-1]["veh_s_per_cpu_s"] / out["single_all_effects"]["rt_cpu"]
    dur = 5.0 if args.quick else 20.0
    out["vectorised_random"] = [vectorised_random(sc20, B, dur) for B in ((32,) if args.quick else (128, 256))]
    n = 64 if args.quick else 512
    out["two_processes"] = [processes("hover", n, c, dur) for c in ((32,) if args.quick else (128, 256))]
    out["peak_rss_mb_main"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["load_avg_end"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
