"""CSV and other text logs -> FlightLog: px4mix's canonical CSV, or any table through a TOML mapping file.

Canonical CSV (what ``px4mix convert --to csv`` writes; px4mix.logs.convert documents it):
  header ``t_s,<signal>.<column>,...`` with ``<signal>`` a SignalName value and ``<column>`` its SIGNAL_SPECS
  column (per-motor signals ``m0, m1, ...``); SI units; an empty cell means "no sample of that signal here".
  A row is a sample of a signal when any of that signal's cells is non-empty. Values read back bit-identical.

Mapping file (TOML) for foreign CSV/text logs; ``mapping=`` takes a path or a bundled name (``"acsl"``):
  [format]
  delimiter = ","              # any string; "whitespace" for runs of spaces/tabs
  comment = "#"                # optional: lines starting with it are skipped
  line_prefix = '^(\\[[^]]*\\] ){5}'   # optional regex removed from every line first (e.g. logger prefixes)
  header_row = 0               # index of the header among the remaining lines; or instead:
  columns = ["t", "x", ...]    # explicit names when the file has no header
  skip_rows = 0                # lines to drop before the header/data
  detect = '...'               # optional regex on the first line: lets a canonical read suggest this mapping
  [time]
  column = "time"              # required; its values * scale are seconds
  scale = 1.0                  # e.g. 1e-6 for microseconds
  zero = "first"               # "first": t_s from the first row; "none": keep the values
  sort = false                 # true: sort rows by time with a warning; false: a decreasing time is an error
  start_utc_column = "..."     # optional: Unix time of the log start, * start_utc_scale seconds
  [signals.<signal>]           # one table per canonical signal (SignalName value)
  columns = ["a", "b", "c"]    # source columns, in the signal's column order (per-motor: one per motor);
                               # "acc[0]" is element 0 of a list-valued cell "[x, y, z]" in column "acc", and
                               # one list-valued column may stand for a whole signal: columns = ["acc"]
  scale = 1.0                  # number or one per column; value = raw * scale + offset
  offset = 0.0                 # number or one per column
  units = "deg"                # optional source units, converted to the canonical ones (deg, deg/s, mm, cm, mV, mA, cA)
  frame = "ned"                # "ned"/"frd" (as is), "enu_to_ned", "flu_to_frd", "nwu_to_ned";
                               # quaternions: "ned_frd" (as is), "enu_flu_to_ned_frd"
  order = "wxyz"               # quaternions only: "wxyz" or "xyzw"
  above = 0.0                  # state signals (armed, landed, in_air) only: 1 where value > above, else 0
  [extra]
  columns = ["..."]            # copied to meta.extra["csv"] (with "t_s") for later stages
  [meta]
  source = "..."; autopilot = "..."; vehicle_type = "..."; rotor_count = 8; assumptions = ["..."]

Bad data: a missing time column or mapped column, a non-numeric cell, or an empty/NaN time is an error naming
the file, column and line. NaN in a mapped data column drops those samples of that signal (counted in
meta.warnings). Time must be non-decreasing unless ``sort = true``: a step back usually means two logs or a
clock reset, and silently sorting would interleave them.
"""

from __future__ import annotations

import io
import math
import re
from array import array
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.flightlog import SIGNAL_SPECS, FlightLog, LogMetadata, Signal, SignalName
from px4mix.frames import R_frd2ned_from_quat, enu_to_ned, flu_to_frd, quat_from_R_frd2ned
from px4mix.logs import check_input_file
from px4mix.logs.common import attach_segments, shown

# pandas >= 3 parses floats round-trip exactly by default and deprecates the option
_ROUND_TRIP = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
MAPPINGS_DIR = Path(__file__).resolve().parents[2] / "data" / "mappings"
UNIT_SCALE = {  # (source units, canonical units) -> factor
    ("deg", "rad"): np.pi / 180, ("deg/s", "rad/s"): np.pi / 180, ("mm", "m"): 1e-3, ("cm", "m"): 1e-2,
    ("mV", "V"): 1e-3, ("mA", "A"): 1e-3, ("cA", "A"): 1e-2,
}
_VECTOR_FRAMES = {"ned": None, "frd": None, "enu_to_ned": enu_to_ned, "flu_to_frd": flu_to_frd,
                  "nwu_to_ned": lambda v: np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)}
_P_ENU2NED = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
_P_FRD2FLU = np.diag([1.0, -1, -1])


