"""The fleet store: FLEET_DIR/logs.parquet (one row per log) and the analysis tables beside it (gap.parquet,
fit.parquet, ...), each written atomically with an explicit Arrow schema, so pandas and DuckDB read typed
columns even where every value is null.

A running scan appends checkpoint parts to FLEET_DIR/.parts/<table>/part-NNNNNN.parquet; the next run (or the
end of this one) merges them into the table, so an interrupted scan resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

from px4mix.errors import ConfigError, LogFormatError
from px4mix.io import atomic_output_file

log = logging.getLogger(__name__)

HASH_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(HASH_CHUNK)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def _pa():
    import pyarrow as pa

    return pa


def logs_schema():
    pa = _pa()
    f64, i64, s, b = pa.float64(), pa.int64(), pa.string(), pa.bool_()
    return pa.schema([
        ("path", s), ("sha256", s), ("size_bytes", i64), ("mtime_ns", i64),
        ("vehicle_id", s), ("id_source", s), ("airframe", s), ("sys_uuid", s), ("mapping", s), ("mapping_sha256", s),
        ("start_utc", pa.timestamp("us", tz="UTC")), ("start_source", s),
        ("format", s), ("autopilot", s), ("autopilot_version", s), ("hardware", s), ("vehicle_type", s),
        ("rotor_count", i64), ("duration_s", f64), ("armed_s", f64), ("in_air_s", f64), ("n_takeoffs", i64),
        ("motor_rate_hz", f64), ("attitude_rate_hz", f64), ("rates_hz", pa.map_(s, f64)),
        ("supports_fit", b), ("supports_gap", b), ("supports_sim", b),
        ("battery_v_start", f64), ("battery_v_end", f64), ("battery_v_min", f64), ("battery_current_max_a", f64),
        ("warnings", pa.list_(s)),
        ("motor_eff", pa.list_(f64)), ("motor_eff_se", pa.list_(f64)), ("t2w", f64), ("t2w_se", f64),
        ("r_int_ohm", f64), ("r_int_se", f64), ("thr_mdl_fac", f64), ("thr_mdl_fac_se", f64),
        ("thr_mdl_fac_param", f64), ("motor_tau_s", f64), ("motor_delay_s", f64), ("hover_s", f64), ("health_notes", pa.list_(s)),
        ("error", s), ("error_kind", s), ("px4mix_version", s), ("scan_s", f64),
    ])


def analysis_schema(extra: list[tuple[str, str]]):
    """Schema of a per-log or per-vehicle analysis table: identity, provenance, error, the analysis's own
    scalar columns (name, 'float64' | 'string' | 'int64' | 'bool') and the full result as JSON."""
    pa = _pa()
    types = {"float64": pa.float64(), "string": pa.string(), "int64": pa.int64(), "bool": pa.bool_()}
    base = [("key", pa.string()), ("vehicle_id", pa.string()), ("path", pa.string()), ("sha256", pa.string()),
            ("px4mix_version", pa.string()), ("params", pa.string())]
    tail = [("result_json", pa.string()), ("error", pa.string()), ("error_kind", pa.string()), ("run_s", pa.float64())]
    return pa.schema(base + [(n, types[t]) for n, t in extra] + tail)


def write_table(path: Path, rows: list[dict], schema) -> None:
    import pyarrow.parquet as pq

    pa = _pa()
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    table = pa.table(cols, schema=schema)
    with atomic_output_file(path, "wb") as (f, _tmp):
        pq.write_table(table, f, compression="zstd")


def read_rows(path: Path) -> list[dict]:
    """Rows of a store table as dicts ([] if the table does not exist yet)."""
    import pyarrow.parquet as pq

    if not path.exists():
        return []
    try:
        table = pq.read_table(path)
    except Exception as e:  # noqa: BLE001 - any Arrow error means the store file is damaged
        raise LogFormatError(f"{path}: unreadable fleet table ({type(e).__name__}: {e}); delete it to rescan") from None
    rows = table.to_pylist()
    for r in rows:  # map columns come back as lists of pairs
        for k, v in r.items():
            if isinstance(v, list) and v and isinstance(v[0], tuple):
                r[k] = dict(v)
    return rows


class PartWriter:
    """Checkpoints of a running task set: every ``every`` rows a part file; ``merge`` folds the parts into the
    table (rows of later parts replace earlier rows with the same key)."""

    def __init__(self, fleet_dir: Path, table: str, schema, key: str, every: int = 100):
        self.dir = fleet_dir / ".parts" / table
        self.table_path = fleet_dir / f"{table}.parquet"
        self.schema, self.key, self.every = schema, key, every
        self.buf: list[dict] = []
        self.dir.mkdir(parents=True, exist_ok=True)
        existing = sorted(self.dir.glob("part-*.parquet"))
        self.n = int(existing[-1].stem.split("-")[1]) + 1 if existing else 0

    def add(self, row: dict) -> None:
        self.buf.append(row)
        if len(self.buf) >= self.every:
            self.flush()

    def flush(self) -> None:
        if self.buf:
            write_table(self.dir / f"part-{self.n:06d}.parquet", self.buf, self.schema)
            self.n += 1
            self.buf = []

    def pending_parts(self) -> list[Path]:
        return sorted(self.dir.glob("part-*.parquet"))

    def merge(self, sort_by: tuple[str, ...] = ("vehicle_id", "start_utc", "path")) -> list[dict]:
        """Table rows + parts -> the table (sorted, one row per key); parts removed. Returns the rows."""
        self.flush()
        merged = {r[self.key]: r for r in read_rows(self.table_path)}
        parts = self.pending_parts()
        for p in parts:
            for r in read_rows(p):
                merged[r[self.key]] = r
        rows = sorted(merged.values(), key=lambda r: tuple(_sortable(r.get(k)) for k in sort_by))
        if parts or not self.table_path.exists():
            write_table(self.table_path, rows, self.schema)
        for p in parts:
            p.unlink()
        return rows


def _sortable(v):
    return (v is None, "" if v is None else (v.isoformat() if hasattr(v, "isoformat") else v))


def fleet_dir(path: str | Path, create: bool = False) -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"--db {p}: exists and is not a directory")
    if create:
        p.mkdir(parents=True, exist_ok=True)
    elif not (p / "logs.parquet").exists():
        from px4mix.errors import InputFileError

        raise InputFileError(f"{p}: no logs.parquet (run `px4mix fleet scan ... --db {p}` first)")
    return p
