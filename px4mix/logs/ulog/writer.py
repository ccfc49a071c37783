"""Generic ULog writer (format level only; PX4 topic meaning lives in px4mix.logs.px4.ulog_writer).

Follows the ULog file format (PX4 docs, "ULog File Format", file version 1): a 16-byte header
("ULog" 0x01 0x12 0x35, version, uint64 start timestamp), the 'B' flag-bits message first, then the definitions
section ('F' formats, 'I' info, 'M' multi-info, 'P' parameters), then the data section ('A' subscriptions,
'D' data, 'L' logged strings, 'O' dropouts, 'S' sync, 'P' changed parameters). Everything is little-endian and
every message starts with uint16 size (payload bytes) + uint8 type.

Data are written vectorised: each ``write_data`` call turns a batch of records into a numpy structured array and
that into message bytes in one go. Data-section messages are buffered and, on each ``flush`` (explicit, when the
buffer passes ``buffer_limit_bytes``, and on close), written sorted by timestamp (stable, so equal timestamps keep
call order and a dropout goes after the data at its time). Global time order therefore holds within a flush; per
subscription, timestamps must never decrease across the whole file (refused with ConfigError, never sorted
silently, because a decreasing clock in a producer is a bug worth seeing). As in PX4's logger, trailing padding
fields are defined in the format but not written in 'D' messages.

The file is streamed to a temporary file beside the target and renamed onto it only by ``close``; an exception
inside the ``with`` block (or ``abort()``) removes the temporary file, so no partial log ever appears.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import struct
from pathlib import Path
from typing import Iterable, Mapping, NamedTuple

import numpy as np

from px4mix.errors import ConfigError
from px4mix.io import atomic_output_file
from px4mix.logs.ulog.format import (  # noqa: F401  (re-exported: the writer's public vocabulary)
    BASIC_TYPES, NAME_RE, Field, ULogFormat, build_dtype, check_timestamps, records_from_columns, written_size,
)

log = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_FILE_VERSION = 1
SYNC_MAGIC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])


class LogLevel(enum.IntEnum):
    """Logged-string levels (ULog 'L' message; Linux kernel levels, stored as the ASCII digit '0'..'7')."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def _msg(msg_type: str, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ConfigError(f"ULog '{msg_type}' message of {len(payload)} bytes exceeds the 65535-byte limit")
    return struct.pack("<HB", len(payload), ord(msg_type)) + payload


def _key_value(key: str, value, value_type: str | None, what: str) -> bytes:
    """Payload of an info/parameter message: uint8 key_len, 'type name', value bytes."""
    if not NAME_RE.match(key):
        raise ConfigError(f"ULog {what} name '{key}' is not an identifier")
    if isinstance(value, np.generic):
        value = value.item()
    if value_type is None:
        if isinstance(value, str):
            value_type = f"char[{len(value.encode('utf-8'))}]"
        elif isinstance(value, (bytes, bytearray)):
            value_type = f"uint8_t[{len(value)}]"
        elif isinstance(value, bool):
            value_type = "bool"
        elif isinstance(value, int):
            value_type = "int32_t" if -(2**31) <= value < 2**31 else "int64_t" if -(2**63) <= value < 2**63 else "uint64_t"
        elif isinstance(value, float):
            value_type = "double"
        else:
            raise ConfigError(f"ULog {what} '{key}': unsupported value type {type(value).__name__}")
    if value_type.startswith("char["):
        data = str(value).encode("utf-8")
        value_type = f"char[{len(data)}]"
    elif value_type.startswith("uint8_t["):
        data = bytes(value)
        value_type = f"uint8_t[{len(data)}]"
    elif value_type in BASIC_TYPES and value_type != "char":
        dt = np.dtype(BASIC_TYPES[value_type])
        try:
            if dt.kind in "iu":
                if isinstance(value, float) and not value.is_integer():
                    raise ValueError("not an integer")
                value = int(value)
                info = np.iinfo(dt)
                if not info.min <= value <= info.max:
                    raise ValueError(f"outside {value_type} range")
            data = np.array(value, dtype=dt).tobytes()
        except (TypeError, ValueError, OverflowError) as e:
            raise ConfigError(f"ULog {what} '{key}': value {value!r} is not a valid {value_type} ({e})") from None
    else:
        raise ConfigError(f"ULog {what} '{key}': unsupported type '{value_type}'")
    type_key = f"{value_type} {key}".encode("utf-8")
    if len(type_key) > 255:
        raise ConfigError(f"ULog {what} '{key}': key longer than 255 bytes")
    return struct.pack("<B", len(type_key)) + type_key + data