def read_csv_log(path: str | Path, *, mapping: str | Path | dict | None = None) -> FlightLog:
    """Read a canonical px4mix CSV (``mapping=None``) or a foreign text log described by a mapping file."""
    path = check_input_file(path)
    if mapping is None:
        return _read_canonical(path)
    spec, where = load_mapping(mapping)
    return _read_mapped(path, spec, where)


def load_mapping(mapping: str | Path | dict) -> tuple[dict, str]:
    """The mapping as a dict and a name for messages; ``mapping`` is a dict, a TOML path or a bundled name."""
    if isinstance(mapping, dict):
        return mapping, "mapping"
    p = Path(mapping)
    if not p.exists() and (MAPPINGS_DIR / f"{mapping}.toml").exists():
        p = MAPPINGS_DIR / f"{mapping}.toml"
    if not p.is_file():
        bundled = ", ".join(sorted(q.stem for q in MAPPINGS_DIR.glob("*.toml"))) or "none"
        raise InputFileError(f"{mapping}: no such mapping file (bundled mappings: {bundled})")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8")), str(p)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: not a valid TOML mapping: {e}") from None


def _read_canonical(path: Path) -> FlightLog:
    try:
        frame = pd.read_csv(path, skipinitialspace=True, **_ROUND_TRIP)
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise LogFormatError(f"{path}: not a readable CSV: {str(e).splitlines()[0]}") from None
    except pd.errors.EmptyDataError:
        raise LogFormatError(f"{path}: no CSV header") from None
    if frame.columns.size == 0 or frame.columns[0] != "t_s":
        first = str(frame.columns[0]) if frame.columns.size else ""
        raise LogFormatError(f"{path}: not a canonical px4mix CSV (first column must be 't_s', found "
                             f"'{shown(first, 40)}'); {_mapping_hint(path)}")
    meta = LogMetadata(path=str(path), source_format="csv")
    t = _time(path, frame, "t_s", 1.0, meta, sort=False)
    groups: dict[str, list[str]] = {}
    for col in frame.columns[1:]:
        sig, _, sub = col.partition(".")
        groups.setdefault(sig, []).append(sub)
    flog = FlightLog({}, meta)
    for sig, subs in groups.items():
        try:
            name = SignalName(sig)
        except ValueError:
            meta.warnings.append(f"column(s) {shown(', '.join(f'{sig}.{s}' for s in subs), 200)}: not a canonical "
                                 "signal, ignored")
            continue
        want = SIGNAL_SPECS[name].columns
        if want is None:
            want = tuple(f"m{i}" for i in range(len(subs)))
        if tuple(subs) != tuple(want):
            raise LogFormatError(f"{path}: signal '{sig}' needs columns {', '.join(f'{sig}.{c}' for c in want)} "
                                 f"in that order, found {shown(', '.join(f'{sig}.{c}' for c in subs), 200)}")
        cols = [f"{sig}.{c}" for c in subs]
        values = _numeric(path, frame, cols)
        rows = np.isfinite(values).any(axis=1)
        if rows.any():
            flog.add(Signal.make(name, t[rows], values[rows], f"csv {sig}.*"))
    if not flog.signals:
        raise LogFormatError(f"{path}: no canonical signal columns (t_s,<signal>.<column>,...)")
    return attach_segments(flog)


def _mapping_hint(path: Path) -> str:
    """Name a bundled mapping whose ``[format] detect`` regex matches the file's first line, if any."""
    with path.open(encoding="utf-8", errors="replace") as f:
        first = f.readline()
    for p in sorted(MAPPINGS_DIR.glob("*.toml")):
        try:
            rx = tomllib.loads(p.read_text(encoding="utf-8")).get("format", {}).get("detect")
        except tomllib.TOMLDecodeError:
            continue
        if rx and re.search(rx, first):
            return f"it looks like an '{p.stem}' log: read it with mapping='{p.stem}' (CLI: --mapping {p.stem})"
    return "pass a mapping file for other CSV/text logs"


_ELEMENT = re.compile(r"(.+)\[(\d+)\]")


def _has_column(frame: pd.DataFrame, c: str) -> bool:
    m = _ELEMENT.fullmatch(c)
    return c in frame.columns or (m is not None and m[1] in frame.columns)


