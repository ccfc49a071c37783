#!/usr/bin/env python3
"""Benchmark: `px4mix ident` on all three axes of a ~3-minute log (issue 16's <= 10 s target), in one process.

Data: px4mix's `fit_and_diagnose` scenario (191 s, 250 Hz logging) written to a ULog and read back (the read is
not timed: `inspect`'s benchmark covers it). Timed separately: the first import of the heavy packages (scipy.signal,
torch, sysidentpy, control: a fixed cost per process, large on a loaded machine), then `identify` with every model
(ARX, ARMAX, polynomial NARX, NARX net) and the physical fit with jackknife intervals, repeated ``--repeats`` times
(best and median reported) with the process CPU time beside the wall time. Load average is printed beside
the numbers: the machine is shared.

``--workers`` is passed to identify (0 = one process per core, as the CLI's default; 1 = serial).

``--cli`` also times the whole command as a user runs it, `python -m px4mix ident LOG --json` in a fresh process
(interpreter start, imports, reading the log, all three axes, printing), ``--repeats`` times, with the CPU
seconds of the process and its workers. ``--old CHECKOUT`` runs the same command on another checkout (e.g.
`git worktree add --detach /tmp/old <commit>`) alternately with this one, so both see the same load.

  python tools/bench_ident.py [--log PATH] [--repeats 3] [--no-intervals] [--workers 0] [--cli [--old OLD]]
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


def task_cpu(flog, cfg, repeats: int) -> dict:
    """Each parallel task's CPU seconds (best of ``repeats``, one BLAS thread as in the pool) and the makespan of
    the pool's dispatch (tasks in order, each to the first free process) on idle cores. On a shared machine whose
    scheduler groups processes by session (autogroup), two processes of one command get no more CPU than one, so
    a parallel wall time measured there says nothing about idle cores; this does."""
    from px4mix.blas import one_blas_thread
    from px4mix.ident.run import identify_axis, physical_or_error, wants_physical

    tasks = [("models", ax) for ax in cfg.axes] + ([("physical", ax) for ax in cfg.axes] if wants_physical(cfg)
                                                    else [])
    cpu = {}
    with one_blas_thread():
        for kind, ax in tasks:
            best = float("inf")
            for _ in range(repeats):
                c = time.process_time()
                if kind == "models":
                    identify_axis([flog], ax, cfg, physical=False)
                else:
                    physical_or_error([flog], ax, cfg)
                best = min(best, time.process_time() - c)
            cpu[f"{kind} {ax}"] = round(best, 2)

    def makespan(n: int) -> float:
        free = [0.0] * n
        for t in cpu.values():
            i = free.index(min(free))
            free[i] += t
        return round(max(free), 2)

    return {"cpu_s": cpu, "serial_cpu_s": round(sum(cpu.values()), 2), "makespan_2_processes_s": makespan(2)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", help="log to identify (default: simulate fit_and_diagnose into a temporary ULog)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-intervals", action="store_true")
    ap.add_argument("--cli", action="store_true", help="also time `python -m px4mix ident LOG --json` end to end")
    ap.add_argument("--workers", type=int, default=0, help="identify's processes (0 = one per core, 1 = serial)")
    ap.add_argument("--old", help="with --cli: another checkout, its CLI run alternately with this one")
    ap.add_argument("--skip-inprocess", action="store_true", help="with --cli: time only the CLI")
    ap.add_argument("--tasks", action="store_true",
                    help="CPU seconds of each of identify's parallel tasks (run one by one in this process) and the "
                         "wall time a pool of 2 processes would take on idle cores (the pool's dispatch order)")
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

    import resource

    def cpu_s() -> float:  # this process and its waited-for children (identify's workers, the CLI processes)
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    cfg = IdentConfig(intervals=not args.no_intervals, workers=args.workers)
    walls, cpus, per_axis = [], [], []
    for _ in range(0 if args.skip_inprocess else args.repeats):
        t, c = time.perf_counter(), cpu_s()
        res = identify([flog], cfg)
        walls.append(time.perf_counter() - t)
        cpus.append(cpu_s() - c)
        per_axis.append({ax: round(a["seconds"], 2) for ax, a in res["axes"].items()})
    out = {} if args.skip_inprocess else {
        "log": path, "duration_s": round(flog.duration_s, 1), "axes": list(res["axes"]),
        "models": list(cfg.models), "intervals": cfg.intervals, "workers": args.workers,
        "import_s": round(t_import, 2), "identify_best_s": round(min(walls), 2),
        "identify_median_s": round(statistics.median(walls), 2), "per_axis_s": per_axis,
        # CPU seconds of this process (all its threads) and its workers: much less inflated by the shared
        # machine's load than the wall time
        "identify_cpu_best_s": round(min(cpus), 2),
        "loadavg_before_after": [round(load0, 1), round(os.getloadavg()[0], 1)], "cpus": os.cpu_count(),
        "fit_heldout_free_run": {ax: {m: v["fit_percent"]["heldout_free_run"] for m, v in a["models"].items()}
                                 for ax, a in res["axes"].items()},
    }
    if args.tasks:
        out["tasks"] = task_cpu(flog, IdentConfig(intervals=not args.no_intervals), args.repeats)
    if args.cli:
        import subprocess

        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
        checkouts = {"new": root} | ({"old": args.old} if args.old else {})
        cmd = [sys.executable, "-m", "px4mix", "ident", path, "--json"] + (["--no-intervals"] if args.no_intervals
                                                                           else [])
        runs = {c: [] for c in checkouts}
        for _ in range(args.repeats):
            for c, co in checkouts.items():  # alternately: both see the same load
                env = {**os.environ, "PYTHONPATH": os.path.abspath(co)}
                load = os.getloadavg()[0]
                t, u = time.perf_counter(), cpu_s()
                r = subprocess.run(cmd, env=env, capture_output=True, text=True)
                runs[c].append({"wall_s": round(time.perf_counter() - t, 2), "cpu_s": round(cpu_s() - u, 2),
                                "rc": r.returncode, "loadavg_before": round(load, 1)})
        out["cli"] = {"command": " ".join(["python", "-m", "px4mix", "ident", "LOG", "--json"] + cmd[6:])}
        for c, rs in runs.items():
            out["cli"][c] = {"runs": rs, "best_wall_s": min(x["wall_s"] for x in rs),
                             "median_wall_s": statistics.median(x["wall_s"] for x in rs),
                             "median_cpu_s": statistics.median(x["cpu_s"] for x in rs)}
        if args.old:
            out["cli"]["old_over_new_median_wall"] = round(out["cli"]["old"]["median_wall_s"]
                                                           / out["cli"]["new"]["median_wall_s"], 2)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
