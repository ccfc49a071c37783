"""sim-batch: many randomised flights of one scenario, vectorised in chunks and spread over worker processes.

Flight i gets seed ``seed0 + i`` and, with ``randomize``, a random subset of effects with parameters drawn from
the typical ranges of REFERENCE.md section 6 (drawn from that seed, so a flight is reproducible alone).
Each chunk of flights runs as one vectorised ``simulate_batch``; chunks go to a process pool.
"""

from __future__ import annotations

import json
import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from px4mix.errors import ConfigError
from px4mix.io import atomic_write_text
from px4mix.sim.effects import Effect, EffectName, GroundEffectModel, check_effect_list, make_effect

log = logging.getLogger(__name__)

EFFECT_PROBABILITY = 0.35  # chance each effect is on in a randomised flight


def random_effects(seed: int, duration_s: float, n_motors: int, base: Sequence[Effect] = ()) -> list[Effect]:
    """A reproducible random set of effects for one flight (in addition to ``base``)."""
    rng = np.random.default_rng([int(seed), 2])
    u = rng.uniform
    present = {e.name for e in base}
    draws = {
        EffectName.GROUND_EFFECT: lambda: {"model": rng.choice([m.value for m in GroundEffectModel])},
        EffectName.ROTOR_DRAG: lambda: {"c": u(0.5e-4, 2e-4)},
        EffectName.FRAME_DRAG: lambda: {"c": u(0.005, 0.01)},
        EffectName.TRANSLATIONAL_LIFT: lambda: {"k_h": u(1e-3, 4e-3)},
        EffectName.WIND: lambda: {"speed": u(0.0, 8.0), "heading_deg": u(0, 360), "gust_sigma": u(0.0, 1.5)},
        EffectName.BATTERY_SAG: lambda: {"soc0": u(0.5, 1.0), "capacity_mah": u(1500, 5000)},
        EffectName.MOTOR_LAG: lambda: {"tau_s": u(0.03, 0.1)},
        EffectName.MOTOR_WEAK: lambda: {"motor": int(rng.integers(n_motors)) + 1, "eta": u(0.7, 0.95),
                                        "start": u(0.0, 0.8) * duration_s},
        EffectName.COM_OFFSET: lambda: {"x": u(-0.03, 0.03), "y": u(-0.03, 0.03)},
        EffectName.THRUST_SCALE: lambda: {"eps": u(-0.1, 0.1)},
        EffectName.ACTUATOR_DELAY: lambda: {"delay_s": u(0.004, 0.03)},
        EffectName.PAYLOAD_DROP: lambda: {"mass_kg": u(0.05, 0.25), "drop_s": u(0.3, 0.8) * duration_s},
    }
    out = list(base)
    for name, draw in draws.items():
        on = rng.uniform() < EFFECT_PROBABILITY
        values = draw()  # always drawn, so one effect's presence does not shift the others' parameters
        if on and name not in present:
            out.append(make_effect(name.value, values, where=f"random effects (seed {seed})"))
    return out


@dataclass(frozen=True)
class FlightJob:
    index: int
    seed: int
    effects: tuple[Effect, ...]


def _run_chunk(scenario_spec, duration_s, jobs: list[FlightJob], out_dir: str | None, write_logs: bool) -> list[dict]:
    from px4mix.sim.recorder import build_flightlog, write_outputs
    from px4mix.sim.scenario import load_scenario
    from px4mix.sim.simulator import simulate_batch

    sc = load_scenario(scenario_spec) if isinstance(scenario_spec, (str, Path)) else scenario_spec
    if duration_s is not None:
        sc = sc.with_duration(duration_s)
    res = simulate_batch(sc, [list(j.effects) for j in jobs], [j.seed for j in jobs], record=write_logs)
    rows = []
    for b, job in enumerate(jobs):
        row = {"index": job.index, "seed": job.seed, "effects": [e.name.value for e in job.effects],
               "sim_s": res.stats["sim_s"], "chunk_wall_s": res.wall_s, "chunk_vehicles": len(jobs)}
        if write_logs:
            one = res.vehicle(b)
            tr = one.trace
            air = tr["contact"] < 0.5
            err = np.linalg.norm(tr["pos_ned_m"] - tr["pos_sp_ned_m"], axis=1)
            row["max_tracking_error_m"] = float(err[air].max()) if air.any() else 0.0
            row["landed_disarmed"] = bool(tr["armed"][-1] < 0.5)
            if out_dir is not None:
                one.flightlog = build_flightlog(one, seed=job.seed)
                paths = write_outputs(one, Path(out_dir) / f"flight_{job.index:04d}.ulg")
                row["ulog"] = paths["ulog"].name
        rows.append(row)
    return rows


def _chunk_task(arg) -> list[dict]:
    """One chunk as a single-argument task (for px4mix.fleet.execute on Ray)."""
    return _run_chunk(*arg)


