"""Write a FlightLog as a canonical CSV or Parquet table.

Canonical column schema (CSV and Parquet alike)
  t_s,<signal>.<column>,<signal>.<column>,...
  - ``t_s``: float64 seconds from log start (see the reader's time rule), strictly increasing.
  - ``<signal>`` is a px4mix.flightlog.SignalName value (``attitude_q``, ``motor_output``, ...), ``<column>``
    the signal's column (SIGNAL_SPECS: ``w,x,y,z``; ``north,east,down``; ``x,y,z``; per-motor ``m0,m1,...``).
  - Units are SI as SIGNAL_SPECS says (m, m/s, rad, rad/s, V, A, rpm; normalised commands in [0, 1]);
    state signals (armed, landed, in_air) are 0/1.
  - Empty (CSV) or null (Parquet) means "no sample of that signal at this time".
  - Signals appear in the FlightLog's order; CSV floats are written with repr precision, so a value read
    back is bit-identical.
  Without ``rate_hz`` the rows are the union of every signal's own sample times and each value sits on the
  row of its own sample (lossless). With ``rate_hz`` every signal is resampled by FlightLog.resample onto a
  uniform grid over the whole log (method 'linear', states 'previous', quaternions nlerp) with no
  interpolation across a gap longer than max(``max_gap_s``, 3 of that signal's sample periods): those cells,
  and cells outside a signal's own span, stay empty.
  Parquet files also carry a ``px4mix`` schema-metadata entry (JSON: source file, format, units per column).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.flightlog import FlightLog
from px4mix.io import atomic_output_file

FORMATS = ("csv", "parquet")
GAP_PERIODS = 3.0  # a signal's gap limit is at least this many of its own median sample periods


@dataclass(frozen=True)
class ConvertResult:
    path: Path
    rows: int
    columns: int
    gaps: int  # resampling gaps left empty (0 without rate_hz)


def log_to_frame(log: FlightLog, rate_hz: float | None = None, max_gap_s: float = 0.25) -> tuple[pd.DataFrame, int]:
    """The canonical table (see module docstring) and the number of resampling gaps."""
    sigs = [s for s in log.signals.values() if len(s)]
    if not sigs:
        raise InsufficientDataError(f"{log.meta.path}: no signal has samples: nothing to convert")
    if rate_hz is not None:
        if not (rate_hz > 0) or not np.isfinite(rate_hz):
            raise ConfigError(f"--rate must be a positive number of Hz, got {rate_hz}")
        t0, t1 = min(float(s.t_s[0]) for s in sigs), max(float(s.t_s[-1]) for s in sigs)
        grid = t0 + np.arange(int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1) / rate_hz
        cols, gaps = {"t_s": grid}, 0
        for s in sigs:
            limit = max(max_gap_s, GAP_PERIODS * (1.0 / s.rate_hz if s.rate_hz > 0 else 0.0))
            res = log.resample([s.name], t_s=grid, max_gap_s=limit)
            gaps += len(res.gaps)
            for j, c in enumerate(s.columns):
                cols[f"{s.name.value}.{c}"] = res.data[s.name][:, j]
        return pd.DataFrame(cols), gaps
    t_all = np.unique(np.concatenate([s.t_s for s in sigs]))
    cols = {"t_s": t_all}
    for s in sigs:
        t, v = s.t_s, s.values
        if t.size > 1 and np.any(np.diff(t) == 0):  # duplicate sample times: keep the last value of each
            last = np.r_[np.diff(t) != 0, True]
            t, v = t[last], v[last]
        rows = np.searchsorted(t_all, t)
        block = np.full((t_all.size, v.shape[1]), np.nan)
        block[rows] = v
        for j, c in enumerate(s.columns):
            cols[f"{s.name.value}.{c}"] = block[:, j]
    return pd.DataFrame(cols), 0


def convert_log(log: FlightLog, out_path: str | Path, to: str = "csv", rate_hz: float | None = None,
                max_gap_s: float = 0.25) -> ConvertResult:
    """Write ``log`` to ``out_path`` atomically as canonical CSV or Parquet (see module docstring)."""
    if to not in FORMATS:
        raise ConfigError(f"unknown output format '{to}' (one of {', '.join(FORMATS)})")
    out_path = Path(out_path)
    if out_path.resolve() == Path(log.meta.path).resolve():
        raise ConfigError(f"{out_path}: refusing to overwrite the input log")
    frame, gaps = log_to_frame(log, rate_hz, max_gap_s)
    try:
        if to == "csv":
            with atomic_output_file(out_path, "w") as (f, _):
                frame.to_csv(f, index=False, float_format=None, na_rep="", lineterminator="\n")
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(frame, preserve_index=False)
            units = {f"{s.name.value}.{c}": s.units for s in log.signals.values() for c in s.columns}
            info = {"source": Path(log.meta.path).name, "format": log.meta.source_format,
                    "rate_hz": rate_hz, "units": {"t_s": "s", **units}}
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"px4mix": json.dumps(info).encode()})
            with atomic_output_file(out_path, "wb") as (f, _):
                pq.write_table(table, f)
    except OSError as e:
        raise ConfigError(f"{out_path}: cannot write the output: {e.strerror or e}") from None
    return ConvertResult(out_path, len(frame), frame.shape[1], gaps)
