"""`px4mix fleet gap|fit`: existing analyses over the scanned fleet, results stored beside the scan.

gap    per log: px4mix.gap.diagnose.diagnose_gap -> FLEET_DIR/gap.parquet (verdict, gap size = held-out residual
       RMS before any effect is added, the shrink fraction, the whole result as JSON)
fit    per vehicle: px4mix.models.pipeline.fit_logs over all of one vehicle's fit-capable logs, so its thrust
       curve is identified once across its flights -> FLEET_DIR/fit.parquet (THR_MDL_FAC with 95 % CI, ...)
ident  per log: px4mix.fleet.ident (px4mix.ident.run.identify) -> FLEET_DIR/ident.parquet
Every row carries the px4mix version and the parameters that produced it; a row is recomputed only when its
inputs (sha256 of the log, or of the vehicle's set of logs, and of the CSV mapping the scan stored for it) or
the parameters change. Logs are read with the mapping the scan stored (px4mix.fleet.mapping). Results of the other
analyses are read defensively (``.get``): their JSON is still evolving.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from px4mix import __version__
from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks
from px4mix.fleet.store import PartWriter, analysis_schema, fleet_dir, read_rows

log = logging.getLogger(__name__)

GAP_COLUMNS = [("verdict_effect", "string"), ("verdict_motor", "int64"), ("verdict_confidence", "float64"),
               ("supported", "bool"), ("gap_size", "float64"), ("shrink_fraction", "float64")]
FIT_COLUMNS = [("n_logs", "int64"), ("thr_mdl_fac", "float64"), ("thr_mdl_fac_lo", "float64"),
               ("thr_mdl_fac_hi", "float64"), ("thr_mdl_fac_identified", "bool"), ("recommended", "string"),
               ("test_fit_percent", "float64")]


@dataclass(frozen=True)
class GapParams:
    n_boot: int = 100
    seed: int = 0


@dataclass(frozen=True)
class FitParams:
    models: tuple[str, ...] = ("baseline",)
    seed: int = 0
    max_logs: int = 20  # per vehicle: the most recent fit-capable logs (bounded memory per task)


def _params_json(p) -> str:
    from dataclasses import asdict

    return json.dumps(asdict(p), sort_keys=True)


def _key(*parts: str) -> str:
    return hashlib.sha256("\x1f".join(parts).encode()).hexdigest()[:32]


def _mapping_parts(*rows: dict) -> list[str]:
    """The mapping hashes that enter an analysis key ([] where no log has a mapping: keys of stores made before
    mappings existed stay valid)."""
    shas = [r.get("mapping_sha256") or "" for r in rows]
    return ["mapping", *shas] if any(shas) else []


def _json(x) -> str:
    from px4mix.gap.diagnose import sanitize

    return json.dumps(sanitize(x), sort_keys=True, default=str)


def gap_one(task: tuple) -> dict:
    """Task: diagnose_gap on one log -> a gap.parquet row."""
    from px4mix.fleet.mapping import read_fleet_log
    from px4mix.gap.diagnose import diagnose_gap

    key, vid, path, sha, params_json, mapping = task
    p = GapParams(**json.loads(params_json))
    t0 = time.perf_counter()
    res = diagnose_gap(read_fleet_log(path, mapping), n_boot=p.n_boot, seed=p.seed)
    res.pop("runtime_s", None)  # timing stays out of the result, so reruns and backends compare bit for bit
    verdict = res.get("verdict") or {}
    shrink = res.get("shrink") or {}
    motor = verdict.get("motor")
    return {"key": key, "vehicle_id": vid, "path": path, "sha256": sha, "px4mix_version": __version__,
            "params": params_json, "verdict_effect": verdict.get("effect"),
            "verdict_motor": int(motor) if isinstance(motor, (int, float)) else None,
            "verdict_confidence": verdict.get("confidence"), "supported": verdict.get("supported"),
            "gap_size": shrink.get("before"), "shrink_fraction": shrink.get("fraction"),
            "result_json": _json(res), "error": None, "error_kind": None, "run_s": time.perf_counter() - t0}


def fit_one(task: tuple) -> dict:
    """Task: fit_logs over one vehicle's logs -> a fit.parquet row."""
    from px4mix.fleet.mapping import read_fleet_log
    from px4mix.models.pipeline import FitConfig, fit_logs

    key, vid, paths, shas, params_json, mappings = task
    p = FitParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(params_json).items()})
    t0 = time.perf_counter()
    logs = [read_fleet_log(path, m) for path, m in zip(paths, mappings)] if any(mappings) else list(paths)
    summary = fit_logs(logs, FitConfig(models=p.models, seed=p.seed, progress=False))
    fac = ((summary.get("px4_params") or {}).get("fit") or {}).get("thr_mdl_fac") or {}
    ci = fac.get("ci95") or [None, None]
    rec = summary.get("recommended")
    fit_pct = ((summary.get("models") or {}).get(rec) or {}).get("fit_percent") if rec else None
    if isinstance(fit_pct, dict):
        fit_pct = fit_pct.get("test")
    return {"key": key, "vehicle_id": vid, "path": None, "sha256": _key(*shas), "px4mix_version": __version__,
            "params": params_json, "n_logs": len(paths), "thr_mdl_fac": fac.get("value"),
            "thr_mdl_fac_lo": ci[0] if len(ci) > 0 else None, "thr_mdl_fac_hi": ci[1] if len(ci) > 1 else None,
            "thr_mdl_fac_identified": (summary.get("px4_params") or {}).get("fit", {}).get("identified"),
            "recommended": rec, "test_fit_percent": fit_pct if isinstance(fit_pct, (int, float)) else None,
            "result_json": _json(summary), "error": None, "error_kind": None, "run_s": time.perf_counter() - t0}


