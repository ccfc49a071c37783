"""One fuzz worker process: makes an input from (seed, target, index), runs it under a time and memory limit,
classifies the outcome and, for an internal error, minimises the input and keeps it as a reproducer.

Limits: ``resource.setrlimit(RLIMIT_AS)`` caps the worker's address space at its size after start-up plus
``mem_limit_mb`` (an allocation beyond it is a MemoryError: outcome ``memory``); ``signal.setitimer(ITIMER_PROF)``
raises ``InputTimeout`` (a BaseException, so no ``except Exception`` in px4mix swallows it) after ``time_limit_s``
of CPU time (outcome ``hang``; CPU, not wall time, so a loaded machine does not fake one). The parent kills a
worker that does not answer within a wall-clock grace (blocked, or stuck in C code: also ``hang``).
Peak memory per input: glibc's free memory is returned (malloc_trim), the kernel's peak-RSS mark is reset
(/proc/self/clear_refs "5"), and the peak above the RSS before the run is read back from VmHWM. An input whose
run imported a module for the first time (a lazy import on a new code path) has that import in its peak: it
is recorded (``new_modules``) and left out of the memory ratios.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import random
import re
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

OUTCOMES = ("ok", "clean", "internal", "hang", "memory", "crash", "bad_message", "modified_input", "silent_loss")
REPROS_PER_SIGNATURE = 3
FAILURES = ("internal", "hang", "memory", "crash", "bad_message", "modified_input", "silent_loss")
# A damaged log read without any new report of damage may lose at most this share of the samples its undamaged
# copy yields, plus SILENT_LOSS_PER_DAMAGE times the share of the file between the first and last changed byte
# (a damaged message costs its own samples; a damaged definition, subscription or header may cost more, but
# then the reader must say so: a meta.corruption or meta.warnings line the undamaged copy does not have, or more
# meta.dropouts).
SILENT_LOSS_FLOOR, SILENT_LOSS_PER_DAMAGE = 0.25, 2.0


class InputTimeout(BaseException):
    pass


def _on_alarm(_sig, _frame):
    raise InputTimeout()


_LIBC = None


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        m = re.search(rf"^{key}:\s+(\d+) kB", f.read(), re.M)
    return int(m.group(1)) if m else 0


def reset_peak() -> int:
    """Return free heap to the OS and reset the peak-RSS mark; returns the RSS now (bytes)."""
    global _LIBC
    try:
        _LIBC = _LIBC or ctypes.CDLL("libc.so.6")
        _LIBC.malloc_trim(0)
    except OSError:
        pass
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    return _status_kb("VmRSS") * 1024


def peak_rss() -> int:
    return _status_kb("VmHWM") * 1024


def make_input(target, seed: int, index: int, corpus: dict):
    rng = random.Random(f"{seed}:{target.name}:{index}")
    return target.make(rng, corpus)


def write_input(inp, root: Path) -> Path:
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    for name, data in inp.files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return root / inp.main


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def signature(e: BaseException) -> str:
    """Exception type and the innermost px4mix frame (or the innermost frame): what minimisation preserves."""
    tb = traceback.extract_tb(e.__traceback__)
    own = [f for f in tb if "/px4mix/" in f.filename] or tb
    if not own:
        return type(e).__name__
    f = own[-1]
    where = f.filename.split("/px4mix/")[-1] if "/px4mix/" in f.filename else Path(f.filename).name
    return f"{type(e).__name__} at px4mix/{where}:{f.lineno}" if "/px4mix/" in f.filename else \
        f"{type(e).__name__} at {where}:{f.lineno}"


def run_one(target, path: Path, time_limit_s: float) -> tuple[str, dict]:
    """Run ``target`` on ``path``; returns (outcome, details)."""
    from px4mix.errors import Px4mixError

    signal.signal(signal.SIGPROF, _on_alarm)
    signal.setitimer(signal.ITIMER_PROF, time_limit_s)  # CPU time: a loaded machine does not fake a hang
    try:
        return "ok", {"result": target.run(path)}
    except InputTimeout:
        return "hang", {"error": f"no result after {time_limit_s} s"}
    except MemoryError:
        return "memory", {"error": "MemoryError (address-space limit)"}
    except Px4mixError as e:
        msg = str(e)
        if "\n" in msg or not msg.strip():
            return "bad_message", {"error": msg[:2000], "exit_code": e.exit_code, "signature": signature(e)}
        return "clean", {"exit_code": e.exit_code, "error": msg[:300]}
    except Exception as e:  # noqa: BLE001 - classifying them is the point
        return "internal", {"error": f"{type(e).__name__}: {str(e)[:500]}", "signature": signature(e),
                            "traceback": "".join(traceback.format_exception(e))[-4000:]}
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)


def damaged_share(clean: bytes, damaged: bytes) -> float:
    """Share of ``clean`` between the first and the last byte where ``damaged`` differs from it."""
    n = min(len(clean), len(damaged))
    head = next((i for i in range(n) if clean[i] != damaged[i]), n)
    tail = 0
    while tail < n - head and clean[-1 - tail] == damaged[-1 - tail]:
        tail += 1
    return (max(len(clean), len(damaged)) - head - tail) / max(1, len(clean))


def _reports_damage_beyond(flog, base) -> bool:
    """Whether ``flog`` says something about damage that its undamaged copy ``base`` does not: a corruption or
    warning line of its own, or more dropouts (a damaged copy can have fewer: its data, and their gaps, are gone)."""
    said = set(flog.meta.corruption) | set(flog.meta.warnings)
    return bool(said - set(base.meta.corruption) - set(base.meta.warnings)) or \
        len(flog.meta.dropouts) > len(base.meta.dropouts)


def silent_loss(target, inp, result, work: Path, time_limit_s: float) -> dict | None:
    """Compare a damaged log's read with its undamaged copy's: None when the loss is within what the damage
    explains or the reader reported the damage; else the details of a silent loss."""
    from px4mix.flightlog import FlightLog

    if inp.clean is None or not isinstance(result, FlightLog):
        return None
    path = write_input(type(inp)(inp.clean, inp.main, inp.recipe), work)
    outcome, det = run_one(target, path, time_limit_s)
    if outcome != "ok" or not isinstance(det["result"], FlightLog):
        return None  # the undamaged cut itself is not a readable log: nothing to compare against
    base = det["result"]
    want = sum(len(s) for s in base.signals.values())
    got = sum(len(s) for s in result.signals.values())
    if want == 0 or _reports_damage_beyond(result, base):
        return None
    share = damaged_share(inp.clean[inp.main], inp.files[inp.main])
    lost = 1.0 - got / want
    if lost <= SILENT_LOSS_FLOOR + SILENT_LOSS_PER_DAMAGE * share:
        return None
    return {"error": f"{100 * lost:.1f} % of the samples lost ({got} of {want}) without a damage report; "
                     f"the damage spans {100 * share:.2f} % of the file",
            "signature": f"silent_loss in {target.name}", "read_fraction": round(got / want, 4)}


def check_after_run(target, inp, outcome: str, det: dict, root: Path, digest: str, work: Path,
                    time_limit_s: float) -> tuple[str, dict]:
    """The checks on a run that did not fail by itself: its input files unchanged (``digest`` taken before the
    run), and no silent loss."""
    if outcome in ("ok", "clean") and _digest(root) != digest:
        return "modified_input", {"error": "the reader changed its input file"}
    if outcome == "ok":
        loss = silent_loss(target, inp, det.pop("result"), work, time_limit_s)
        if loss is not None:
            return "silent_loss", loss
    return outcome, det


def minimise(target, inp, work: Path, sig: str, time_limit_s: float, budget_s: float):
    """Shrink the main file of ``inp`` while the same failure signature reproduces: shortest prefix first
    (binary search), then chunk removal with halving chunk sizes, within ``budget_s``."""
    t_end = time.monotonic() + budget_s
    key = inp.main if inp.main in inp.files else max(inp.files, key=lambda k: len(inp.files[k]))
    data = inp.files[key]
    tries = 0

    def same(candidate: bytes) -> bool:
        nonlocal tries
        tries += 1
        files = dict(inp.files)
        files[key] = candidate
        trial = type(inp)(files, inp.main, inp.recipe)
        path = write_input(trial, work)
        outcome, det = run_one(target, path, min(time_limit_s, 10.0))
        return outcome in ("internal", "bad_message") and det.get("signature") == sig

    lo, hi = 1, len(data)
    while lo < hi and time.monotonic() < t_end:
        mid = (lo + hi) // 2
        if same(data[:mid]):
            hi = mid
        else:
            lo = mid + 1
    if hi < len(data) and same(data[:hi]):
        data = data[:hi]
    chunk = max(1, len(data) // 8)
    while chunk >= 1 and time.monotonic() < t_end:
        i, changed = 0, False
        while i < len(data) and time.monotonic() < t_end:
            cand = data[:i] + data[i + chunk:]
            if cand and same(cand):
                data, changed = cand, True
            else:
                i += chunk
        if not changed:
            chunk //= 2
    files = dict(inp.files)
    files[key] = data
    return type(inp)(files, inp.main, inp.recipe), tries


def _repro_dir(out: Path, target_name: str, outcome: str, det: dict) -> Path:
    sig = det.get("signature", det.get("error", outcome))
    return out / "repro" / target_name / f"{outcome}-{hashlib.sha1(sig.encode()).hexdigest()[:10]}"


def _repro_slots(out: Path, target_name: str, outcome: str, det: dict) -> bool:
    base = _repro_dir(out, target_name, outcome, det)
    return not base.exists() or len(list(base.glob("*"))) < REPROS_PER_SIGNATURE


def save_reproducer(out: Path, target_name: str, seed: int, index: int, outcome: str, det: dict, inp,
                    minimised=None, tries: int = 0) -> Path:
    base = _repro_dir(out, target_name, outcome, det)
    if not _repro_slots(out, target_name, outcome, det):  # a few examples per signature; the counts keep the rest
        return base
    d = base / f"i{index}"
    for sub, files in (("input", inp.files), ("minimised", minimised and minimised.files), ("clean", inp.clean)):
        if not files:
            continue
        for name, data in files.items():
            p = d / sub / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
    info = {"target": target_name, "seed": seed, "index": index, "outcome": outcome, "recipe": inp.recipe,
            "input_bytes": inp.size, "minimised_bytes": minimised.size if minimised else None,
            "minimise_runs": tries, **det}
    (d / "info.json").write_text(json.dumps(info, indent=1))
    return d


def worker_main(conn, seed: int, out: str, time_limit_s: float, mem_limit_mb: int, minimise_s: float) -> None:
    import warnings

    warnings.simplefilter("ignore")
    import logging

    logging.disable(logging.CRITICAL)
    from tools.fuzz.targets import TARGETS

    out_dir = Path(out)
    corpus_dir = out_dir / "corpus"
    corpora: dict[str, dict] = {}
    tmp_root = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
    work = Path(tempfile.mkdtemp(prefix=f"px4mix-fuzz-{os.getpid()}-", dir=tmp_root))
    # import what the targets use before the limit is set, so the cap applies to reading inputs only
    import px4mix.logs.csv.reader  # noqa: F401
    import px4mix.logs.dataflash.reader  # noqa: F401
    import px4mix.logs.tlog.reader  # noqa: F401
    import px4mix.logs.ulog.reader  # noqa: F401
    import px4mix.sim.scenario  # noqa: F401
    import px4mix.export.verify  # noqa: F401
    limit = _status_kb("VmSize") * 1024 + mem_limit_mb * (1 << 20)
    resource.setrlimit(resource.RLIMIT_AS, (limit, resource.RLIM_INFINITY))
    try:
        while True:
            job = conn.recv()
            if job is None:
                break
            name, index = job
            target = TARGETS[name]
            if name not in corpora:
                corpora[name] = target.corpus(corpus_dir)
            t0 = time.perf_counter()
            try:
                inp = make_input(target, seed, index, corpora[name])
            except Exception as e:  # a mutator bug, not a reader's: counted apart, never hidden
                conn.send({"target": name, "index": index, "outcome": "skipped", "seconds": 0.0, "bytes": 0,
                           "peak_bytes": None, "error": f"input generator failed: {type(e).__name__}: {e}"})
                continue
            root = work / "in"
            path = write_input(inp, root)
            digest = _digest(root)
            rss0 = reset_peak()
            n_modules = len(sys.modules)
            t1, c1 = time.perf_counter(), time.process_time()
            outcome, det = run_one(target, path, time_limit_s)
            dt, cpu = time.perf_counter() - t1, time.process_time() - c1
            peak = max(0, peak_rss() - rss0)
            outcome, det = check_after_run(target, inp, outcome, det, root, digest, work / "clean", time_limit_s)
            res = {"target": name, "index": index, "outcome": outcome, "seconds": round(dt, 4), "cpu_s": round(cpu, 4),
                   "make_seconds": round(t1 - t0, 4), "bytes": inp.size, "peak_bytes": peak,
                   "new_modules": len(sys.modules) - n_modules,  # > 0: the peak includes first-time imports
                   "exit_code": det.get("exit_code")}
            if outcome in FAILURES:
                res["error"] = det.get("error", "")[:300]
                res["signature"] = det.get("signature")
                mini, tries = None, 0
                if outcome in ("internal", "bad_message") and minimise_s > 0 and _repro_slots(out_dir, name, outcome, det):
                    mini, tries = minimise(target, inp, work / "min", det["signature"], time_limit_s, minimise_s)
                res["repro"] = str(save_reproducer(out_dir, name, seed, index, outcome, det, inp, mini, tries))
            elif outcome == "clean":
                res["error"] = det["error"][:160]
            conn.send(res)
    finally:
        shutil.rmtree(work, ignore_errors=True)
