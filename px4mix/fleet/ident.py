"""`px4mix fleet ident`: the attitude-dynamics identification (px4mix.ident, `px4mix ident`) of every log, stored
beside the scan in FLEET_DIR/ident.parquet, and the per-log numbers a fleet trends.

Per log, ``px4mix.ident.run.identify`` on that log alone (its public function; only its JSON result is read, with
``.get``, so its internals may change). Per axis (roll, pitch, yaw) the row keeps, from the grey-box rate plant
(``axes[ax]["physical"]``) with the 95 % jackknife intervals where ident gives them:
  {ax}_effective_lag_s  delay + motor lag (what the data pins down best; ident's own words), no interval
  {ax}_delay_s          identified rate-loop delay, with {ax}_delay_lo/_hi
  {ax}_inertia_kgm2     moment of inertia (moment per unit of the log's allocation / identified gain K), _lo/_hi
  {ax}_gain_K           K (rad/s^2 per unit torque setpoint), _lo/_hi
and from the best linear black-box model (ARX by default) its -3 dB bandwidth {ax}_bandwidth_hz and held-out
free-run fit {ax}_heldout_fit_percent. A log ident cannot identify becomes an error row with the reason.
Rows carry the px4mix version and parameters; a row is recomputed only when the log's sha256 or the parameters
change (the key). Trends (px4mix.fleet.trends): ident_lag[ax], ident_inertia[ax], ident_bandwidth[ax].
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

from px4mix import __version__
from px4mix.errors import ConfigError, InsufficientDataError

AXES = ("roll", "pitch", "yaw")
PER_AXIS = ("effective_lag_s", "delay_s", "delay_lo", "delay_hi", "inertia_kgm2", "inertia_lo", "inertia_hi",
            "gain_K", "gain_K_lo", "gain_K_hi", "tau_s", "bandwidth_hz", "heldout_fit_percent")
IDENT_COLUMNS = [("best_model", "string")] + [(f"{ax}_{c}", "float64") for ax in AXES for c in PER_AXIS]


@dataclass(frozen=True)
class IdentParams:
    axes: tuple[str, ...] = AXES
    models: tuple[str, ...] = ("arx",)  # the black-box models identify fits (ARX: fast, its bandwidth is trended)
    rate_hz: float = 50.0
    intervals: bool = True
    seed: int = 0

    def __post_init__(self):
        bad = set(self.axes) - set(AXES)
        if bad or not self.axes:
            raise ConfigError(f"ident axes {sorted(bad) or '(none)'}: choose from {', '.join(AXES)}")


def _num(x):
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def _ci(phys: dict, key: str) -> tuple:
    c = ((phys.get("intervals") or {}).get(key) or {}).get("ci95") or [None, None]
    lo, hi = (_num(v) for v in (list(c) + [None, None])[:2])
    return lo, hi


def axis_columns(ax: str, res: dict) -> dict:
    """The trended numbers of one axis of an ident result (None where ident gives none)."""
    out = {f"{ax}_{c}": None for c in PER_AXIS}
    if not res or "error" in res:
        return out
    phys = res.get("physical") or {}
    if "error" not in phys:
        out[f"{ax}_effective_lag_s"] = _num(phys.get("effective_lag_s"))
        out[f"{ax}_delay_s"] = _num(phys.get("delay_s"))
        out[f"{ax}_delay_lo"], out[f"{ax}_delay_hi"] = _ci(phys, "delay_s")
        out[f"{ax}_inertia_kgm2"] = _num(phys.get("inertia_kgm2"))
        out[f"{ax}_inertia_lo"], out[f"{ax}_inertia_hi"] = _ci(phys, "inertia_kgm2")
        out[f"{ax}_gain_K"] = _num(phys.get("K"))
        out[f"{ax}_gain_K_lo"], out[f"{ax}_gain_K_hi"] = _ci(phys, "K")
        out[f"{ax}_tau_s"] = _num(phys.get("tau_s"))
    models = res.get("models") or {}
    best = res.get("best")
    lin = best if best in models and "bandwidth_hz" in models[best] else next(
        (k for k, m in models.items() if "bandwidth_hz" in m), None)
    if lin:
        out[f"{ax}_bandwidth_hz"] = _num(models[lin].get("bandwidth_hz"))
        out[f"{ax}_heldout_fit_percent"] = _num((models[lin].get("fit_percent") or {}).get("heldout_free_run"))
    return out


def ident_one(task: tuple) -> dict:
    """Task: identify one log -> an ident.parquet row."""
    from px4mix.fleet.analyses import _json
    from px4mix.fleet.mapping import read_fleet_log
    from px4mix.ident.run import IdentConfig, identify

    key, vid, path, sha, params_json, mapping = task
    p = IdentParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(params_json).items()})
    t0 = time.perf_counter()
    res = identify([read_fleet_log(path, mapping)], IdentConfig(axes=p.axes, models=p.models, rate_hz=p.rate_hz,
                                                 intervals=p.intervals, seed=p.seed))
    res = {k: v for k, v in res.items() if k != "seconds"}  # timing stays out: reruns and backends compare exactly
    for a in (res.get("axes") or {}).values():
        if isinstance(a, dict):
            a.pop("seconds", None)
    row = {"key": key, "vehicle_id": vid, "path": path, "sha256": sha, "px4mix_version": __version__,
           "params": params_json, "best_model": None, "result_json": _json(res), "error": None, "error_kind": None}
    axes = res.get("axes") or {}
    bests = {a.get("best") for a in axes.values() if isinstance(a, dict) and a.get("best")}
    row["best_model"] = ",".join(sorted(bests)) or None
    for ax in AXES:
        row.update(axis_columns(ax, axes.get(ax)))
    row["run_s"] = time.perf_counter() - t0
    return row


def fleet_ident(db, *, vehicle: str | None = None, params: IdentParams = IdentParams(), exec_cfg=None,
                limit: int | None = None, progress=None) -> dict:
    """Identify every scanned log (of ``vehicle``) that was in the air -> FLEET_DIR/ident.parquet."""
    from px4mix.fleet.analyses import _key, _mapping_parts, _ok_rows, _params_json, _run
    from px4mix.fleet.execute import ExecConfig
    from px4mix.fleet.store import fleet_dir

    fdir = fleet_dir(db)
    rows = [r for r in _ok_rows(fdir, vehicle, None) if (r.get("in_air_s") or 0) > 0]
    if not rows:
        raise InsufficientDataError(f"{fdir}: no scanned log was in the air")
    if limit is not None:
        rows = rows[:limit]
    pj = _params_json(params)
    tasks = [(_key(r["sha256"], pj, "ident", *_mapping_parts(r)), r["vehicle_id"], r["path"], r["sha256"], pj,
              r.get("mapping")) for r in rows]
    return _run(fdir, "ident", IDENT_COLUMNS, tasks, ident_one, exec_cfg or ExecConfig(), progress)


def ident_by_sha(fdir, params: IdentParams = IdentParams()) -> dict[str, dict]:
    """sha256 -> the ident row for the trends ({} without ident.parquet): the row made with ``params`` where a
    log was identified with several, else any of its rows."""
    from pathlib import Path

    from px4mix.fleet.analyses import _params_json
    from px4mix.fleet.store import read_rows

    want = _params_json(params)
    out: dict[str, dict] = {}
    for r in read_rows(Path(fdir) / "ident.parquet"):
        if not r.get("error") and (r["sha256"] not in out or r["params"] == want):
            out[r["sha256"]] = r
    return out
