"""CLI start-up benchmark (issue 10): wall time of whole `px4mix` processes, median of --runs runs.

    python tools/bench_cli.py [--runs 7] [--old OLD_CHECKOUT] [--cases help,inspect,gap] [--gap-log LOG] [--json OUT]

Cases: `px4mix --help`; `px4mix inspect LOG` of every real ULog in ../shared/logs; `px4mix gap LOG` on a
3-minute simulated flight (generated once into a temp dir).

The gap start-up overhead is the process's wall time beyond its analysis (read_log + diagnose_gap) as it runs in
a warm process. It is measured as two differences, each inside one process, because the VM's speed drifts by tens
of percent within minutes and the analysis (3-7 s) dwarfs the overhead: a warm probe timed once at the end, or
even right after each run in another process, read 0.02-0.56 s and per-run spreads of -1.8..3.0 s for one checkout.
- outside the analysis: the gap process (`px4mix gap` run with read_log and diagnose_gap timed where the CLI calls
  them, TIMED_CLI) minus its own analysis time: interpreter start, imports, the CLI's output, exit;
- the cold analysis's extra: a probe process right after runs the analysis twice; the first run minus the second
  (first touch of its memory, first calls).
The overhead is the median over runs of their sum.

Both checkouts are byte-compiled first (`compileall`), as an installed px4mix is: pip writes .pyc files on install,
and `tools/run` compiles the editable checkout. Without them every process compiles px4mix's ~100 modules from
source (where PYTHONDONTWRITEBYTECODE is set, as in many containers), which costs ~0.1 s of start-up.

--old runs every case on another checkout too (e.g. `git worktree add /tmp/old <commit>`), alternating old and new
run by run so both see the same machine load; the table gives both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
SHARED_LOGS = REPO.parent / "shared" / "logs"

# The gap case's process: `px4mix gap ...` itself, with read_log and diagnose_gap timed where the CLI calls them.
TIMED_CLI = """
import sys, time
import px4mix.logs, px4mix.gap.diagnose
spent = [0.0, 0.0]  # wall, CPU seconds inside read_log + diagnose_gap
def timed(f):
    def g(*a, **k):
        t, c = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            spent[0] += time.perf_counter() - t
            spent[1] += time.process_time() - c
    return g
px4mix.logs.read_log = timed(px4mix.logs.read_log)
px4mix.gap.diagnose.diagnose_gap = timed(px4mix.gap.diagnose.diagnose_gap)
from px4mix.cli import run
sys.argv = ["px4mix", *sys.argv[1:]]
try:
    rc = run()
finally:
    print("ANALYSIS", *spent, file=sys.stderr)
raise SystemExit(rc)
"""

# The analysis cold and then warm in one process: the cold run's extra cost (first touch of its memory, first
# calls) is start-up, the warm run is the analysis itself.
ANALYSIS_PROBE = """
import sys, time
try:  # the allocator setting the px4mix program makes (absent from checkouts before it existed)
    from px4mix.cli import keep_freed_memory_in_heap
    keep_freed_memory_in_heap()
except ImportError:
    pass
from px4mix.logs import read_log
from px4mix.gap.diagnose import diagnose_gap
out = []
for _ in range(2):
    t, c = time.perf_counter(), time.process_time()
    diagnose_gap(read_log(sys.argv[1]), None, n_boot=200, seed=0)
    out += [time.perf_counter() - t, time.process_time() - c]
print(*out)
"""


def _env(checkout: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(checkout)}


def compile_bytecode(checkout: Path) -> None:
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(checkout / "px4mix")], check=True)


def wall_s(checkout: Path, argv: list[str]) -> tuple[float, float, tuple[float, float] | None]:
    """(wall, CPU, analysis) seconds of one whole process; CPU (user + system, all threads) is less inflated by the
    shared machine's load than wall time. ``gap`` runs as TIMED_CLI, whose analysis (wall, CPU) inside the process
    is returned; None for the other commands."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    gap = argv[0] == "gap"
    cmd = [sys.executable, "-c", TIMED_CLI, "-q", *argv] if gap else [sys.executable, "-m", "px4mix", "-q", *argv]
    t = time.perf_counter()
    done = subprocess.run(cmd, env=_env(checkout), cwd=checkout, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True, check=False)
    elapsed = time.perf_counter() - t
    if done.returncode not in (0, 5):  # 5: the log cannot support the operation, a normal answer
        raise RuntimeError(f"px4mix {' '.join(argv)} ({checkout}) exited {done.returncode}: {done.stderr.strip()}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    analysis = None
    if gap:
        line = next(x for x in done.stderr.splitlines() if x.startswith("ANALYSIS"))
        analysis = tuple(float(v) for v in line.split()[1:])
        if analysis[0] <= 0:
            raise RuntimeError(f"{checkout}: the gap command did not call px4mix.logs.read_log / diagnose_gap")
    return elapsed, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime), analysis


def cold_warm_s(checkout: Path, log: Path) -> list[float]:
    """[cold wall, cold CPU, warm wall, warm CPU] of read_log + diagnose_gap run twice in one process."""
    out = subprocess.run([sys.executable, "-c", ANALYSIS_PROBE, str(log)], env=_env(checkout), cwd=checkout,
                         capture_output=True, text=True, check=True)
    return [float(v) for v in out.stdout.split()]


