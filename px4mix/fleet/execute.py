"""Run fleet tasks (per log or per vehicle) on a local process pool (default) or a Ray cluster.

Both backends call the same pure task function on the same arguments, so their results are identical bit for
bit; the caller orders results by task, never by completion. Guarantees:
  * a task that raises returns a failure record (``TaskFailure``) instead of stopping the run;
  * worker loss (a crashed or killed worker process) is retried: the pool is rebuilt and the tasks that were in
    flight run again one at a time, so the task that kills its worker is found and marked failed after
    ``retries`` further losses while the others complete; Ray retries lost tasks itself (``max_retries``);
  * memory per task is bounded: pool workers run under RLIMIT_DATA = what the worker holds at start +
    ``task_memory_mb`` (heap and private
    writable mappings, i.e. what numpy allocates; not RLIMIT_AS, which torch's address-space reservations alone
    exceed): a task over it gets a MemoryError and a failure record. Ray tasks request ``memory=task_memory_mb``
    from the scheduler, and Ray's memory monitor kills and retries the task using the most memory when a node
    runs short (Ray reuses worker processes for many tasks, so a process limit is not set there).
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

from px4mix.errors import ConfigError

log = logging.getLogger(__name__)

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class ExecConfig:
    workers: int = 2  # worker processes (pool) or concurrent tasks (Ray: CPUs of a cluster started here)
    ray: str | None = None  # None: local process pool; "auto": a running Ray cluster, else a local one; or an address
    retries: int = 2  # extra attempts of a task whose worker was lost
    task_memory_mb: int | None = 4096  # per-task memory bound (MB); None: unbounded

    def __post_init__(self):
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        if self.retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.retries}")
        if self.task_memory_mb is not None and self.task_memory_mb < 64:
            raise ConfigError(f"task memory {self.task_memory_mb} MB: need >= 64 MB")

    @property
    def backend(self) -> str:
        return "process_pool" if self.ray is None else "ray"


@dataclass(frozen=True)
class TaskFailure:
    """What a task returned instead of a result: the exception type and message (no traceback objects, so it
    pickles the same on every backend)."""

    kind: str
    message: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}"


def call_task(fn: Callable, arg) -> Any:
    """Run one task; any exception becomes a TaskFailure (a corrupt log fails only its own row)."""
    try:
        return fn(arg)
    except MemoryError:
        return TaskFailure("MemoryError", "task exceeded its memory bound")
    except Exception as e:  # noqa: BLE001 - the failure is the task's result
        return TaskFailure(type(e).__name__, str(e)[:500])


def _init_worker(task_memory_mb: int | None) -> None:
    os.environ.update(THREAD_ENV)
    if task_memory_mb is not None:
        import resource

        # the bound is on what tasks allocate beyond what the (forked) worker already holds at start
        limit = int(task_memory_mb) * 2**20 + _data_bytes()
        soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
        if hard != resource.RLIM_INFINITY:
            limit = min(limit, hard)
        resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))


def _data_bytes() -> int:
    """The process's current data segment (VmData: heap + private writable mappings), 0 where unknown."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmData:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_tasks(fn: Callable, tasks: Sequence, cfg: ExecConfig = ExecConfig(),
              progress: Callable[[int, int], None] | None = None) -> Iterator[tuple[int, Any]]:
    """Yield (task index, result or TaskFailure) as tasks complete. ``fn`` must be a picklable module-level
    function of one argument."""
    tasks = list(tasks)
    if not tasks:
        return
    gen = _run_ray(fn, tasks, cfg) if cfg.ray is not None else _run_pool(fn, tasks, cfg)
    done = 0
    for i, r in gen:
        done += 1
        if progress:
            progress(done, len(tasks))
        yield i, r


def _run_serial(fn, tasks, cfg) -> Iterator[tuple[int, Any]]:
    for i, t in enumerate(tasks):
        yield i, call_task(fn, t)