def _list_elements(path: Path, frame: pd.DataFrame, c: str, lines: np.ndarray) -> pd.DataFrame:
    """Elements of a list-valued column ("[x, y, z]", "(x y z)"; an empty cell is a row of NaN), as strings."""
    text = frame[c].astype("string").str.strip().str.strip("[]()").str.strip()
    parts = text.str.split(r"[,;\s]+", expand=True, regex=True)
    if parts.shape[1]:
        n = parts.notna().sum(axis=1).to_numpy()
        filled = n[text.fillna("").to_numpy(dtype=str) != ""]
        if filled.size and filled.min() != filled.max():
            bad = np.flatnonzero((n != filled.max()) & (text.fillna("").to_numpy(dtype=str) != ""))[0]
            raise LogFormatError(f"{path}: column '{c}' line {lines[bad]}: list of {n[bad]} elements, other rows "
                                 f"have {filled.max()}")
    return parts


def _numeric(path: Path, frame: pd.DataFrame, cols: list[str], lines: np.ndarray | None = None) -> np.ndarray:
    """Float matrix of ``cols``; a non-numeric cell is an error naming its column and file line (``lines``).
    ``name[i]`` is element i of the list-valued cells of column ``name``."""
    lines = np.arange(len(frame)) + 2 if lines is None else lines
    out = np.empty((len(frame), len(cols)))
    lists: dict[str, pd.DataFrame] = {}
    for j, c in enumerate(cols):
        m = _ELEMENT.fullmatch(c)
        if c not in frame.columns and m is not None and m[1] in frame.columns:
            if m[1] not in lists:
                lists[m[1]] = _list_elements(path, frame, m[1], lines)
            k = int(m[2])
            if k >= lists[m[1]].shape[1]:
                raise LogFormatError(f"{path}: column '{m[1]}' holds lists of {lists[m[1]].shape[1]} elements, "
                                     f"the mapping reads element {k}")
            col = lists[m[1]][k]
        else:
            col = frame[c]
        if col.dtype.kind not in "fiub":
            try:
                num = pd.to_numeric(col, errors="coerce")
            except OverflowError:  # pandas keeps integers beyond 64 bits as Python ints: some beyond float range
                bad = next(i for i, v in enumerate(col.tolist()) if not _float_range(v))
                raise LogFormatError(f"{path}: column '{shown(c)}' line {lines[bad]}: '{shown(col.iloc[bad])}' is "
                                     "beyond the float range") from None
            bad = np.flatnonzero(num.isna().to_numpy() & col.notna().to_numpy() & (col.astype(str).str.strip() != ""))
            if bad.size:
                raise LogFormatError(f"{path}: column '{shown(c)}' line {lines[bad[0]]}: '{shown(col.iloc[bad[0]])}' "
                                     "is not a number")
            col = num
        out[:, j] = col.to_numpy(dtype=np.float64)
    return out


def _time(path: Path, frame: pd.DataFrame, col: str, scale: float, meta: LogMetadata, *, sort: bool,
          lines: np.ndarray | None = None) -> np.ndarray:
    lines = np.arange(len(frame)) + 2 if lines is None else lines
    if col not in frame.columns:
        raise LogFormatError(f"{path}: no time column '{shown(col)}' (columns: "
                             f"{shown(', '.join(map(str, frame.columns[:8])), 200)}{', ...' if frame.columns.size > 8 else ''})")
    t = _numeric(path, frame, [col], lines)[:, 0] * scale
    if t.size == 0:
        raise LogFormatError(f"{path}: no data rows")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise LogFormatError(f"{path}: column '{shown(col)}' line {lines[bad[0]]}: time is empty or not finite "
                             f"({bad.size} such rows)")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        msg = (f"column '{shown(col)}' line {lines[back[0] + 1]}: time goes backwards "
               f"({t[back[0]]:.6g} -> {t[back[0] + 1]:.6g} s; {back.size} such steps)")
        if not sort:
            raise LogFormatError(f"{path}: {msg}; set [time] sort = true in the mapping to sort instead")
        meta.warnings.append(msg + "; rows sorted by time")
    return t