def _ok_rows(fdir: Path, vehicle: str | None, need: str | None) -> list[dict]:
    rows = [r for r in read_rows(fdir / "logs.parquet") if not r.get("error")]
    if vehicle is not None:
        rows = [r for r in rows if r["vehicle_id"] == vehicle]
        if not rows:
            raise ConfigError(f"--vehicle {vehicle}: no scanned log of that vehicle in {fdir}")
    if need:
        rows = [r for r in rows if r.get(need)]
    return rows


def _run(fdir: Path, table: str, columns, tasks: list[tuple], fn, cfg: ExecConfig, progress) -> dict:
    schema = analysis_schema(columns)
    parts = PartWriter(fdir, table, schema, key="key", every=20)
    done = {r["key"]: r for r in parts.merge(sort_by=("vehicle_id", "path", "key"))}
    todo = [t for t in tasks if t[0] not in done or done[t[0]].get("error_kind") in ("WorkerLost", "MemoryError")]
    t0 = time.perf_counter()
    errors = 0
    for i, res in run_tasks(fn, todo, cfg, progress=progress):
        if isinstance(res, TaskFailure):
            t = todo[i]
            res = {"key": t[0], "vehicle_id": t[1], "path": t[2] if isinstance(t[2], str) else None,
                   "px4mix_version": __version__, "params": t[4], "error": res.message, "error_kind": res.kind}
            errors += 1
            log.warning("fleet %s: %s: %s", table, t[2] if isinstance(t[2], str) else t[1], res["error"])
        parts.add(res)
    rows = parts.merge(sort_by=("vehicle_id", "path", "key"))
    wall = time.perf_counter() - t0
    return {"table": str(fdir / f"{table}.parquet"), "tasks": len(tasks), "run": len(todo),
            "skipped_unchanged": len(tasks) - len(todo), "errors": errors, "rows": len(rows), "wall_s": wall,
            "per_s": len(todo) / wall if wall > 0 and todo else None, "backend": cfg.backend, "workers": cfg.workers}


def fleet_gap(db, *, vehicle: str | None = None, params: GapParams = GapParams(), exec_cfg: ExecConfig = ExecConfig(),
              limit: int | None = None, progress=None) -> dict:
    fdir = fleet_dir(db)
    rows = _ok_rows(fdir, vehicle, "supports_gap")
    if limit is not None:
        rows = rows[:limit]
    pj = _params_json(params)
    tasks = [(_key(r["sha256"], pj, *_mapping_parts(r)), r["vehicle_id"], r["path"], r["sha256"], pj, r.get("mapping"))
             for r in rows]
    return _run(fdir, "gap", GAP_COLUMNS, tasks, gap_one, exec_cfg, progress)


def fleet_fit(db, *, vehicle: str | None = None, params: FitParams = FitParams(), exec_cfg: ExecConfig = ExecConfig(),
              progress=None) -> dict:
    fdir = fleet_dir(db)
    rows = _ok_rows(fdir, vehicle, "supports_fit")
    by_v: dict[str, list[dict]] = {}
    for r in rows:
        by_v.setdefault(r["vehicle_id"], []).append(r)
    pj = _params_json(params)
    tasks = []
    for vid in sorted(by_v):
        vr = sorted(by_v[vid], key=lambda r: (r["start_utc"], r["path"]))[-params.max_logs:]
        shas = [r["sha256"] for r in vr]
        tasks.append((_key(vid, *shas, pj, *_mapping_parts(*vr)), vid, tuple(r["path"] for r in vr), tuple(shas), pj,
                      tuple(r.get("mapping") for r in vr)))
    if not tasks:
        raise InsufficientDataError(f"{fdir}: no scanned log supports fit")
    return _run(fdir, "fit", FIT_COLUMNS, tasks, fit_one, exec_cfg, progress)


def gap_sizes(fdir: Path) -> dict[str, float]:
    """sha256 -> gap size of the newest gap run per log (for the trends), {} without gap.parquet."""
    out = {}
    for r in read_rows(Path(fdir) / "gap.parquet"):
        if not r.get("error") and r.get("gap_size") is not None:
            out[r["sha256"]] = float(r["gap_size"])
    return out