def make_gap_log(tmp: Path) -> Path:
    log = tmp / "fit_and_diagnose.ulg"
    subprocess.run([sys.executable, "-m", "px4mix", "-q", "sim", "fit_and_diagnose", "--out", str(log), "--seed", "3",
                    "--effects", "motor_weak:motor=2:eta=0.85"], env=_env(REPO), check=True)
    return log


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--old", type=Path, help="another px4mix checkout to compare against, run alternately")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--cases", default="help,inspect,gap", help="comma-separated subset of help, inspect, gap")
    ap.add_argument("--gap-log", type=Path, help="the gap case's log (default: simulate the 3-minute flight)")
    args = ap.parse_args()
    checkouts = {"new": REPO} | ({"old": args.old.resolve()} if args.old else {})
    for path in checkouts.values():
        compile_bytecode(path)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        which = set(args.cases.split(","))
        if which - {"help", "inspect", "gap"}:
            ap.error(f"--cases: unknown {sorted(which - {'help', 'inspect', 'gap'})}")
        cases = [("--help", ["--help"])] if "help" in which else []
        if "inspect" in which:
            cases += [(f"inspect {p.name}", ["inspect", str(p)]) for p in sorted((SHARED_LOGS / "px4").glob("*.ulg"))]
        if "gap" in which:
            gap_log = args.gap_log or make_gap_log(Path(tmp))
            cases += [("gap (3-min simulated flight)", ["gap", str(gap_log), "--json", str(Path(tmp) / "gap.json")])]
        samples = {(name, c): [] for name, _ in cases for c in checkouts}
        probe = {c: [] for c in checkouts} if "gap" in which else {}  # the cold/warm probe after each gap run
        with tqdm(total=args.runs * len(cases) * len(checkouts), desc="px4mix processes", unit="run") as bar:
            for _ in range(args.runs):
                for name, argv in cases:
                    for c, path in checkouts.items():  # alternate checkouts run by run: same load for both
                        samples[(name, c)].append(wall_s(path, argv))
                        if argv[0] == "gap":
                            probe[c].append(cold_warm_s(path, gap_log))
                        bar.update()
    results = {"runs": args.runs, "load_avg_before": load_before, "load_avg": os.getloadavg(), "cases": {}}
    for name, _ in cases:
        results["cases"][name] = {c: statistics.median(x[0] for x in samples[(name, c)]) for c in checkouts}
        results.setdefault("cases_cpu_s", {})[name] = {c: statistics.median(x[1] for x in samples[(name, c)])
                                                       for c in checkouts}
    for c in probe:
        gap = samples[("gap (3-min simulated flight)", c)]
        # per run: the process beyond its own analysis, plus what that analysis cost beyond a warm one
        outside = [w - a[0] for w, _, a in gap]
        cold = [p[0] - p[2] for p in probe[c]]
        outside_cpu = [u - a[1] for _, u, a in gap]
        cold_cpu = [p[1] - p[3] for p in probe[c]]
        g = {"overhead_s": statistics.median(o + k for o, k in zip(outside, cold)),
             "outside_analysis_s": statistics.median(outside), "cold_analysis_extra_s": statistics.median(cold),
             "analysis_warm_s": statistics.median(p[2] for p in probe[c]),
             "overhead_cpu_s": statistics.median(o + k for o, k in zip(outside_cpu, cold_cpu)),
             "outside_analysis_cpu_s": statistics.median(outside_cpu),
             "cold_analysis_extra_cpu_s": statistics.median(cold_cpu),
             "analysis_warm_cpu_s": statistics.median(p[3] for p in probe[c]),
             "overhead_runs_s": [o + k for o, k in zip(outside, cold)]}
        results.setdefault("gap", {})[c] = g
    print(f"median wall seconds of {args.runs} runs (load {load_before[0]:.1f} before, "
          f"{results['load_avg'][0]:.1f} after)")
    head = "".join(f"{c:>9}" for c in checkouts) + ("    old/new" if "old" in checkouts else "")
    print(f"{'case':<52}{head}")
    for name, row in results["cases"].items():
        ratio = f"{row['old'] / row['new']:>10.1f}x" if "old" in row else ""
        print(f"{name:<52}" + "".join(f"{row[c]:>9.2f}" for c in checkouts) + ratio)
    for c, g in results.get("gap", {}).items():
        runs = " ".join(f"{x:.2f}" for x in g["overhead_runs_s"])
        print(f"gap start-up overhead ({c}): {g['overhead_s']:.2f} s (per run: {runs}) = outside the analysis "
              f"{g['outside_analysis_s']:.2f} s + the cold analysis's extra {g['cold_analysis_extra_s']:.2f} s, beyond "
              f"{g['analysis_warm_s']:.2f} s of warm analysis; CPU {g['overhead_cpu_s']:.2f} s = "
              f"{g['outside_analysis_cpu_s']:.2f} + {g['cold_analysis_extra_cpu_s']:.2f} beyond {g['analysis_warm_cpu_s']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