def _preload_worker_modules(write_logs: bool) -> None:
    """Import what the workers run before they are forked, so each does not import it again (~0.5 s each:
    pandas through the FlightLog, the ULog writer, segmentation)."""
    import px4mix.sim.simulator  # noqa: F401

    if write_logs:
        import px4mix.logs.px4.ulog_writer  # noqa: F401
        import px4mix.logs.segmentation  # noqa: F401
        import px4mix.logs.sidecar  # noqa: F401
        import px4mix.sim.recorder  # noqa: F401


def split_chunks(jobs: list, chunk: int, workers: int) -> list[list]:
    """Contiguous chunks of at most ``chunk`` jobs, as equal in size as possible and, with several workers, a
    multiple of ``workers`` in number (as long as there are jobs for it): 8 flights with chunk 8 on 2 workers are
    2 chunks of 4, not one chunk that leaves a core idle; 10 with chunk 8 are 4 + 4 + ... not 8 + 2."""
    n = len(jobs)
    if n == 0:
        return []
    k = -(-n // chunk)
    if workers > 1:
        k = min(-(-k // workers) * workers, n)
    base, extra = divmod(n, k)
    out, i = [], 0
    for c in range(k):
        size = base + (c < extra)
        out.append(jobs[i:i + size])
        i += size
    return out


def run_batch(scenario_spec, n_flights: int, *, out_dir: str | Path | None = None, seed0: int = 0,
              effects: Sequence[Effect] = (), randomize: bool = True, workers: int = 2, chunk: int = 16,
              duration_s: float | None = None, write_logs: bool = True,
              progress: Callable[[int, int], None] | None = None, ray: str | None = None) -> dict:
    """Simulate ``n_flights`` flights; writes ``flight_NNNN.ulg`` + truth sidecars and ``index.json`` into
    ``out_dir`` (if given). Returns the index dict (per-flight rows and throughput). ``ray``: run the chunks on a
    Ray cluster ('auto' or an address, as ``px4mix fleet --ray``) instead of the local process pool; the flights
    are the same (each is seeded on its own), and out_dir must be a path every Ray node can write."""
    import time

    from px4mix.sim.scenario import load_scenario

    if n_flights < 1 or workers < 1 or chunk < 1:
        raise ConfigError(f"sim-batch: need n >= 1, workers >= 1, chunk >= 1 (got {n_flights}, {workers}, {chunk})")
    check_effect_list(list(effects))
    sc = load_scenario(scenario_spec) if isinstance(scenario_spec, (str, Path)) else scenario_spec
    from px4mix.sim.scenario import compile_mission

    dur = compile_mission(sc if duration_s is None else sc.with_duration(duration_s), 0.01).duration_s
    jobs = []
    for i in range(n_flights):
        s = seed0 + i
        effs = random_effects(s, dur, sc.vehicle.rotor_count, effects) if randomize else list(effects)
        jobs.append(FlightJob(i, s, tuple(effs)))
    chunks = split_chunks(jobs, chunk, workers)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    out = None if out_dir is None else str(out_dir)
    rows: list[dict] = []
    t0 = time.perf_counter()
    if ray is not None:
        from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks

        args = [(sc, duration_s, c, out, write_logs) for c in chunks]
        for _, r in run_tasks(_chunk_task, args, ExecConfig(workers=workers, ray=ray, task_memory_mb=None)):
            if isinstance(r, TaskFailure):
                raise RuntimeError(f"sim-batch: a chunk failed on Ray: {r}")
            rows.extend(r)
            if progress:
                progress(len(rows), n_flights)
    elif workers == 1 or len(chunks) == 1:
        for c in chunks:
            rows.extend(_run_chunk(sc, duration_s, c, out, write_logs))
            if progress:
                progress(len(rows), n_flights)
    else:
        _preload_worker_modules(write_logs)
        with ProcessPoolExecutor(max_workers=min(workers, len(chunks), os.cpu_count() or 1)) as pool:
            futs = [pool.submit(_run_chunk, sc, duration_s, c, out, write_logs) for c in chunks]
            for f in as_completed(futs):
                rows.extend(f.result())
                if progress:
                    progress(len(rows), n_flights)
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: r["index"])
    sim_total = float(sum(r["sim_s"] for r in rows))
    index = {"scenario": sc.name, "n_flights": n_flights, "seed0": seed0, "randomized": randomize,
             "workers": workers, "backend": "process_pool" if ray is None else "ray", "chunk": chunk, "chunk_sizes": [len(c) for c in chunks], "wall_s": wall, "vehicle_seconds": sim_total,
             "vehicle_seconds_per_wall_second": sim_total / max(wall, 1e-9), "flights": rows}
    if out_dir is not None:
        atomic_write_text(Path(out_dir) / "index.json", json.dumps(index, indent=1))
    return index
