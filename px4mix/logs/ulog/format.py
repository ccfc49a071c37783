"""ULog formats ('F' messages) and records: parsing PX4 format strings, packed numpy dtypes (nested formats
resolved), and building validated structured arrays of records from columns. Used by px4mix.logs.ulog.writer.

Field paths address record fields the way pyulog names its columns: ``q[2]``, ``esc[3].esc_rpm``; a path without
an index (``q``, ``esc.esc_rpm``) addresses the whole array, one row per record.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, NamedTuple

import numpy as np

from px4mix.errors import ConfigError

# ULog basic types -> numpy little-endian dtype (sizes per the ULog spec)
BASIC_TYPES: dict[str, str] = {
    "int8_t": "<i1",
    "uint8_t": "<u1",
    "int16_t": "<i2",
    "uint16_t": "<u2",
    "int32_t": "<i4",
    "uint32_t": "<u4",
    "int64_t": "<i8",
    "uint64_t": "<u8",
    "float": "<f4",
    "double": "<f8",
    "bool": "?",
    "char": "S1",
}


NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_FIELD_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")  # "float[4]" in formats, "q[2]" in paths


class Field(NamedTuple):
    type_name: str  # a basic type or the name of another format (nested)
    array_len: int  # 0 for a scalar
    name: str


@dataclass(frozen=True)
class ULogFormat:
    """One 'F' message: a named struct of fields (basic types, fixed arrays, nested formats)."""

    name: str
    fields: tuple[Field, ...]

    def __post_init__(self):
        if not NAME_RE.match(self.name):
            raise ConfigError(f"ULog format name '{self.name}' is not an identifier")
        seen = set()
        for f in self.fields:
            if not NAME_RE.match(f.name) or not NAME_RE.match(f.type_name):
                raise ConfigError(f"ULog format {self.name}: bad field '{f.type_name} {f.name}'")
            if f.array_len < 0 or f.array_len > 0xFFFF:
                raise ConfigError(f"ULog format {self.name}.{f.name}: array length {f.array_len} out of range")
            if f.name in seen:
                raise ConfigError(f"ULog format {self.name}: field '{f.name}' defined twice")
            seen.add(f.name)

    @classmethod
    def parse(cls, name: str, spec: str) -> "ULogFormat":
        """From the body of a ULog format string, e.g. ``"uint64_t timestamp;float[4] q;"``."""
        fields = []
        for part in spec.split(";"):
            part = part.strip()
            if not part:
                continue
            try:
                type_str, field_name = part.split()
            except ValueError:
                raise ConfigError(f"ULog format {name}: cannot parse field '{part}'") from None
            m = _FIELD_RE.match(type_str)
            if not m:
                raise ConfigError(f"ULog format {name}: bad type '{type_str}'")
            fields.append(Field(m.group(1), int(m.group(2) or 0), field_name))
        return cls(name, tuple(fields))

    def format_string(self) -> str:
        body = "".join(f"{f.type_name}{f'[{f.array_len}]' if f.array_len else ''} {f.name};" for f in self.fields)
        return f"{self.name}:{body}"


def build_dtype(name: str, formats: Mapping[str, ULogFormat], _stack: tuple[str, ...] = ()) -> np.dtype:
    """Packed little-endian numpy dtype of format ``name`` (nested formats resolved); no implicit alignment."""
    if name in _stack:
        raise ConfigError(f"ULog format {name}: nested recursively ({' -> '.join(_stack + (name,))})")
    if name not in formats:
        where = f" (used by {_stack[-1]})" if _stack else ""
        raise ConfigError(f"ULog format '{name}' is not defined{where}")
    parts = []
    for f in formats[name].fields:
        if f.type_name in BASIC_TYPES:
            if f.type_name == "char" and f.array_len:
                base: np.dtype | str = f"S{f.array_len}"
                parts.append((f.name, base))
                continue
            base = BASIC_TYPES[f.type_name]
        else:
            base = build_dtype(f.type_name, formats, _stack + (name,))
        parts.append((f.name, base, (f.array_len,)) if f.array_len else (f.name, base))
    return np.dtype(parts, align=False)


def written_size(fmt: ULogFormat, dtype: np.dtype) -> int:
    """Bytes PX4's logger writes for one record: the struct without its trailing padding fields."""
    size = dtype.itemsize
    for f in reversed(fmt.fields):
        if not f.name.startswith("_padding"):
            break
        size -= dtype.fields[f.name][0].itemsize
    return size