class _Subscription(NamedTuple):
    msg_id: int
    topic: str
    multi_id: int
    dtype: np.dtype
    written_size: int


class ULogWriter:
    """Stream a ULog file. Use as a context manager; see the module docstring for ordering and atomicity."""

    def __init__(
        self,
        path: str | Path,
        *,
        start_timestamp_us: int = 0,
        formats: Iterable[ULogFormat] = (),
        buffer_limit_bytes: int = 32 << 20,
    ):
        self.path = Path(path)
        if not (0 <= int(start_timestamp_us) < 2**64):
            raise ConfigError(f"{self.path}: start timestamp {start_timestamp_us} outside uint64 range")
        self.start_timestamp_us = int(start_timestamp_us)
        self.buffer_limit_bytes = int(buffer_limit_bytes)
        self._formats: dict[str, ULogFormat] = {}
        self._definitions: list[bytes] = []  # I / M / P messages, in call order
        self._subs: dict[int, _Subscription] = {}
        self._sub_by_key: dict[tuple[str, int], int] = {}
        self._last_t: dict[int, int] = {}
        self._pending: list[tuple[np.ndarray, ...]] = []  # (t_us, rank, record lengths, message bytes)
        self._pending_bytes = 0
        self._last_flushed_t = 0
        self._in_data = False
        self._closed = False
        self._stack = contextlib.ExitStack()
        self._file, _ = self._stack.enter_context(atomic_output_file(self.path, "wb"))
        try:
            for fmt in formats:
                self.add_format(fmt)
        except BaseException as e:
            self.abort(e)
            raise

    # -- definitions section ------------------------------------------------------------------------------------
    def _require_definitions(self, what: str) -> None:
        self._require_open()
        if self._in_data:
            raise ConfigError(f"{self.path}: cannot add {what} after the data section started")

    def _require_open(self) -> None:
        if self._closed:
            raise ConfigError(f"{self.path}: writer already closed")

    def add_format(self, fmt: ULogFormat) -> None:
        self._require_definitions(f"format '{fmt.name}'")
        if fmt.name in self._formats and self._formats[fmt.name] != fmt:
            raise ConfigError(f"{self.path}: format '{fmt.name}' defined twice with different fields")
        self._formats[fmt.name] = fmt

    def add_info(self, key: str, value, value_type: str | None = None) -> None:
        """'I' message. Type inferred when not given: str -> char[n], int -> int32_t, float -> double, bytes."""
        self._require_definitions(f"info '{key}'")
        self._definitions.append(_msg("I", _key_value(key, value, value_type, "info")))

    def add_info_multiple(self, key: str, values: Iterable, value_type: str | None = None) -> None:
        """'M' messages: one value set for ``key``, split over continued messages (e.g. long text)."""
        self._require_definitions(f"multi-info '{key}'")
        for i, value in enumerate(values):
            payload = struct.pack("<B", 1 if i else 0) + _key_value(key, value, value_type, "multi-info")
            self._definitions.append(_msg("M", payload))

    def add_parameter(self, name: str, value: int | float) -> None:
        """Initial parameter: Python/numpy integers become int32_t, floats become float (PX4's two types)."""
        self._require_definitions(f"parameter '{name}'")
        self._definitions.append(_msg("P", _param_payload(name, value)))

    def _start_data(self) -> None:
        self._require_open()
        if self._in_data:
            return
        self._in_data = True
        f = self._file
        f.write(ULOG_MAGIC + bytes([ULOG_FILE_VERSION]) + struct.pack("<Q", self.start_timestamp_us))
        # compat flags, incompat flags (bit 0 = data appended: never), three appended-data offsets
        f.write(_msg("B", bytes(8) + bytes(8) + bytes(24)))
        for fmt in self._formats.values():
            f.write(_msg("F", fmt.format_string().encode("ascii")))
        for m in self._definitions:
            f.write(m)
        self._definitions.clear()

    # -- data section -------------------------------------------------------------------------------------------
    def add_subscription(self, topic: str, multi_id: int = 0) -> int:
        """'A' message for a topic instance; returns its msg_id. Ends the definitions section."""
        key = (topic, int(multi_id))
        if key in self._sub_by_key:
            raise ConfigError(f"{self.path}: {topic} instance {multi_id} subscribed twice")
        if not 0 <= multi_id <= 255:
            raise ConfigError(f"{self.path}: {topic}: multi_id {multi_id} outside 0..255")
        dtype = build_dtype(topic, self._formats)
        fmt = self._formats[topic]
        if not fmt.fields or fmt.fields[0].name != "timestamp" or fmt.fields[0].type_name != "uint64_t":
            raise ConfigError(f"{self.path}: topic {topic} must start with 'uint64_t timestamp'")
        size = written_size(fmt, dtype)
        if size + 2 > 0xFFFF:
            raise ConfigError(f"{self.path}: topic {topic} records of {size} bytes exceed the ULog message limit")
        self._start_data()
        msg_id = len(self._subs)
        if msg_id > 0xFFFF:
            raise ConfigError(f"{self.path}: more than 65536 subscriptions")
        self._subs[msg_id] = _Subscription(msg_id, topic, int(multi_id), dtype, size)
        self._sub_by_key[key] = msg_id
        self._file.write(_msg("A", struct.pack("<BH", multi_id, msg_id) + topic.encode("ascii")))
        return msg_id

    def dtype_of(self, topic: str) -> np.dtype:
        """The packed numpy dtype of a defined format (for building records directly)."""
        return build_dtype(topic, self._formats)

    def write_data(self, msg_id: int, records) -> int:
        """'D' messages for a batch of records (structured array of the topic's dtype, or columns by field path,
        or one record as a dict of scalars). Returns the number of records."""
        self._require_open()
        if msg_id not in self._subs:
            raise ConfigError(f"{self.path}: msg_id {msg_id} has no subscription")
        sub = self._subs[msg_id]
        topic = f"{sub.topic}[{sub.multi_id}]" if sub.multi_id else sub.topic
        if isinstance(records, np.ndarray) and records.dtype.names is not None:
            if records.dtype != sub.dtype:
                unknown = [n for n in records.dtype.names if n not in sub.dtype.names]
                if unknown:
                    raise ConfigError(f"{topic}: unknown field '{unknown[0]}'")
                records = records_from_columns(topic, sub.dtype, {n: records[n] for n in records.dtype.names})
            else:
                check_timestamps(topic, records["timestamp"])
            arr = np.ascontiguousarray(records).reshape(-1)
        elif isinstance(records, Mapping):
            arr = records_from_columns(topic, sub.dtype, records)
        else:
            raise ConfigError(f"{topic}: records must be a structured array or a mapping of fields")
        n = arr.shape[0]
        if n == 0:
            return 0
        t = arr["timestamp"].astype(np.uint64)
        if n > 1:
            back = np.flatnonzero(t[1:] < t[:-1])
            if back.size:
                i = int(back[0]) + 1
                raise ConfigError(f"{topic}.timestamp: time goes backwards at record {i} ({t[i - 1]} -> {t[i]} us)")
        last = self._last_t.get(msg_id)
        if last is not None and int(t[0]) < last:
            raise ConfigError(f"{topic}.timestamp: {int(t[0])} us is before the previous batch's last {last} us")
        self._last_t[msg_id] = int(t[-1])
        size = sub.written_size
        msg = np.empty((n, 5 + size), dtype=np.uint8)
        msg[:, 0:2] = np.frombuffer(struct.pack("<H", size + 2), dtype=np.uint8)
        msg[:, 2] = ord("D")
        msg[:, 3:5] = np.frombuffer(struct.pack("<H", msg_id), dtype=np.uint8)
        msg[:, 5:] = arr.view(np.uint8).reshape(n, sub.dtype.itemsize)[:, :size]
        self._queue(t, np.zeros(n, np.int8), np.full(n, 5 + size, np.int64), msg.reshape(-1))
        return n

    def add_logged_string(self, level: LogLevel | int | str, text: str, t_us: int) -> None:
        """'L' message; level as LogLevel, 0..7, or a name ('INFO', 'WARNING', ...)."""
        self._require_open()
        lvl = _level(level)
        t = int(check_timestamps("logged string", [t_us])[0])
        payload = struct.pack("<BQ", ord("0") + lvl, t) + str(text).encode("utf-8")
        self._queue_one(t, 0, _msg("L", payload))

    def add_dropout(self, duration_ms: int, t_us: int) -> None:
        """'O' message placed after the data at ``t_us`` (readers date it by the preceding data message)."""
        self._require_open()
        d = int(duration_ms)
        if not 0 <= d <= 0xFFFF:
            raise ConfigError(f"{self.path}: dropout of {duration_ms} ms outside 0..65535 ms")
        t = int(check_timestamps("dropout", [t_us])[0])
        self._queue_one(t, 1, _msg("O", struct.pack("<H", d)))

    def add_sync(self, t_us: int) -> None:
        """'S' sync message (lets readers resynchronise after corruption)."""
        self._require_open()
        t = int(check_timestamps("sync", [t_us])[0])
        self._queue_one(t, 1, _msg("S", SYNC_MAGIC))

    def change_parameter(self, name: str, value: int | float, t_us: int) -> None:
        """'P' message in the data section: a parameter changed at ``t_us``."""
        self._require_open()
        t = int(check_timestamps(f"parameter {name}", [t_us])[0])
        self._queue_one(t, 0, _msg("P", _param_payload(name, value)))

    def _queue_one(self, t: int, rank: int, message: bytes) -> None:
        self._queue(np.array([t], np.uint64), np.array([rank], np.int8), np.array([len(message)], np.int64),
                    np.frombuffer(message, dtype=np.uint8))

    def _queue(self, t: np.ndarray, rank: np.ndarray, lengths: np.ndarray, blob: np.ndarray) -> None:
        self._start_data()
        self._pending.append((t, rank, lengths, blob))
        self._pending_bytes += blob.nbytes
        if self._pending_bytes >= self.buffer_limit_bytes:
            self.flush()

    def flush(self) -> None:
        """Write buffered data-section messages sorted by (timestamp, data before dropouts, call order)."""
        self._require_open()
        if not self._pending:
            return
        t = np.concatenate([p[0] for p in self._pending])
        rank = np.concatenate([p[1] for p in self._pending])
        lengths = np.concatenate([p[2] for p in self._pending])
        blob = np.concatenate([p[3] for p in self._pending])
        self._pending.clear()
        self._pending_bytes = 0
        order = np.lexsort((np.arange(t.size), rank, t))
        if t[order[0]] < self._last_flushed_t:
            log.debug("%s: flushed data starts at %d us, before the previous flush ended", self.path, t[order[0]])
        self._last_flushed_t = int(t[order[-1]])
        if np.all(order[1:] > order[:-1]):
            self._file.write(blob.tobytes())
            return
        self._file.write(_permute_records(blob, lengths, order).tobytes())

    # -- lifecycle ------------------------------------------------------------------------------------------------
    def close(self) -> Path:
        """Flush, finish the file and move it onto ``path``."""
        if self._closed:
            return self.path
        try:
            self._start_data()
            self.flush()
        except BaseException as e:
            self.abort(e)
            raise
        self._closed = True
        self._stack.close()
        return self.path

    def abort(self, exc: BaseException | None = None) -> None:
        """Discard the temporary file; ``path`` is left as it was."""
        if self._closed:
            return
        self._closed = True
        exc = exc or RuntimeError("ULog writing aborted")
        with contextlib.suppress(type(exc)):
            self._stack.__exit__(type(exc), exc, exc.__traceback__)

    def __enter__(self) -> "ULogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None:
            self.abort(exc)
        else:
            self.close()