def _run_pool(fn, tasks, cfg: ExecConfig) -> Iterator[tuple[int, Any]]:
    todo = list(range(len(tasks)))
    losses: dict[int, int] = {}
    suspects: list[int] = []
    while todo or suspects:
        if suspects:  # after a worker loss: the tasks that were in flight, one at a time, to find the culprit
            i = suspects.pop(0)
            res = _pool_pass(fn, tasks, [i], 1, cfg)
        else:
            res = _pool_pass(fn, tasks, todo, cfg.workers, cfg)
            todo = []
        for item in res:
            if item[0] == "lost":
                for j in item[1]:
                    losses[j] = losses.get(j, 0) + 1
                    if losses[j] > cfg.retries:
                        yield j, TaskFailure("WorkerLost", f"worker process died {losses[j]} times running this task")
                    else:
                        suspects.append(j)
                todo = list(item[2]) + todo  # a suspect's pass has no queue: the main queue stays
                log.warning("fleet: a worker process died; %d task(s) retried alone", len(item[1]))
                break
            yield item[1], item[2]


def _pool_pass(fn, tasks, indices: list[int], workers: int, cfg: ExecConfig):
    """One pool over ``indices`` with at most ``workers`` tasks in flight; yields ("ok", i, result), or once
    ("lost", in-flight indices, never-started indices) when the pool breaks."""
    queue = list(indices)
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(cfg.task_memory_mb,)) as pool:
        inflight: dict = {}
        while queue or inflight:
            while queue and len(inflight) < workers:
                i = queue.pop(0)
                inflight[pool.submit(call_task, fn, tasks[i])] = i
            finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            for f in finished:
                try:
                    r = f.result()
                except BrokenProcessPool:
                    lost = sorted(inflight.values())
                    yield "lost", lost, queue
                    return
                yield "ok", inflight.pop(f), r


def _ray_connect(cfg: ExecConfig):
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs the optional Ray extra: pip install 'px4mix[fleet]'") from None
    if ray.is_initialized():
        return ray
    env = {"env_vars": dict(THREAD_ENV)}
    if cfg.ray == "auto":
        try:
            ray.init(address="auto", runtime_env=env, log_to_driver=False)
        except ConnectionError:
            log.info("fleet: no running Ray cluster found; starting a local one with %d CPUs", cfg.workers)
            ray.init(num_cpus=cfg.workers, runtime_env=env, log_to_driver=False, include_dashboard=False)
    else:
        try:
            ray.init(address=cfg.ray, runtime_env=env, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise ConfigError(f"--ray {cfg.ray}: cannot connect to a Ray cluster there: {e}") from None
    return ray


def _run_ray(fn, tasks, cfg: ExecConfig) -> Iterator[tuple[int, Any]]:
    ray = _ray_connect(cfg)
    opts: dict = {"max_retries": cfg.retries, "num_cpus": 1}
    res = ray.cluster_resources()
    if cfg.task_memory_mb is not None:
        # never more than a CPU's share of the cluster's memory: a request no node can meet would wait forever
        share = res.get("memory", 0.0) / max(res.get("CPU", 1.0), 1.0)
        opts["memory"] = int(min(cfg.task_memory_mb * 2**20, share)) if share > 0 else int(cfg.task_memory_mb * 2**20)
    remote = ray.remote(**opts)(call_task)
    fn_ref = ray.put(fn)
    # bounded submission: at most 4 tasks per CPU queued, so a huge fleet never sits in the object store at once
    window = max(4 * int(res.get("CPU", cfg.workers)), 1)
    refs: dict = {}
    nxt = 0
    t0 = time.perf_counter()
    while nxt < len(tasks) or refs:
        while nxt < len(tasks) and len(refs) < window:
            refs[remote.remote(fn_ref, tasks[nxt])] = nxt
            nxt += 1
        ready, _ = ray.wait(list(refs), num_returns=1)
        for ref in ready:
            i = refs.pop(ref)
            try:
                yield i, ray.get(ref)
            except Exception as e:  # noqa: BLE001 - Ray gave up on the task (worker lost > max_retries times, ...)
                yield i, TaskFailure("RayTaskError", f"{type(e).__name__}: {str(e).splitlines()[0][:300]}")
    log.debug("fleet: %d Ray tasks in %.1f s", len(tasks), time.perf_counter() - t0)
