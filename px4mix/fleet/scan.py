"""`px4mix fleet scan`: one row per log in FLEET_DIR/logs.parquet, incremental by sha256.

The per-log task (``scan_one``) reads the log, summarises it (``inspect_log``), and estimates the health
quantities (px4mix.fleet.health); any failure becomes that row's ``error`` and ``error_kind``. Unchanged files
(same sha256; the hash is reused when path, size and mtime are unchanged) are skipped; rows that failed for a
transient reason (worker lost, memory bound) are retried; checkpoints make an interrupted scan resume.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from px4mix import __version__
from px4mix.errors import InputFileError
from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks
from px4mix.fleet.store import PartWriter, fleet_dir, logs_schema, sha256_file

log = logging.getLogger(__name__)

LOG_SUFFIXES = (".ulg", ".bin", ".tlog", ".csv", ".log")
TRANSIENT_ERRORS = ("WorkerLost", "MemoryError", "RayTaskError")


@dataclass(frozen=True)
class ScanTask:
    path: str
    sha256: str
    size_bytes: int
    mtime_ns: int
    override: dict = field(default_factory=dict)


def collect_inputs(source: str | Path, mapping: str | Path | None = None) -> list[tuple[Path, dict]]:
    """A directory (recursively, log suffixes only; hidden entries and manifest*.csv skipped: a manifest is used
    only when it is given) or a manifest CSV: [(path, override)]. ``mapping``: the CSV column map for every log
    that does not name its own in the manifest (px4mix.fleet.mapping)."""
    from px4mix.fleet.identity import read_manifest
    from px4mix.fleet.mapping import resolve_mapping

    src = Path(source)
    if not src.exists():
        raise InputFileError(f"{src}: no such file or directory")
    m = resolve_mapping(mapping)
    default = {"mapping": m[0], "mapping_sha256": m[1]} if m else {}
    if src.is_dir():
        found = sorted(p for p in src.rglob("*") if p.is_file() and p.suffix.lower() in LOG_SUFFIXES
                       and not any(part.startswith(".") for part in p.relative_to(src).parts)
                       and not p.name.lower().startswith("manifest"))  # a manifest beside the logs is not a log
        if not found:
            raise InputFileError(f"{src}: directory holds no logs ({', '.join(LOG_SUFFIXES)})")
        return [(p.resolve(), dict(default)) for p in found]
    return [(Path(r["path"]), {**default, **{k: v for k, v in r.items() if k != "path"}}) for r in read_manifest(src)]


def _error_row(task: ScanTask, kind: str, message: str) -> dict:
    return {"path": task.path, "sha256": task.sha256, "size_bytes": task.size_bytes, "mtime_ns": task.mtime_ns,
            "vehicle_id": task.override.get("vehicle_id"), "mapping": task.override.get("mapping"),
            "mapping_sha256": task.override.get("mapping_sha256"), "error": message, "error_kind": kind,
            "px4mix_version": __version__}


def scan_one(task: ScanTask) -> dict:
    """The per-log task: a complete row, or a row with ``error`` set (never raises for a bad log)."""
    from px4mix.errors import Px4mixError
    from px4mix.fleet.health import health_quantities
    from px4mix.fleet.identity import start_time, ulog_info, vehicle_identity
    from px4mix.fleet.mapping import read_fleet_log
    from px4mix.logs.inspect import inspect_log

    t0 = time.perf_counter()
    path = Path(task.path)
    try:
        flog = read_fleet_log(path, task.override.get("mapping"))
        rep = inspect_log(flog)
    except Px4mixError as e:
        row = _error_row(task, type(e).__name__, str(e))
        row["scan_s"] = time.perf_counter() - t0
        return row
    info = ulog_info(path) if rep["format"] == "ulog" else {}
    vid, id_source = vehicle_identity(flog, info, task.override)
    start_s, start_source = start_time(flog, path, task.override)
    params = rep["params_of_interest"]
    rates = {s["name"]: s["rate_hz"] for s in rep["signals"] if s["rate_hz"] is not None}
    motor_rate = rates.get("motor_demand", rates.get("motor_output"))
    airframe = task.override.get("airframe") or (str(int(params["SYS_AUTOSTART"])) if "SYS_AUTOSTART" in params else None)
    bat = rep["battery"]
    row = {
        "path": task.path, "sha256": task.sha256, "size_bytes": task.size_bytes, "mtime_ns": task.mtime_ns,
        "vehicle_id": vid, "id_source": id_source, "airframe": airframe,
        "mapping": task.override.get("mapping"), "mapping_sha256": task.override.get("mapping_sha256"),
        "sys_uuid": str(info["sys_uuid"]) if "sys_uuid" in info else None,
        "start_utc": datetime.fromtimestamp(start_s, tz=timezone.utc), "start_source": start_source,
        "format": rep["format"], "autopilot": rep["autopilot"], "autopilot_version": rep["autopilot_version"],
        "hardware": rep["hardware"], "vehicle_type": rep["vehicle_type"], "rotor_count": rep["rotor_count"],
        "duration_s": rep["duration_s"], "armed_s": rep["armed_s"], "in_air_s": rep["in_air_s"],
        "n_takeoffs": len(rep["flights"]), "motor_rate_hz": motor_rate, "attitude_rate_hz": rates.get("attitude_q"),
        "rates_hz": rates,
        "supports_fit": rep["supports"]["fit"]["supported"], "supports_gap": rep["supports"]["gap"]["supported"],
        "supports_sim": rep["supports"]["sim"]["supported"],
        "battery_v_start": bat["v_start"], "battery_v_end": bat["v_end"], "battery_v_min": bat["v_min"],
        "battery_current_max_a": bat["current_max_a"], "warnings": list(rep["warnings"]),
        "thr_mdl_fac_param": params.get("THR_MDL_FAC"), "error": None, "error_kind": None,
        "px4mix_version": __version__,
    }
    try:
        h = health_quantities(flog)
    except Exception as e:  # noqa: BLE001 - a health estimator failing must not lose the scan row
        h = {"health_notes": [f"health estimation failed: {type(e).__name__}: {e}"]}
    for k in ("motor_eff", "motor_eff_se", "t2w", "t2w_se", "r_int_ohm", "r_int_se", "thr_mdl_fac",
              "thr_mdl_fac_se", "motor_tau_s", "motor_delay_s", "hover_s"):
        row[k] = h.get(k)
    row["health_notes"] = list(h.get("notes", h.get("health_notes", [])))
    row["scan_s"] = time.perf_counter() - t0
    return row


def _plan(inputs, known: dict[str, dict], by_path: dict[str, dict], rescan: bool) -> tuple[list[ScanTask], int, list[str]]:
    tasks, skipped, seen, dups = [], 0, set(), []
    for p, override in inputs:
        try:
            st = p.stat()
        except OSError as e:
            raise InputFileError(f"{p}: cannot read: {e.strerror}") from None
        old = by_path.get(str(p))
        if old and old.get("size_bytes") == st.st_size and old.get("mtime_ns") == st.st_mtime_ns and old.get("sha256"):
            sha = old["sha256"]
        else:
            sha = sha256_file(p)
        if sha in seen:
            dups.append(str(p))
            continue
        seen.add(sha)
        prev = known.get(sha)
        same_override = prev is not None and all(prev.get(k) == v for k, v in override.items() if k == "vehicle_id") \
            and prev.get("mapping_sha256") == override.get("mapping_sha256")  # a new or edited mapping: rescan
        if prev is not None and not rescan and same_override and prev.get("error_kind") not in TRANSIENT_ERRORS:
            skipped += 1
            continue
        tasks.append(ScanTask(str(p), sha, st.st_size, st.st_mtime_ns, override))
    return tasks, skipped, dups


def scan_fleet(source: str | Path, db: str | Path, *, exec_cfg: ExecConfig = ExecConfig(), rescan: bool = False,
               checkpoint_every: int = 50, progress=None, mapping: str | Path | None = None) -> dict:
    """Scan ``source`` (directory or manifest CSV) into ``db``/logs.parquet. Returns a summary dict. ``mapping``:
    CSV column map for the logs the manifest gives none (stored per row, so fleet gap/fit/ident use it too)."""
    t0 = time.perf_counter()
    inputs = collect_inputs(source, mapping)  # bad input is refused before the store is touched
    fdir = fleet_dir(db, create=True)
    parts = PartWriter(fdir, "logs", logs_schema(), key="sha256", every=checkpoint_every)
    if parts.pending_parts():
        log.info("fleet scan: resuming: merging %d checkpoint part(s) of an interrupted scan", len(parts.pending_parts()))
    rows = parts.merge()
    known = {r["sha256"]: r for r in rows}
    by_path = {r["path"]: r for r in rows}
    tasks, skipped, dups = _plan(inputs, known, by_path, rescan)
    for d in dups:
        log.warning("fleet scan: %s has the same content (sha256) as another log: skipped", d)
    n_err = 0
    for i, res in run_tasks(scan_one, tasks, exec_cfg, progress=progress):
        if isinstance(res, TaskFailure):
            res = _error_row(tasks[i], res.kind, res.message)
        if res.get("error"):
            n_err += 1
            log.warning("fleet scan: %s: %s", res["path"], res["error"])
        parts.add(res)
    rows = parts.merge()
    wall = time.perf_counter() - t0
    return {"db": str(fdir), "inputs": len(inputs), "scanned": len(tasks), "skipped_unchanged": skipped,
            "duplicates": len(dups), "errors": n_err, "rows": len(rows), "wall_s": wall,
            "logs_per_s": len(tasks) / wall if wall > 0 else None, "backend": exec_cfg.backend,
            "workers": exec_cfg.workers}
