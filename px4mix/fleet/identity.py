"""Which vehicle flew a log, and when: ULog info fields, log metadata, manifest overrides.

Vehicle identity, in order: the manifest's ``vehicle_id`` (an override), the ULog info field ``sys_uuid`` (PX4
writes it from the board's unique id), else ``<hardware>:<SYS_AUTOSTART>`` from the log (a weak identity: every
vehicle of one airframe and board shares it; ``id_source`` says which was used). Start time: the manifest's
``start_utc``, the log's own UTC start (tlog/CSV), else the file's modification time (``start_source`` says so).
"""

from __future__ import annotations

import csv
import struct
from datetime import datetime, timezone
from pathlib import Path

from px4mix.errors import ConfigError, InputFileError

ULOG_MAGIC = b"ULog\x01\x12\x35"
INFO_SCAN_BYTES = 4 << 20  # the definitions section (formats, info, parameters) sits at the start of a ULog
_SCALARS = {"int8_t": "<b", "uint8_t": "<B", "int16_t": "<h", "uint16_t": "<H", "int32_t": "<i", "uint32_t": "<I",
            "int64_t": "<q", "uint64_t": "<Q", "float": "<f", "double": "<d", "bool": "<?"}
MANIFEST_COLUMNS = ("path", "vehicle_id", "start_utc", "airframe")


def ulog_info(path: str | Path) -> dict:
    """The info ('I') fields of a ULog's definitions section, decoded ({} if the file is not a ULog)."""
    with open(path, "rb") as f:
        head = f.read(INFO_SCAN_BYTES)
    if not head.startswith(ULOG_MAGIC) or len(head) < 16:
        return {}
    out: dict = {}
    pos = 16
    while pos + 3 <= len(head):
        size, kind = struct.unpack_from("<HB", head, pos)
        body = head[pos + 3:pos + 3 + size]
        pos += 3 + size
        if len(body) < size:
            break
        if kind == ord("I") and size >= 1:
            klen = body[0]
            key = body[1:1 + klen].decode("utf-8", "replace")
            value = body[1 + klen:]
            typ, _, name = key.partition(" ")
            if typ.startswith("char["):
                out[name] = value.split(b"\x00", 1)[0].decode("utf-8", "replace")
            elif typ in _SCALARS and len(value) == struct.calcsize(_SCALARS[typ]):
                out[name] = struct.unpack(_SCALARS[typ], value)[0]
        elif kind in (ord("A"), ord("D"), ord("L")):  # data section: no more definitions
            break
    return out


def parse_utc(text: str, where: str) -> float:
    """ISO 8601 (``2026-03-02T08:00:00Z``, offset optional: UTC assumed) -> POSIX seconds."""
    try:
        dt = datetime.fromisoformat(str(text).strip().replace("Z", "+00:00"))
    except ValueError:
        raise ConfigError(f"{where}: start_utc '{text}' is not an ISO 8601 time") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def read_manifest(path: str | Path) -> list[dict]:
    """A CSV manifest: a ``path`` column (relative to the manifest's folder or absolute) and optional
    ``vehicle_id``, ``start_utc``, ``airframe`` overrides. Returns rows with absolute paths."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(f"{path}: cannot read the manifest: {e}") from None
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise ConfigError(f"{path}: manifest has no rows")
    cols = set(rows[0])
    if "path" not in cols:
        raise ConfigError(f"{path}: manifest needs a 'path' column (has {', '.join(sorted(cols))})")
    unknown = cols - set(MANIFEST_COLUMNS)
    if unknown:
        raise ConfigError(f"{path}: unknown manifest columns {sorted(unknown)} (known: {', '.join(MANIFEST_COLUMNS)})")
    out = []
    for n, r in enumerate(rows, start=2):
        p = Path(r["path"])
        p = p if p.is_absolute() else path.parent / p
        o = {"path": str(p.resolve())}
        for k in ("vehicle_id", "airframe"):
            if r.get(k):
                o[k] = r[k].strip()
        if r.get("start_utc"):
            o["start_utc_s"] = parse_utc(r["start_utc"], f"{path} line {n}")
        out.append(o)
    return out


def vehicle_identity(flog, info: dict, override: dict) -> tuple[str, str]:
    if override.get("vehicle_id"):
        return override["vehicle_id"], "manifest"
    uuid = str(info.get("sys_uuid") or "").strip()
    if uuid:
        return uuid, "sys_uuid"
    p = flog.meta.params
    auto = p.get("SYS_AUTOSTART")
    return f"{flog.meta.hardware or 'unknown'}:{int(auto) if auto is not None else 'unknown'}", "hardware+airframe"


def start_time(flog, path: Path, override: dict) -> tuple[float, str]:
    if override.get("start_utc_s") is not None:
        return float(override["start_utc_s"]), "manifest"
    if flog is not None and flog.meta.start_time_utc_s:
        return float(flog.meta.start_time_utc_s), "log"
    return float(path.stat().st_mtime), "file_mtime"
