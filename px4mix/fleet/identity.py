"""Which vehicle flew a log, and when: ULog info fields, log metadata, manifest overrides.

Vehicle identity, in order: the manifest's ``vehicle_id`` (an override), the ULog info field ``sys_uuid`` (PX4
writes it from the board's unique id), else ``<hardware>:<SYS_AUTOSTART>`` from the log (a weak identity: every
vehicle of one airframe and board shares it; ``id_source`` says which was used). Start time, in order
(``start_source`` names the one used): the manifest's ``start_utc`` ("manifest"); for a ULog, GPS time ("gps"):
the first ``vehicle_gps_position`` (else ``sensor_gps``) sample with a valid ``time_utc_usec``, moved back to
the header's start timestamp by the monotonic time between them; for DataFlash, the first 3-D fix's GPS week and
time of week ("gps", px4mix.logs.dataflash.reader); the log's own UTC start (tlog/CSV, "log");
else the file's modification time ("file_mtime", which a copy or download resets).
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
MANIFEST_COLUMNS = ("path", "vehicle_id", "start_utc", "airframe", "mapping")
GPS_TOPICS = ("vehicle_gps_position", "sensor_gps")  # preferred first
GPS_SCAN_BYTES = 64 << 20  # a fix later than this far into a log is not looked for (the scan stays cheap)
GPS_MIN_UTC_S = 946684800.0  # 2000-01-01: a smaller time_utc_usec is a receiver without a fix
_SIZES = {"int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4, "int64_t": 8,
          "uint64_t": 8, "float": 4, "double": 8, "bool": 1, "char": 1}


def _messages(buf: bytes):
    """(type, body) of each ULog message after the 16-byte file header, up to the first one the buffer cuts."""
    pos = 16
    while pos + 3 <= len(buf):
        size, kind = struct.unpack_from("<HB", buf, pos)
        body = buf[pos + 3:pos + 3 + size]
        pos += 3 + size
        if len(body) < size:
            return
        yield kind, body


def ulog_info(path: str | Path) -> dict:
    """The info ('I') fields of a ULog's definitions section, decoded ({} if the file is not a ULog)."""
    with open(path, "rb") as f:
        head = f.read(INFO_SCAN_BYTES)
    if not head.startswith(ULOG_MAGIC) or len(head) < 16:
        return {}
    out: dict = {}
    for kind, body in _messages(head):
        if kind == ord("I") and len(body) >= 1:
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
    ``vehicle_id``, ``start_utc``, ``airframe`` overrides and a ``mapping`` (CSV column map of that log: a TOML path
    relative to the manifest's folder or absolute, or a bundled name; px4mix.fleet.mapping). Returns rows with
    absolute paths (and the mapping resolved: ``mapping``, ``mapping_sha256``)."""
    from px4mix.fleet.mapping import resolve_mapping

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
        if r.get("mapping") and r["mapping"].strip():
            try:
                o["mapping"], o["mapping_sha256"] = resolve_mapping(r["mapping"], path.parent)
            except InputFileError as e:
                raise ConfigError(f"{path} line {n}: mapping {e}") from None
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
    if flog is not None and flog.meta.source_format == "ulog":
        gps = ulog_gps_start_utc(path)
        if gps is not None:
            return gps, "gps"
    if flog is not None and flog.meta.start_time_utc_s:
        return float(flog.meta.start_time_utc_s), flog.meta.extra.get("start_time_source", "log")
    return float(path.stat().st_mtime), "file_mtime"


def _format_size(name: str, formats: dict, depth: int = 0) -> int | None:
    """Byte size of a ULog message format (nested formats resolved), None if a type is unknown."""
    if depth > 8 or name not in formats:
        return None
    total = 0
    for typ, _field in formats[name]:
        base, _, cnt = typ.partition("[")
        n = int(cnt.rstrip("]")) if cnt else 1
        size = _SIZES.get(base)
        if size is None:
            size = _format_size(base, formats, depth + 1)
        if size is None:
            return None
        total += size * n
    return total


def _field_offset(name: str, field: str, formats: dict) -> int | None:
    off = 0
    for typ, f in formats.get(name, ()):
        if f == field:
            return off if typ == "uint64_t" else None
        base, _, cnt = typ.partition("[")
        size = _SIZES.get(base) or _format_size(base, formats)
        if size is None:
            return None
        off += size * (int(cnt.rstrip("]")) if cnt else 1)
    return None


def ulog_gps_start_utc(path: str | Path) -> float | None:
    """POSIX start time of a ULog from GPS time (see the module docstring), None without a GPS fix (or for a
    file that is not a ULog or breaks off before one)."""
    try:
        with open(path, "rb") as f:
            buf = f.read(GPS_SCAN_BYTES)
    except OSError:
        return None
    if not buf.startswith(ULOG_MAGIC) or len(buf) < 16:
        return None
    start_us = struct.unpack_from("<Q", buf, 8)[0]
    formats: dict[str, list[tuple[str, str]]] = {}
    subs: dict[int, tuple[int, str]] = {}  # msg_id -> (preference, topic)
    where: dict[str, int] = {}
    best: dict[int, float] = {}
    for kind, body in _messages(buf):
        size = len(body)
        if kind == 70:  # 'F' name:type field;type field;...
            text = body.decode("ascii", "replace")
            name, _, fields = text.partition(":")
            formats[name] = [tuple(x.split(" ", 1)) for x in fields.split(";") if " " in x]
        elif kind == 65 and size >= 3:  # 'A' multi_id uint8, msg_id uint16, name
            if not any(t in formats for t in GPS_TOPICS):  # formats all precede the data section
                return None
            msg_id = struct.unpack_from("<H", body, 1)[0]
            name = body[3:].decode("ascii", "replace")
            if name in GPS_TOPICS and body[0] == 0:
                off = _field_offset(name, "time_utc_usec", formats)
                if off is not None:
                    subs[msg_id] = (GPS_TOPICS.index(name), name)
                    where[name] = off
        elif kind == 68 and size >= 2 and subs:  # 'D' msg_id uint16, then the message (timestamp first)
            msg_id = struct.unpack_from("<H", body, 0)[0]
            if msg_id in subs:
                pref, name = subs[msg_id]
                off = 2 + where[name]
                if size >= off + 8 and pref not in best:
                    t_us = struct.unpack_from("<Q", body, 2)[0]
                    utc_us = struct.unpack_from("<Q", body, off)[0]
                    if utc_us * 1e-6 > GPS_MIN_UTC_S and t_us >= start_us:
                        best[pref] = utc_us * 1e-6 - (t_us - start_us) * 1e-6
                        if 0 in best:
                            break
        elif kind not in (66, 73, 77, 80, 81, 82, 76, 67, 83, 79):  # not a known message type: damaged, stop
            break
    return best[min(best)] if best else None
