"""The axes of ``identify`` on several cores (issue 16: three axes of a 3-minute log in <= 10 s on 2 cores).

Each axis is two independent tasks: its black-box models (ARX, ARMAX, NARX; ``identify_axis`` without the
physical part) and its grey-box rate plant with jackknife intervals (``physical_parameters``). The tasks run in
a pool of forked processes, longest first (the model tasks, then the physical ones), and each axis is merged
back into the serial run's shape: same keys in the same order, ``seconds`` the sum of its two tasks.

Equal to the serial run: every task is deterministic given (logs, axis, config) (the net's restarts draw from
their own seeded generator), and the serial and parallel runs both do their numpy work on one BLAS thread
(px4mix/blas.py), so not even a BLAS partition differs; tests/test_ident_parallel.py compares the JSON.

Fork, not spawn: the workers inherit the logs and the imported modules (scipy.optimize, sysidentpy, control:
1-2 s of imports that a spawned worker would pay again) instead of pickling them. The pool forks every worker
before it starts its own threads. Where fork is missing (Windows, macOS's default), inside a daemonic worker
(a fleet pool) or with ``workers=1``, the axes run serially in this process.

Before that, `px4mix ident` reads its logs in a forked child while this process does those imports
(``read_beside_imports``): the two serial steps ahead of the pool overlap on the second core, and no work is
done twice (the logs come back through a pipe: 15 MB, ~40 ms for a 3-minute 250 Hz log).
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator

from px4mix.blas import one_blas_thread
from px4mix.errors import InsufficientDataError

# what identify_axis imports on first use: imported once in the parent, shared by the forked workers
_LAZY_MODULES = ("px4mix.ident.narx", "px4mix.ident.net", "px4mix.ident.physical", "px4mix.ident.linear",
                 "px4mix.ident.validate", "scipy.optimize", "scipy.signal", "sysidentpy.model_structure_selection",
                 "control")

_JOB = None  # (logs, cfg, keep wanted): set in the parent just before the fork, read by the workers


def n_tasks(cfg) -> int:
    """Tasks of a run: per axis its models, and its physical plant where the run wants one."""
    from px4mix.ident.run import wants_physical

    return len(cfg.axes) * (2 if wants_physical(cfg) else 1)


def worker_count(workers: int, n_tasks: int) -> int:
    """Processes to use: ``workers`` (0 = one per core), at most one per task; 1 where fork cannot serve."""
    if workers == 1 or n_tasks < 2:
        return 1
    if "fork" not in multiprocessing.get_all_start_methods() or multiprocessing.current_process().daemon:
        return 1
    n = workers if workers > 0 else (os.cpu_count() or 1)
    return max(1, min(n, n_tasks))


def preload() -> None:
    """Import what identify_axis imports on first use (once, before the workers fork)."""
    for name in _LAZY_MODULES:
        importlib.import_module(name)


def _read_into(read: Callable[[], list], conn) -> None:
    """The reading child: ``read()``'s logs, or the error it raised, sent back through ``conn``."""
    try:
        res = ("ok", read())
    except BaseException as e:  # noqa: BLE001 - every outcome goes back to the parent
        res = ("error", e)
    try:
        conn.send(res)
    except Exception as e:  # noqa: BLE001 - an error that does not pickle
        conn.send(("error", RuntimeError(f"reading the logs failed: {e!r}")))
    finally:
        conn.close()


def read_beside_imports(read: Callable[[], list], workers: int, n_tasks: int) -> list:
    """``read()`` (the logs) in a forked child while this process runs ``preload``; where the run is serial
    (``worker_count`` is 1) just ``read()``. Whatever ``read`` raises is raised here (px4mix's errors carry their
    exit code; a traceback is not carried)."""
    if worker_count(workers, n_tasks) == 1:
        return read()
    ctx = multiprocessing.get_context("fork")
    receiver, sender = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_read_into, args=(read, sender), daemon=True)
    child.start()
    sender.close()  # the child's end: receiving then ends in EOFError if the child dies without sending
    try:
        preload()
        try:
            kind, value = receiver.recv()  # before join: the child blocks on a full pipe until this reads
        except EOFError:
            kind, value = "error", None
    finally:
        receiver.close()
        child.join()
    if kind == "error":
        raise value if value is not None else RuntimeError(
            f"the process reading the logs ended with status {child.exitcode} without handing them back")
    return value


def _run_task(task: tuple[str, str]):
    from px4mix.ident.run import identify_axis, physical_or_error

    kind, axis = task
    logs, cfg, want_keep = _JOB
    with one_blas_thread():
        if kind == "physical":
            t = time.perf_counter()
            return task, physical_or_error(logs, axis, cfg), time.perf_counter() - t
        keep = {} if want_keep else None
        try:
            out = identify_axis(logs, axis, cfg, keep, physical=False)
        except InsufficientDataError as e:
            return task, e, None
        return task, out, (keep or {}).get(axis)


def _merge(models, physical: tuple[dict, float] | None):
    """One axis as the serial run returns it: 'physical' just before 'seconds', seconds of both tasks."""
    if isinstance(models, Exception) or physical is None:
        return models
    out = dict(models)
    seconds = out.pop("seconds")
    out["physical"], phys_s = physical
    out["seconds"] = seconds + phys_s
    return out


def identify_axes(logs, cfg, keep: dict | None) -> Iterator[tuple[str, dict | InsufficientDataError]]:
    """(axis, result or the InsufficientDataError that stopped it) per axis of ``cfg.axes``, as axes finish."""
    from px4mix.ident.run import identify_axis, wants_physical

    phys = wants_physical(cfg)
    tasks = [("models", ax) for ax in cfg.axes] + ([("physical", ax) for ax in cfg.axes] if phys else [])
    n = worker_count(cfg.workers, len(tasks))
    if n == 1:
        with one_blas_thread():
            for ax in cfg.axes:
                try:
                    res = identify_axis(logs, ax, cfg, keep)
                except InsufficientDataError as e:
                    res = e
                yield ax, res
        return
    global _JOB
    preload()
    _JOB = (logs, cfg, keep is not None)
    done: dict[str, dict] = {ax: {} for ax in cfg.axes}
    try:
        with multiprocessing.get_context("fork").Pool(n) as pool:
            for (kind, ax), res, extra in pool.imap_unordered(_run_task, tasks):
                done[ax][kind] = (res, extra)
                if "models" in done[ax] and (not phys or "physical" in done[ax]):
                    models, kept = done[ax]["models"]
                    if keep is not None and kept is not None:
                        keep[ax] = kept
                    yield ax, _merge(models, done[ax].get("physical"))
    finally:
        _JOB = None