def _parse_key(topic: str, key: str) -> list[tuple[str, int | None]]:
    parts = []
    for piece in key.split("."):
        m = _FIELD_RE.match(piece)
        if not m:
            raise ConfigError(f"{topic}: bad field name '{key}'")
        parts.append((m.group(1), int(m.group(2)) if m.group(2) is not None else None))
    return parts


def check_timestamps(topic: str, t) -> np.ndarray:
    t = np.asarray(t)
    if t.ndim > 1:
        raise ConfigError(f"{topic}.timestamp: expected one timestamp per record, got shape {t.shape}")
    t = t.reshape(-1)
    if t.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ConfigError(f"{topic}.timestamp: non-finite time at record {bad[0]} ({t[bad[0]]})")
        t = np.rint(t)
    elif t.dtype.kind not in "iu":
        raise ConfigError(f"{topic}.timestamp: expected integer microseconds, got {t.dtype}")
    if t.size and (t.min() < 0 or t.max() >= 2.0**64):
        raise ConfigError(f"{topic}.timestamp: outside the uint64 microsecond range")
    return t.astype(np.uint64)


def _assign(topic: str, key: str, view: np.ndarray, value) -> None:
    """Write ``value`` into the structured-array view with shape and type checks; errors name topic.field."""
    try:
        v = np.asarray(value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{topic}.{key}: cannot convert value ({e})") from None
    shape = view.shape
    if v.shape != shape and v.ndim != 0:
        if len(shape) > 1 and v.shape == shape[1:]:
            pass  # one array value repeated for every record
        elif len(shape) > 1 and v.ndim == len(shape) and v.shape[0] == shape[0]:
            raise ConfigError(f"{topic}.{key}: expected arrays of length {shape[1:]}, got {v.shape[1:]}")
        elif len(shape) > 1 and v.ndim == 1:
            raise ConfigError(f"{topic}.{key}: expected arrays of length {shape[1:]}, got {v.shape}")
        else:
            raise ConfigError(f"{topic}.{key}: expected shape {shape}, got {v.shape}")
    kind = view.dtype.kind
    if kind == "S":
        if v.dtype.kind not in "SU":
            raise ConfigError(f"{topic}.{key}: expected text, got {v.dtype}")
        view[...] = np.char.encode(v, "utf-8") if v.dtype.kind == "U" else v
        return
    if v.dtype.kind not in "biuf":
        raise ConfigError(f"{topic}.{key}: expected numbers, got {v.dtype}")
    if kind in "iub":
        if v.dtype.kind == "f":
            if not np.all(np.isfinite(v)):
                raise ConfigError(f"{topic}.{key}: NaN or infinite value in an integer/bool field")
            v = np.rint(v)
        if kind == "b":
            if np.any((v != 0) & (v != 1)):
                raise ConfigError(f"{topic}.{key}: bool field needs 0/1 or True/False")
        else:
            info = np.iinfo(view.dtype)
            if v.size and (v.min() < info.min or v.max() > info.max):
                raise ConfigError(f"{topic}.{key}: value outside the {view.dtype} range [{info.min}, {info.max}]")
    view[...] = v


def records_from_columns(topic: str, dtype: np.dtype, columns: Mapping[str, object]) -> np.ndarray:
    """Structured array of ``dtype`` from columns keyed by field path (``q``, ``q[2]``, ``esc[3].esc_rpm``,
    ``esc.esc_rpm`` for all eight). ``timestamp`` is required; absent fields are zero, as PX4 zero-initialises."""
    if "timestamp" not in columns:
        raise ConfigError(f"{topic}: missing field 'timestamp'")
    t = check_timestamps(topic, columns["timestamp"])
    out = np.zeros(t.shape[0], dtype=dtype)
    for key, value in columns.items():
        view = out
        for name, index in _parse_key(topic, key):
            if view.dtype.names is None or name not in view.dtype.names:
                known = ", ".join(n for n in (view.dtype.names or ()) if not n.startswith("_padding"))
                raise ConfigError(f"{topic}: unknown field '{key}' (fields: {known})")
            view = view[name]
            if index is not None:
                if view.ndim < 2:
                    raise ConfigError(f"{topic}.{key}: field '{name}' is not an array")
                if index >= view.shape[-1]:
                    raise ConfigError(f"{topic}.{key}: index {index} out of range (array of {view.shape[-1]})")
                view = view[..., index]
        if key == "timestamp":
            view[...] = t
        else:
            _assign(topic, key, view, value)
    return out