def _permute_records(blob: np.ndarray, lengths: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Concatenate the variable-length records of ``blob`` (back to back, ``lengths`` bytes each) in ``order``.

    Per distinct record length L (one per topic, a handful in all), records are moved as rows of L bytes through
    overlapping strided views of the input and output, so the cost is one row gather and one row scatter per
    record instead of a per-byte index.
    """
    starts = np.cumsum(lengths) - lengths
    lens = lengths[order]
    src_start = starts[order]
    out_start = np.cumsum(lens) - lens
    out = np.empty(blob.size, dtype=np.uint8)
    for size in np.unique(lens):
        size = int(size)
        sel = np.flatnonzero(lens == size)
        rows_in = np.lib.stride_tricks.as_strided(blob, shape=(blob.size - size + 1, size), strides=(1, 1),
                                                  writeable=False)
        rows_out = np.lib.stride_tricks.as_strided(out, shape=(out.size - size + 1, size), strides=(1, 1))
        rows_out[out_start[sel]] = rows_in[src_start[sel]]  # target rows never overlap: records are disjoint
    return out


def _param_payload(name: str, value) -> bytes:
    if isinstance(value, (bool, np.bool_)):
        value = int(value)
    if isinstance(value, (int, np.integer)):
        return _key_value(name, int(value), "int32_t", "parameter")
    if isinstance(value, (float, np.floating)):
        return _key_value(name, float(value), "float", "parameter")
    raise ConfigError(f"ULog parameter '{name}': value {value!r} is neither int nor float")


def _level(level) -> int:
    if isinstance(level, str):
        try:
            return LogLevel[level.upper()].value
        except KeyError:
            if len(level) == 1 and level in "01234567":
                return int(level)
            raise ConfigError(f"unknown log level '{level}' (one of {', '.join(l.name for l in LogLevel)})") from None
    lvl = int(level)
    if not 0 <= lvl <= 7:
        raise ConfigError(f"log level {level} outside 0..7")
    return lvl
