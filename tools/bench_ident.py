#!/usr/bin/env python3
"""Benchmark: `px4mix ident` on all three axes of a ~3-minute log (issue 16's <= 10 s target), in one process.

Data: px4mix's `fit_and_diagnose` scenario (191 s, 250 Hz logging) written to a ULog and read back (the read is
not timed: `inspect`'s benchmark covers it). Timed separately: the first import of the heavy packages (scipy.signal,
torch, sysidentpy, control: a fixed cost per process, large on a loaded machine), then `identify` with every model
(ARX, ARMAX, polynomial NARX, NARX net) and the physical fit with jackknife intervals, repeated ``--repeats`` times
(best and median reported) with the process CPU time beside the wall time. Load average is printed beside
the numbers: the machine is shared.

``--cli`` also times the whole command as a user runs it, `python -m px4mix ident LOG --json` in a fresh process
(interpreter start, imports, reading the log, all three axes, printing), ``--repeats`` times.

  python tools/bench_ident.py [--log PATH] [--repeats 3] [--no-intervals] [--cli]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", help="log to identify (default: simulate fit_and_diagnose into a temporary ULog)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-intervals", action="store_true")
    ap.add_argument("--cli", action="store_true", help="also time `python -m px4mix ident LOG --json` end to end")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from px4mix.logs import read_log

    path = args.log
    if path is None:
        from px4mix.sim.recorder import write_outputs
        from px4mix.sim.scenario import load_scenario
        from px4mix.sim.simulator import simulate

        path = os.path.join(tempfile.mkdtemp(), "fad.ulg")
        write_outputs(simulate(load_scenario("fit_and_diagnose")), path)
    flog = read_log(path)
    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    import control  # noqa: F401
    import scipy.signal  # noqa: F401
    import sysidentpy.model_structure_selection  # noqa: F401
    t_import = time.perf_counter() - t
    from px4mix.ident.run import IdentConfig, identify

    cfg = IdentConfig(intervals=not args.no_intervals)
    walls, cpus, per_axis = [], [], []
    for _ in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        res = identify([flog], cfg)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        per_axis.append({ax: round(a["seconds"], 2) for ax, a in res["axes"].items()})
    out = {
        "log": path, "duration_s": round(flog.duration_s, 1), "axes": list(res["axes"]),
        "models": list(cfg.models), "intervals": cfg.intervals,
        "import_s": round(t_import, 2), "identify_best_s": round(min(walls), 2),
        "identify_median_s": round(statistics.median(walls), 2), "per_axis_s": per_axis,
        # CPU seconds of this process (all its threads): the wall time a quiet machine would show for the
        # single-threaded parts, much less inflated by the shared machine's load than the wall time
        "identify_cpu_best_s": round(min(cpus), 2),
        "loadavg_before_after": [round(load0, 1), round(os.getloadavg()[0], 1)], "cpus": os.cpu_count(),
        "fit_heldout_free_run": {ax: {m: v["fit_percent"]["heldout_free_run"] for m, v in a["models"].items()}
                                 for ax, a in res["axes"].items()},
    }
    if args.cli:
        import subprocess

        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
        env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
        cmd = [sys.executable, "-m", "px4mix", "ident", path, "--json"] + (["--no-intervals"] if args.no_intervals
                                                                           else [])
        runs = []
        for _ in range(args.repeats):
            load = os.getloadavg()[0]
            t = time.perf_counter()
            r = subprocess.run(cmd, env=env, capture_output=True, text=True)
            runs.append({"wall_s": round(time.perf_counter() - t, 2), "rc": r.returncode,
                         "loadavg_before": round(load, 1)})
        out["cli"] = {"command": " ".join(["python", "-m", "px4mix", "ident", "LOG", "--json"] + cmd[6:]),
                      "runs": runs, "best_wall_s": min(x["wall_s"] for x in runs),
                      "median_wall_s": statistics.median(x["wall_s"] for x in runs)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
