"""CLI start-up benchmark (issue 10): wall time of whole `px4mix` processes, median of --runs runs.

    python tools/bench_cli.py [--runs 7] [--old OLD_CHECKOUT] [--cases help,inspect,gap] [--gap-log LOG] [--json OUT]

Cases: `px4mix --help`; `px4mix inspect LOG` of every real ULog in ../shared/logs; `px4mix gap LOG` on a
3-minute simulated flight (generated once into a temp dir). The gap start-up overhead is the process wall time minus
the analysis, where the analysis is read_log + diagnose_gap timed inside an already warm process of the same
checkout, so it excludes interpreter start, imports and the CLI itself. Each gap process is paired with a warm
probe run right after it (a probe process: one untimed analysis, then one timed), and the overhead is the median of
the per-run differences: the VM's speed drifts within minutes, which a probe timed once at the end mistook for
overhead (0.02-0.56 s for one checkout within ten minutes).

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

ANALYSIS_PROBE = """
import statistics, sys, time
try:  # the allocator setting the px4mix program makes (absent from checkouts before it existed)
    from px4mix.cli import keep_freed_memory_in_heap
    keep_freed_memory_in_heap()
except ImportError:
    pass
from px4mix.logs import read_log
from px4mix.gap.diagnose import diagnose_gap
log = sys.argv[1]
diagnose_gap(read_log(log), None, n_boot=200, seed=0)  # warm-up: every lazy import is done after this
times, cpus = [], []
for _ in range(int(sys.argv[2])):
    t, c = time.perf_counter(), time.process_time()
    diagnose_gap(read_log(log), None, n_boot=200, seed=0)
    times.append(time.perf_counter() - t)
    cpus.append(time.process_time() - c)
print(statistics.median(times), statistics.median(cpus))
"""


def _env(checkout: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(checkout)}


def compile_bytecode(checkout: Path) -> None:
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(checkout / "px4mix")], check=True)


def wall_s(checkout: Path, argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one whole process; CPU (user + system, all threads) is less inflated by the shared
    machine's load than wall time."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "px4mix", "-q", *argv], env=_env(checkout), cwd=checkout,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
    elapsed = time.perf_counter() - t
    if done.returncode not in (0, 5):  # 5: the log cannot support the operation, a normal answer
        raise RuntimeError(f"px4mix {' '.join(argv)} ({checkout}) exited {done.returncode}: {done.stderr.strip()}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return elapsed, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)


def analysis_s(checkout: Path, log: Path, repeats: int = 1) -> tuple[float, float]:
    """(wall, CPU) seconds of read_log + diagnose_gap in a warm process, median of ``repeats``."""
    out = subprocess.run([sys.executable, "-c", ANALYSIS_PROBE, str(log), str(repeats)], env=_env(checkout), cwd=checkout,
                         capture_output=True, text=True, check=True)
    wall, cpu = out.stdout.strip().splitlines()[-1].split()
    return float(wall), float(cpu)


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
        analysis = {c: [] for c in checkouts} if "gap" in which else {}  # the warm probe paired with each gap run
        with tqdm(total=args.runs * len(cases) * len(checkouts), desc="px4mix processes", unit="run") as bar:
            for _ in range(args.runs):
                for name, argv in cases:
                    for c, path in checkouts.items():  # alternate checkouts run by run: same load for both
                        samples[(name, c)].append(wall_s(path, argv))
                        if argv[0] == "gap":
                            analysis[c].append(analysis_s(path, gap_log))
                        bar.update()
    results = {"runs": args.runs, "load_avg_before": load_before, "load_avg": os.getloadavg(), "cases": {}}
    for name, _ in cases:
        row = {c: statistics.median(w for w, _ in samples[(name, c)]) for c in checkouts}
        results["cases"][name] = row
        results.setdefault("cases_cpu_s", {})[name] = {c: statistics.median(u for _, u in samples[(name, c)])
                                                       for c in checkouts}
    for c in analysis:
        gap = samples[("gap (3-min simulated flight)", c)]
        results.setdefault("gap_overhead_s", {})[c] = statistics.median(w - a for (w, _), (a, _) in zip(gap, analysis[c]))
        results.setdefault("gap_analysis_s", {})[c] = statistics.median(a for a, _ in analysis[c])
        results.setdefault("gap_overhead_cpu_s", {})[c] = statistics.median(u - b for (_, u), (_, b) in zip(gap, analysis[c]))
        results.setdefault("gap_analysis_cpu_s", {})[c] = statistics.median(b for _, b in analysis[c])
        results.setdefault("gap_overhead_runs_s", {})[c] = [w - a for (w, _), (a, _) in zip(gap, analysis[c])]
    print(f"median wall seconds of {args.runs} runs (load {load_before[0]:.1f} before, "
          f"{results['load_avg'][0]:.1f} after)")
    head = "".join(f"{c:>9}" for c in checkouts) + ("    old/new" if "old" in checkouts else "")
    print(f"{'case':<52}{head}")
    for name, row in results["cases"].items():
        ratio = f"{row['old'] / row['new']:>10.1f}x" if "old" in row else ""
        print(f"{name:<52}" + "".join(f"{row[c]:>9.2f}" for c in checkouts) + ratio)
    for c in analysis:
        runs = " ".join(f"{x:.2f}" for x in results["gap_overhead_runs_s"][c])
        print(f"gap start-up overhead ({c}): {results['gap_overhead_s'][c]:.2f} s (median of paired runs: {runs}) "
              f"beyond {results['gap_analysis_s'][c]:.2f} s of analysis (read_log + diagnose_gap, warm process); CPU "
              f"{results['gap_overhead_cpu_s'][c]:.2f} s beyond {results['gap_analysis_cpu_s'][c]:.2f} CPU-s")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