def _per_column(value, n: int, what: str, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        return np.full(n, arr[0])
    if arr.size != n:
        raise ConfigError(f"{where}: {what} has {arr.size} entries for {n} columns")
    return arr


def _float_range(v) -> bool:
    """False for an int too large for a float (float() raises OverflowError on it)."""
    try:
        float(v)
    except OverflowError:
        return False
    except (TypeError, ValueError):
        pass
    return True


def _is_num(v) -> bool:
    """A finite int or float (TOML integers can exceed what a float holds: not a number here)."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and _float_range(v) and math.isfinite(v)


def _is_str_list(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


_MAPPING_SCHEMA = {  # table -> key -> (check, what it must be)
    "format": {"delimiter": (lambda v: isinstance(v, str) and v != "", "a non-empty string"),
               "comment": (lambda v: isinstance(v, str) and v != "", "a non-empty string"),
               "line_prefix": (lambda v: isinstance(v, str), "a regular expression"),
               "header_row": (lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 10**6, "an integer >= 0"),
               "columns": (lambda v: _is_str_list(v) and v, "a list of column names"),
               "skip_rows": (lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 10**9, "an integer >= 0"),
               "detect": (lambda v: isinstance(v, str), "a regular expression")},
    "time": {"column": (lambda v: isinstance(v, str), "a column name"),
             "scale": (lambda v: _is_num(v) and v != 0, "a finite non-zero number"),
             "zero": (lambda v: v in ("first", "none"), "'first' or 'none'"),
             "sort": (lambda v: isinstance(v, bool), "true or false"),
             "start_utc_column": (lambda v: isinstance(v, str), "a column name"),
             "start_utc_scale": (lambda v: _is_num(v), "a finite number")},
    "extra": {"columns": (_is_str_list, "a list of column names")},
    "meta": {"source": (lambda v: isinstance(v, str), "a string"),
             "autopilot": (lambda v: isinstance(v, str), "a string"),
             "vehicle_type": (lambda v: isinstance(v, str), "a string"),
             "rotor_count": (lambda v: isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 64, "an integer in 1..64"),
             "assumptions": (_is_str_list, "a list of strings")},
}
_SIGNAL_SCHEMA = {"columns": (_is_str_list, "a list of column names"),
                  "scale": (lambda v: _is_num(v) or (isinstance(v, list) and all(_is_num(x) for x in v)),
                            "a finite number or one per column"),
                  "offset": (lambda v: _is_num(v) or (isinstance(v, list) and all(_is_num(x) for x in v)),
                             "a finite number or one per column"),
                  "units": (lambda v: isinstance(v, str), "a unit name"),
                  "frame": (lambda v: isinstance(v, str), "a frame name"),
                  "order": (lambda v: v in ("wxyz", "xyzw"), "'wxyz' or 'xyzw'"),
                  "above": (_is_num, "a finite number")}


def check_mapping(spec: dict, where: str) -> None:
    """The mapping's shape and value types (see the module docstring), checked once where it enters, so a bad
    mapping is one ConfigError naming the table and key rather than a failure deep in the reader."""
    if not isinstance(spec, dict):
        raise ConfigError(f"{where}: a mapping must be a TOML document of tables")
    unknown = set(spec) - set(_MAPPING_SCHEMA) - {"signals"}
    if unknown:
        raise ConfigError(f"{where}: unknown tables {sorted(unknown)} (format, time, signals, extra, meta)")
    tables = [(name, spec[name], _MAPPING_SCHEMA[name]) for name in _MAPPING_SCHEMA if name in spec]
    signals = spec.get("signals", {})
    if not isinstance(signals, dict):
        raise ConfigError(f"{where}: [signals] must hold one [signals.<name>] table per signal")
    tables += [(f"signals.{k}", v, _SIGNAL_SCHEMA) for k, v in signals.items()]
    for name, table, schema in tables:
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{name}] must be a table")
        for key, value in table.items():
            if key not in schema:
                continue  # unknown keys inside a table are ignored, as before (forward compatible)
            ok, what = schema[key]
            if not ok(value):
                raise ConfigError(f"{where}: [{shown(name)}] {shown(key)} must be {what}, got {value!r:.40}")
    for key in ("line_prefix", "detect"):
        if key in spec.get("format", {}):
            try:
                re.compile(spec["format"][key])
            except re.error as e:
                raise ConfigError(f"{where}: [format] {key} is not a regular expression: {e}") from None


def _read_mapped(path: Path, spec: dict, where: str) -> FlightLog:
    check_mapping(spec, where)
    fmt, tspec = spec.get("format", {}), spec.get("time")
    if not isinstance(tspec, dict) or "column" not in tspec:
        raise ConfigError(f"{where}: [time] column = \"...\" is required")
    frame, lines = _load_table(path, fmt, where)
    info = spec.get("meta", {})
    meta = LogMetadata(path=str(path), source_format="csv")
    meta.autopilot = info.get("autopilot", meta.autopilot)
    meta.vehicle_type = info.get("vehicle_type", meta.vehicle_type)
    meta.rotor_count = info.get("rotor_count")
    meta.assumptions += [f"csv mapping {Path(where).name}"] + list(info.get("assumptions", []))
    if "source" in info:
        meta.extra["source"] = info["source"]
    t = _time(path, frame, tspec["column"], float(tspec.get("scale", 1.0)), meta,
              sort=bool(tspec.get("sort", False)), lines=lines)
    order = np.argsort(t, kind="stable")
    frame, t, lines = frame.iloc[order].reset_index(drop=True), t[order], lines[order]
    if "start_utc_column" in tspec:
        col = tspec["start_utc_column"]
        if col not in frame.columns:
            raise ConfigError(f"{where}: [time] start_utc_column '{shown(col)}' is not a column of {path}")
        meta.start_time_utc_s = float(_numeric(path, frame, [col], lines)[0, 0]) * float(tspec.get("start_utc_scale", 1.0))
    zero = tspec.get("zero", "first")
    if zero not in ("first", "none"):
        raise ConfigError(f"{where}: [time] zero must be 'first' or 'none', got '{zero}'")
    if zero == "first":
        meta.extra["csv_time_origin_s"] = float(t[0])
        t = t - t[0]
    flog = FlightLog({}, meta)
    for sig, sspec in spec.get("signals", {}).items():
        flog.add(_mapped_signal(path, frame, t, sig, sspec, where, meta, lines))
    extra = spec.get("extra", {}).get("columns", [])
    if extra:
        missing = [c for c in extra if c not in frame.columns]
        if missing:
            raise ConfigError(f"{where}: [extra] column '{shown(missing[0])}' is not a column of {path}")
        meta.extra["csv"] = {"t_s": t, **{c: _numeric(path, frame, [c], lines)[:, 0] for c in extra}}
    if not flog.signals:
        raise ConfigError(f"{where}: maps no signals ([signals.<name>] tables)")
    return attach_segments(flog)


class _FilteredText(io.TextIOBase):
    """The data lines of a text log as a stream for pandas: comments, blank lines and prefixes removed on the fly
    (so a large log is never held twice), each line's number in the file recorded."""

    def __init__(self, lines) -> None:
        self._lines = lines
        self._buf = ""
        self.line_numbers = array("q")

    def readable(self) -> bool:
        return True

    def read(self, size: int = -1) -> str:
        parts, n = [self._buf], len(self._buf)
        for lineno, text in self._lines:
            self.line_numbers.append(lineno)
            parts.append(text + "\n")
            n += len(text) + 1
            if 0 <= size <= n:
                break
        out = "".join(parts)
        if size < 0 or len(out) <= size:
            self._buf = ""
            return out
        self._buf = out[size:]
        return out[:size]


def _filtered_lines(f, fmt: dict):
    skip, comment = int(fmt.get("skip_rows", 0)), fmt.get("comment")
    rx = re.compile(fmt["line_prefix"]) if "line_prefix" in fmt else None
    for lineno, line in enumerate(f, start=1):
        if lineno <= skip or (comment and line.lstrip().startswith(comment)):
            continue
        line = line.rstrip("\r\n")
        if rx is not None:
            line = rx.sub("", line, count=1)
        if line.strip():
            yield lineno, line


def _load_table(path: Path, fmt: dict, where: str) -> tuple[pd.DataFrame, np.ndarray]:
    """Parse the text into a DataFrame; also returns each row's line number in the file."""
    delim = fmt.get("delimiter", ",")
    try:
        with path.open(encoding="utf-8", errors="strict", newline="") as f:
            lines = _filtered_lines(f, fmt)
            if "columns" in fmt:
                names = list(fmt["columns"])
            else:
                h = int(fmt.get("header_row", 0))
                header = None
                for k, (_, text) in enumerate(lines):
                    if k == h:
                        header = text
                        break
                if header is None:
                    raise LogFormatError(f"{path}: no header row {h} (too few non-empty lines)")
                names = [p.strip() for p in (header.split() if delim == "whitespace" else header.split(delim))]
            stream = _FilteredText(lines)
            keep = [i for i, n in enumerate(names) if n]  # a trailing delimiter leaves an unnamed empty column
            sep = r"\s+" if delim == "whitespace" else re.escape(delim) if len(delim) > 1 else delim
            try:
                frame = pd.read_csv(stream, sep=sep, header=None, engine="python" if len(delim) > 1 and
                                    delim != "whitespace" else "c", skipinitialspace=True, usecols=keep,
                                    names=[n or f"_unnamed{i}" for i, n in enumerate(names)], **_ROUND_TRIP)
            except pd.errors.EmptyDataError:
                raise LogFormatError(f"{path}: no data rows after the header") from None
            except (pd.errors.ParserError, ValueError) as e:
                raise LogFormatError(f"{path}: rows do not match the {len(names)} header columns: "
                                     f"{str(e).splitlines()[0]}") from None
    except UnicodeDecodeError as e:
        raise LogFormatError(f"{path}: not a text file (byte {e.start} of a read block is not UTF-8)") from None
    if frame.empty:
        raise LogFormatError(f"{path}: no data rows after the header")
    return frame, np.frombuffer(stream.line_numbers, dtype=np.int64)[: len(frame)].copy()


def _mapped_signal(path, frame, t, sig, sspec, where, meta, lines) -> Signal:
    try:
        name = SignalName(sig)
    except ValueError:
        raise ConfigError(f"{where}: [signals.{shown(sig)}] is not a canonical signal "
                          f"({', '.join(s.value for s in SignalName)})") from None
    cols = list(sspec.get("columns", []))
    canon = SIGNAL_SPECS[name]
    if len(cols) == 1 and cols[0] in frame.columns and frame[cols[0]].dtype.kind not in "fiub" \
            and (canon.columns is None or len(canon.columns) > 1):  # one list-valued column for the whole signal
        width = _list_elements(path, frame, cols[0], lines).shape[1]
        cols = [f"{cols[0]}[{i}]" for i in range(width)]
    if not cols or (canon.columns is not None and len(cols) != len(canon.columns)):
        raise ConfigError(f"{where}: [signals.{sig}] columns needs {len(canon.columns) if canon.columns else '>= 1'} "
                          f"source columns, got {len(cols)}")
    for c in cols:
        if not _has_column(frame, c):
            raise ConfigError(f"{where}: [signals.{shown(sig)}] column '{shown(c)}' is not a column of {path.name}")
    v = _numeric(path, frame, cols, lines)
    src_units = sspec.get("units")
    if src_units is not None and src_units != canon.units:
        if (src_units, canon.units) not in UNIT_SCALE:
            raise ConfigError(f"{where}: [signals.{sig}] units '{src_units}' cannot be converted to '{canon.units}'")
        v = v * UNIT_SCALE[(src_units, canon.units)]
    v = v * _per_column(sspec.get("scale", 1.0), len(cols), "scale", where) \
        + _per_column(sspec.get("offset", 0.0), len(cols), "offset", where)
    frame_name = sspec.get("frame")
    if canon.kind == "quaternion":
        if sspec.get("order", "wxyz") == "xyzw":
            v = v[:, [3, 0, 1, 2]]
        if frame_name == "enu_flu_to_ned_frd":
            R = _P_ENU2NED @ R_frd2ned_from_quat(v) @ _P_FRD2FLU
            v = quat_from_R_frd2ned(R)
        elif frame_name not in (None, "ned_frd"):
            raise ConfigError(f"{where}: [signals.{sig}] quaternion frame '{frame_name}' not one of ned_frd, enu_flu_to_ned_frd")
    elif frame_name is not None:
        if frame_name not in _VECTOR_FRAMES or v.shape[1] != 3:
            raise ConfigError(f"{where}: [signals.{sig}] frame '{frame_name}' not one of {', '.join(_VECTOR_FRAMES)} "
                              "(3-column signals only)")
        if _VECTOR_FRAMES[frame_name] is not None:
            v = _VECTOR_FRAMES[frame_name](v)
    if "above" in sspec:
        if canon.kind != "state":
            raise ConfigError(f"{where}: [signals.{sig}] 'above' is only for state signals (armed, landed, in_air)")
        v = np.where(np.isfinite(v), (v > float(sspec["above"])).astype(float), np.nan)
    ok = np.isfinite(v).all(axis=1)
    if not ok.all():
        meta.warnings.append(f"{sig}: {int((~ok).sum())} rows with empty/NaN cells dropped")
    if not ok.any():
        raise LogFormatError(f"{path}: signal '{sig}' has no complete row in columns {', '.join(cols)}")
    return Signal.make(name, t[ok], v[ok], f"csv {', '.join(cols[:2])}{', ...' if len(cols) > 2 else ''}")
