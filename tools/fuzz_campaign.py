"""Fuzz campaign over every px4mix reader (issue 15); the MAVLink serve campaign is ``tools/fuzz/serve.py``.

  nice -n 10 python tools/fuzz_campaign.py logs --seed 15 --n 100000 --out out/fuzz [--workers 2] [--targets ulog,tlog]
  python tools/fuzz_campaign.py summary --out out/fuzz
  nice -n 10 python tools/fuzz_campaign.py serve --seed 15 --packets 1000000 --out out/fuzz_serve

Seeded and resumable: input ``i`` of target ``T`` is a pure function of (seed, T, i) (tools/fuzz/targets.py,
tools/fuzz/mutate.py); every finished input is one line of ``OUT/results.jsonl``, and a rerun with the same
seed skips what is there. Workers (2 at most) run each input under a time and memory limit (tools/fuzz/worker.py);
an input that ends in an internal error, a hang, a memory blow-up, a crash, a multi-line error message, a
changed input file or a silent loss is kept under ``OUT/repro/TARGET/`` (internal errors minimised), with its
recipe. A silent loss: a damaged log that reads without any new report in meta.corruption/dropouts/warnings yet
yields far fewer samples than its undamaged copy (limits in tools/fuzz/worker.py; the copy is kept beside it).
Outcomes: ok (read), clean (a px4mix error with its exit code), and the failures above.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import multiprocessing as mp
import os
import signal
import sys
import time
from multiprocessing.connection import wait
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tools.fuzz.worker import FAILURES, OUTCOMES, make_input, save_reproducer, worker_main  # noqa: E402

log = logging.getLogger("fuzz")
MEMORY_RATIO_MIN_BYTES = 256 * 1024  # the 10x-input-size memory target is judged on inputs at least this big
HARD_KILL_GRACE_S = 120.0  # wall seconds beyond the CPU limit (a loaded machine stretches CPU seconds)


def plan_jobs(n: int, names: list[str]) -> list[tuple[str, int]]:
    """``n`` inputs split by target weight, interleaved so every target advances together."""
    from tools.fuzz.targets import TARGETS

    total = sum(t.weight for t in TARGETS.values())  # a target's share does not depend on the subset run
    counts = {k: max(1, round(n * TARGETS[k].weight / total)) for k in names}
    jobs = [(i / counts[k], k, i) for k in names for i in range(counts[k])]
    jobs.sort()
    return [(k, i) for _, k, i in jobs]


LOG_TARGETS = ("ulog", "tlog", "dataflash", "csv", "csv_mapped")  # the readers the 10x memory target is about


def _over_memory(r: dict) -> bool:
    """A big log whose peak memory exceeded 10x its size (the issue's target), rerun by --rerun-failures: measured
    again with today's code (export directories, not logs, always exceed it: their ratios are reported apart)."""
    return r["target"] in LOG_TARGETS and (r.get("bytes") or 0) >= MEMORY_RATIO_MIN_BYTES \
        and (r.get("peak_bytes") or 0) > 10 * r["bytes"]


def load_results(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a kill: that input runs again
    return out


class Pool:
    """At most ``n`` worker processes; a worker that overruns the hard limit or dies is replaced."""

    def __init__(self, n: int, args):
        self.args = args
        self.ctx = mp.get_context("spawn")
        self.slots: list[dict] = [self._start() for _ in range(n)]

    def _start(self) -> dict:
        a = self.args
        parent, child = self.ctx.Pipe()
        p = self.ctx.Process(target=worker_main, args=(child, a.seed, str(a.out), a.time_limit, a.mem_limit_mb,
                                                       a.minimise_s), daemon=True)
        p.start()
        child.close()
        return {"proc": p, "conn": parent, "job": None, "t0": 0.0}

    def close(self) -> None:
        for s in self.slots:
            try:
                s["conn"].send(None)
            except (BrokenPipeError, OSError):
                pass
        for s in self.slots:
            s["proc"].join(10)
            if s["proc"].is_alive():
                s["proc"].kill()


def _lost(slot: dict, outcome: str, error: str, args) -> dict:
    """A job whose worker hung in C code or died: regenerate its input here and keep it."""
    from tools.fuzz.targets import TARGETS

    name, index = slot["job"]
    target = TARGETS[name]
    inp = make_input(target, args.seed, index, target.corpus(Path(args.out) / "corpus"))
    det = {"error": error, "signature": f"{outcome}: {error.split(':')[0]}"}
    repro = save_reproducer(Path(args.out), name, args.seed, index, outcome, det, inp)
    return {"target": name, "index": index, "outcome": outcome, "seconds": round(time.monotonic() - slot["t0"], 3),
            "bytes": inp.size, "peak_bytes": None, "error": error, "signature": det["signature"], "repro": str(repro)}


def run_logs(args) -> int:
    from tools.fuzz.targets import TARGETS

    names = args.targets.split(",") if args.targets else list(TARGETS)
    unknown = set(names) - set(TARGETS)
    if unknown:
        raise SystemExit(f"unknown targets {sorted(unknown)} (known: {', '.join(TARGETS)})")
    out = Path(args.out)
    (out / "corpus").mkdir(parents=True, exist_ok=True)
    for k in names:  # build generated seeds (canonical CSV, export dir) once, before workers race for them
        TARGETS[k].corpus(out / "corpus")
    results_path = out / "results.jsonl"
    if args.rerun or args.rerun_failures:  # a reader changed: those inputs run again with today's code
        again = set(args.rerun.split(",")) if args.rerun else set()
        old = load_results(results_path)
        redo = [r["target"] in again or (args.rerun_failures and (r["outcome"] in FAILURES + ("skipped",) or _over_memory(r)))
                for r in old]
        with (out / "results_superseded.jsonl").open("a") as f:  # older lines are set aside, not lost
            for r, x in zip(old, redo):
                if x:
                    f.write(json.dumps(r) + "\n")
        results_path.write_text("".join(json.dumps(r) + "\n" for r, x in zip(old, redo) if not x))
        log.info("rerunning %d earlier inputs", sum(redo))
    done = {(r["target"], r["index"]) for r in load_results(results_path)}
    jobs = [j for j in plan_jobs(args.n, names) if j not in done]
    log.info("seed %d: %d inputs planned, %d already done, %d to run with %d worker(s)", args.seed, args.n,
             len(done), len(jobs), args.workers)
    (out / "campaign.json").write_text(json.dumps({"seed": args.seed, "n": args.n, "targets": names,
                                                   "time_limit_s": args.time_limit, "mem_limit_mb": args.mem_limit_mb}))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # `kill PID` stops the workers too (finally below)
    pool = Pool(min(2, args.workers), args)
    todo = collections.deque(jobs)
    counts = collections.Counter()
    t_start = time.monotonic()
    last_report = t_start
    n_done = 0
    with results_path.open("a") as fres:
        def record(res: dict):
            nonlocal n_done
            fres.write(json.dumps(res) + "\n")
            fres.flush()
            counts[(res["target"], res["outcome"])] += 1
            n_done += 1
            if res["outcome"] in FAILURES:
                log.warning("%s #%d: %s %s", res["target"], res["index"], res["outcome"], res.get("signature") or "")

        try:
            while todo or any(s["job"] for s in pool.slots):
                for i, s in enumerate(pool.slots):
                    if s["job"] is None and todo:
                        s["job"], s["t0"] = todo.popleft(), time.monotonic()
                        s["conn"].send(s["job"])
                ready = wait([s["conn"] for s in pool.slots if s["job"]], timeout=1.0)
                for s in pool.slots:
                    if s["conn"] in ready:
                        try:
                            res = s["conn"].recv()
                        except (EOFError, OSError):
                            res = None
                        if res is not None:
                            record(res)
                            s["job"] = None
                            continue
                    if s["job"] is None:
                        continue
                    dead = not s["proc"].is_alive()
                    late = time.monotonic() - s["t0"] > args.time_limit + args.minimise_s + HARD_KILL_GRACE_S
                    if dead or late:
                        code = s["proc"].exitcode
                        if late and not dead:
                            s["proc"].kill()
                            s["proc"].join(5)
                        outcome = "hang" if late and not dead else "crash"
                        record(_lost(s, outcome, f"worker {'killed after hard limit' if outcome == 'hang' else f'died (exit {code})'}", args))
                        idx = pool.slots.index(s)
                        pool.slots[idx] = pool._start()
                now = time.monotonic()
                if now - last_report > args.report_s:
                    last_report = now
                    rate = n_done / (now - t_start)
                    fails = sum(v for (t, o), v in counts.items() if o in FAILURES)
                    log.info("%d/%d done (%.1f/s, eta %.0f min), failures %d", n_done, len(jobs), rate,
                             len(todo) / max(rate, 1e-9) / 60, fails)
        finally:
            pool.close()
    print(format_summary(summarise(load_results(results_path))))
    return 0


def summarise(results: list[dict]) -> dict:
    by: dict = collections.defaultdict(lambda: collections.Counter())
    timing: dict = collections.defaultdict(list)
    mem: dict = collections.defaultdict(lambda: {"max_peak_mb": 0.0, "max_ratio_big": 0.0, "over_10x_big": 0,
                                                 "n_big": 0, "max_ratio_1mb": 0.0, "over_10x_1mb": 0, "n_1mb": 0,
                                                 "max_bytes": 0})
    sigs: dict = collections.defaultdict(collections.Counter)
    cpu: dict = {}
    for r in results:
        t = r["target"]
        by[t][r["outcome"]] += 1
        timing[t].append(r.get("seconds") or 0.0)
        cpu[t] = max(cpu.get(t, 0.0), r.get("cpu_s") or 0.0)
        m = mem[t]
        m["max_bytes"] = max(m["max_bytes"], r.get("bytes") or 0)
        if r.get("peak_bytes") is not None and not r.get("new_modules"):  # first-time imports are not the input's
            m["max_peak_mb"] = max(m["max_peak_mb"], r["peak_bytes"] / 2**20)
            if (r.get("bytes") or 0) >= MEMORY_RATIO_MIN_BYTES:
                ratio = r["peak_bytes"] / r["bytes"]
                m["n_big"] += 1
                m["max_ratio_big"] = max(m["max_ratio_big"], ratio)
                m["over_10x_big"] += ratio > 10
                if r["bytes"] >= 1 << 20:
                    m["n_1mb"] += 1
                    m["max_ratio_1mb"] = max(m["max_ratio_1mb"], ratio)
                    m["over_10x_1mb"] += ratio > 10
        if r["outcome"] in FAILURES:
            sigs[t][r.get("signature") or r.get("error", "")[:80]] += 1
    summary = {}
    for t in sorted(by):
        ts = sorted(timing[t])
        summary[t] = {"n": sum(by[t].values()), "outcomes": dict(by[t]), "max_s": round(ts[-1], 3),
                      "max_cpu_s": round(cpu.get(t, 0.0), 3),
                      "p50_s": round(ts[len(ts) // 2], 4), "memory": {k: round(v, 2) if isinstance(v, float) else v
                                                                   for k, v in mem[t].items()},
                      "failure_signatures": dict(sigs[t])}
    return summary


def format_summary(summary: dict) -> str:
    cols = list(OUTCOMES)
    lines = [f"{'target':<13}{'n':>8} " + " ".join(f"{c:>9}" for c in cols) + f"{'max s':>8}{'peak MB':>9}{'max x >=256K':>14}{'max x >=1M':>12}"]
    tot = collections.Counter()
    for t, s in summary.items():
        o = s["outcomes"]
        tot.update(o)
        lines.append(f"{t:<13}{s['n']:>8} " + " ".join(f"{o.get(c, 0):>9}" for c in cols)
                     + f"{s['max_s']:>8.2f}{s['memory']['max_peak_mb']:>9.1f}{s['memory']['max_ratio_big']:>14.2f}"
                     f"{s['memory']['max_ratio_1mb']:>12.2f}")
        for sig, k in s["failure_signatures"].items():
            lines.append(f"    {k:>6} x {sig}")
    lines.append(f"{'all':<13}{sum(tot.values()):>8} " + " ".join(f"{tot.get(c, 0):>9}" for c in cols))
    return "\n".join(lines)


def replay(out: Path, time_limit_s: float = 30.0) -> list[dict]:
    """Run every kept reproducer (its minimised input if there is one) again with today's code."""
    import tempfile
    import warnings

    from tools.fuzz.targets import TARGETS, Input
    from tools.fuzz.worker import run_one, silent_loss, write_input

    warnings.simplefilter("ignore")
    rows = []
    for info_path in sorted((out / "repro").glob("*/*/i*/info.json")):
        info = json.loads(info_path.read_text())
        d = info_path.parent
        src = d / "minimised" if (d / "minimised").is_dir() else d / "input"
        files = {str(p.relative_to(src)): p.read_bytes() for p in sorted(src.rglob("*")) if p.is_file()}
        main = "." if info["target"].startswith("export") else next(iter(files))
        clean = {str(p.relative_to(d / "clean")): p.read_bytes() for p in sorted((d / "clean").rglob("*"))
                 if p.is_file()} or None
        with tempfile.TemporaryDirectory() as tmp:
            inp = Input(files, main, clean=clean)
            path = write_input(inp, Path(tmp) / "in")
            outcome, det = run_one(TARGETS[info["target"]], path, time_limit_s)
            if outcome == "ok" and (loss := silent_loss(TARGETS[info["target"]], inp, det.pop("result"),
                                                        Path(tmp) / "clean", time_limit_s)):
                outcome, det = "silent_loss", loss
        rows.append({"repro": str(d.relative_to(out)), "was": info["outcome"], "now": outcome,
                     "detail": det.get("signature") or det.get("error", "")[:120]})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    lg = sub.add_parser("logs", help="damaged files through every reader")
    lg.add_argument("--seed", type=int, default=15)
    lg.add_argument("--n", type=int, default=100_000, help="inputs over all targets (split by weight)")
    lg.add_argument("--targets", default="", help="comma-separated subset (default: all)")
    lg.add_argument("--out", default=str(ROOT / "out" / "fuzz"))
    lg.add_argument("--workers", type=int, default=2)
    lg.add_argument("--time-limit", type=float, default=30.0, help="seconds per input")
    lg.add_argument("--mem-limit-mb", type=int, default=2048, help="address space per input above the worker's")
    lg.add_argument("--minimise-s", type=float, default=60.0, help="time to minimise one internal error")
    lg.add_argument("--report-s", type=float, default=60.0)
    lg.add_argument("--rerun", default="", help="comma-separated targets whose finished inputs run again")
    lg.add_argument("--rerun-failures", action="store_true",
                    help="inputs that failed or used > 10x their size in memory run again (after a fix)")
    sm = sub.add_parser("summary", help="counts per reader and outcome of a campaign directory")
    sm.add_argument("--out", default=str(ROOT / "out" / "fuzz"))
    sm.add_argument("--json", action="store_true")
    rp = sub.add_parser("replay", help="rerun every kept reproducer with today's code")
    rp.add_argument("--out", default=str(ROOT / "out" / "fuzz"))
    sv = sub.add_parser("serve", help="hostile MAVLink packets at a served vehicle while a client flies")
    from tools.fuzz.serve import add_arguments

    add_arguments(sv)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s: %(message)s", stream=sys.stderr)
    os.environ.setdefault("MAVLINK20", "1")
    if args.cmd == "logs":
        return run_logs(args)
    if args.cmd == "replay":
        rows = replay(Path(args.out))
        for r in rows:
            print(f"{r['was']:>9} -> {r['now']:<9} {r['repro']}  {r['detail']}")
        return int(any(r["now"] in FAILURES for r in rows))
    if args.cmd == "summary":
        s = summarise(load_results(Path(args.out) / "results.jsonl"))
        print(json.dumps(s, indent=1) if args.json else format_summary(s))
        return 0
    from tools.fuzz.serve import run_serve

    return run_serve(args)


if __name__ == "__main__":
    raise SystemExit(main())
