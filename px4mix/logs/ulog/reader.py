"""PX4 ULog reader: pyulog parses, px4mix.logs.px4.topics gives the PX4 meaning, the result is a FlightLog.

Reading steps
1. The file is read once in chunks and its message framing walked (``scan_frames``): every message header
   (uint16 size, uint8 type) must chain to the next one; data messages must name a msg_id declared by a
   subscription ('A') and keep one size per msg_id; other types must have their fixed sizes and valid
   level/key bytes. A damaged region starts two messages before the first message that breaks these rules
   (random bytes occasionally frame as one valid message, and the message ahead of them holds the start of
   the damage); a file that ends inside a message is truncated there. In the data section a damaged region
   costs that region only (``resume_after_damage``): reading resumes at the first data message of a known
   topic and size followed by RESYNC_CHAIN valid messages, resumed data messages not newer than their topic's
   last sample (a duplicated range) are left out, and pyulog parses the kept byte ranges. A ULogDamageWarning
   names the byte offsets. Damage inside the definitions section is a LogFormatError. Appended-data sections
   (FLAG_BITS appended offsets) are walked as pyulog reads them; a damaged file with them is read up to the
   damage.
2. pyulog parses only the topics in px4_topics.TOPICS (its console output is captured and logged at debug).
3. Time base: ``t_s = (timestamp_us - t0_us) * 1e-6`` where ``t0_us`` is the first timestamp, over the mapped
   topics, at or after the header's start timestamp (the earliest one if none is). Samples published before
   the logger started (latched states such as the land detector) keep their true, negative times. Rows with
   timestamp 0 (never published) are dropped. The header's own span (start to the last data message of any
   topic) is reported as ``header_duration_s``; when it disagrees with the data, the data span is used and a
   warning says so.
4. Timestamps that go backwards: up to 1 % of a topic's steps are sorted with a warning; more is a
   LogFormatError (the topic has no usable time base).
"""

from __future__ import annotations

import contextlib
import io
import logging
import re
import struct
import warnings
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from px4mix.errors import LogFormatError
from px4mix.flightlog import Dropout, FlightLog, LogMessage, LogMetadata
from px4mix.logs import ULOG_MAGIC, check_input_file
from px4mix.logs.px4.topics import TOPICS, Topic, Topics, instance_zero_missing, map_px4

log = logging.getLogger(__name__)

HEADER_SIZE = 16  # bytes: 7 magic, 1 version, 8 start timestamp (ULog file format spec)
MAX_BACKWARDS_FRACTION = 0.01  # share of backward time steps in a topic that is still sorted, not refused
SCAN_CHUNK = 1 << 18  # bytes the framing scan reads at a time (memory stays flat for any file size)
HEAD = 13  # bytes kept per message for the checks: size (2), type (1), msg_id or level (2), timestamp (8)
SUSPECT_BEFORE_DAMAGE = 2  # messages before the first invalid one that are dropped too (garbage can frame once)
HEADER_MISMATCH_MIN_S = 2.0  # header span may exceed the data span by this much (plus 50 %) before a warning
_KNOWN_TYPES = np.frombuffer(b"BFIMPQARDLCSO", dtype=np.uint8)  # ULog message types
_DATA_SECTION_TYPES = np.frombuffer(b"ARDLCSO", dtype=np.uint8)
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class ULogDamageWarning(UserWarning):
    """A ULog is damaged (truncated or garbled); it was read up to the damage."""


@dataclass(frozen=True)
class FrameScan:
    size_bytes: int
    positions: np.ndarray  # offsets of the valid messages, in file order
    damage_offset: int | None  # first byte that is not part of a valid message chain
    damage_reason: str | None
    data_start: int | None  # offset of the first data-section message
    last_timestamp_us: int | None  # largest data timestamp of any topic (first 8 payload bytes)
    appended_offsets: tuple[int, ...]
    # (msg_id, n messages, first offset) of data messages whose subscription is missing (a damaged 'A' message):
    # pyulog skips them, so they cost that topic only and are not framing damage
    orphans: tuple[tuple[int, int, int], ...] = ()


def _heads(f, n: int, bounds: list[int]) -> tuple[np.ndarray, np.ndarray, int]:
    """Walk the framing reading SCAN_CHUNK bytes at a time. Returns the message offsets, their first HEAD bytes
    (N, HEAD) and the final position (> n: the last message is incomplete; < n: stray bytes at the end)."""
    all_pos, all_heads = [], []
    seg = 0
    pos = bounds[0]
    while True:
        seg_end = bounds[seg + 1]
        if pos + 3 > seg_end:
            if seg_end == n:
                break
            seg += 1
            pos = seg_end  # an appended section starts here; a message straddling it is dropped below
            continue
        f.seek(pos)
        w = f.read(SCAN_CHUNK)
        at_eof = pos + len(w) >= n  # then walk to the end; head bytes past the end repeat the last byte
        base, p, plim = pos, 0, min(seg_end - 3 - pos, len(w) - (3 if at_eof else HEAD))
        local = array("q")
        append = local.append
        while p <= plim:
            append(p)
            p += (w[p] | (w[p + 1] << 8)) + 3
        pos = base + p
        if local:
            lp = np.frombuffer(local, dtype=np.int64)
            arr = np.frombuffer(w, dtype=np.uint8)
            heads = np.empty((lp.size, HEAD), dtype=np.uint8)
            for j in range(HEAD):
                heads[:, j] = arr[np.minimum(lp + j, arr.size - 1)]
            all_pos.append(lp + base)
            all_heads.append(heads)
            del arr
    P = np.concatenate(all_pos) if all_pos else np.zeros(0, dtype=np.int64)
    H = np.concatenate(all_heads) if all_heads else np.zeros((0, HEAD), dtype=np.uint8)
    return P, H, pos


def _appended_offsets(head: bytes, n: int) -> tuple[int, ...]:
    # FLAG_BITS ('B', first message): 8 compat + 8 incompat flag bytes, then 3 uint64 appended offsets
    if len(head) >= HEADER_SIZE + 3 + 40 and head[HEADER_SIZE + 2] == ord("B"):
        offs = struct.unpack_from("<3Q", head, HEADER_SIZE + 3 + 16)
        return tuple(sorted(int(o) for o in offs if HEADER_SIZE < o < n))
    return ()


_SIZE_CAPS = {ord("A"): 256, ord("P"): 256, ord("Q"): 256, ord("L"): 1024, ord("C"): 1024, ord("I"): 8192}


def _u16(H: np.ndarray, j: int) -> np.ndarray:
    return H[:, j].astype(np.int64) | (H[:, j + 1].astype(np.int64) << 8)


def _orphans(P: np.ndarray, H: np.ndarray) -> tuple[tuple[int, int, int], ...]:
    """Data messages of a msg_id no subscription declares, at least RESYNC_CHAIN of them and all of one size:
    a topic whose 'A' message was damaged (random bytes do not frame as that many equal messages)."""
    typ = H[:, 2]
    declared = _u16(H[typ == ord("A")], 4)
    d = np.flatnonzero((typ == ord("D")) & (_u16(H, 0) >= 10))
    mid = _u16(H[d], 3)
    d, mid = d[~np.isin(mid, declared)], mid[~np.isin(mid, declared)]
    out = []
    for m in np.unique(mid):
        k = d[mid == m]
        if k.size >= RESYNC_CHAIN and np.unique(_u16(H[k], 0)).size == 1:
            out.append((int(m), int(k.size), int(P[k[0]])))
    return tuple(out)


def _invalid(H: np.ndarray, sizes_before: np.ndarray | None = None, orphans=()) -> np.ndarray:
    """Per message: True if it cannot be a real ULog message at this place (see module docstring).
    ``sizes_before`` (resuming after damage, all in the data section): per msg_id, -2 undeclared, -1 declared by
    an earlier subscription, else the size its data messages had before the damage. ``orphans``: msg_ids whose
    data messages count as declared (``_orphans``)."""
    size, typ, byte3 = _u16(H, 0), H[:, 2], H[:, 3]
    bad = ~np.isin(typ, _KNOWN_TYPES) | (size == 0)
    for t, cap in _SIZE_CAPS.items():
        bad |= (typ == t) & (size > cap)
    first_data = np.flatnonzero(np.isin(typ, _DATA_SECTION_TYPES))
    if sizes_before is not None:
        bad |= np.isin(typ, np.frombuffer(b"BF", dtype=np.uint8))
    elif first_data.size:
        bad[first_data[0]:] |= np.isin(typ[first_data[0]:], np.frombuffer(b"BF", dtype=np.uint8))
    bad |= (typ == ord("L")) & ((size < 9) | (byte3 < ord("0")) | (byte3 > ord("7")))
    bad |= (typ == ord("C")) & ((size < 11) | (byte3 < ord("0")) | (byte3 > ord("7")))
    bad |= np.isin(typ, np.frombuffer(b"OR", dtype=np.uint8)) & (size != 2)
    bad |= (typ == ord("S")) & (size != 8)
    bad |= (typ == ord("A")) & (size < 4)
    bad |= np.isin(typ, np.frombuffer(b"IMPQ", dtype=np.uint8)) & (byte3.astype(np.int64) >= size)
    is_d = typ == ord("D")
    declared = _u16(H[typ == ord("A")], 4)  # 'A': multi_id (1), msg_id (2), name
    if orphans:
        declared = np.concatenate([declared, np.array([o[0] for o in orphans], dtype=np.int64)])
    bad |= is_d & (size < 10)
    d_idx = np.flatnonzero(is_d & (size >= 10))
    msg_id = _u16(H[d_idx], 3)  # 'D': msg_id (2), then the topic's fields
    known = np.isin(msg_id, declared)
    if sizes_before is not None:
        before = sizes_before[msg_id]
        known |= before > -2
        bad[d_idx[(before >= 0) & (size[d_idx] != before)]] = True
    bad[d_idx[~known]] = True
    if d_idx.size:
        _, first, inverse = np.unique(msg_id, return_index=True, return_inverse=True)
        bad[d_idx[size[d_idx] != size[d_idx][first][inverse]]] = True
    return bad


def scan_frames(source) -> FrameScan:
    """Walk the message framing of a ULog (a path, or the file's bytes); see the module docstring."""
    if isinstance(source, (str, Path)):
        with open(source, "rb") as f:
            return _scan(f, Path(source).stat().st_size)
    return _scan(io.BytesIO(bytes(source)), len(source))


def _scan(f, n: int) -> FrameScan:
    head = f.read(HEADER_SIZE + 3 + 40)
    appended = _appended_offsets(head, n)
    P, H, end = _heads(f, n, [HEADER_SIZE, *appended, n])
    if P.size == 0:
        return FrameScan(n, P, HEADER_SIZE if n > HEADER_SIZE else None, "no messages", None, None, appended)
    size, typ = _u16(H, 0), H[:, 2]
    keep = np.ones(P.size, dtype=bool)
    for a in appended:  # pyulog drops a message that straddles an appended offset
        keep &= ~((P < a) & (P + size + 3 > a))
    P, H, size, typ = P[keep], H[keep], size[keep], typ[keep]
    tail = None  # (offset, reason) of an incomplete last message or stray bytes
    if end > n:
        last = int(P[-1])
        tail = last, f"truncated: the message at byte {last} needs {size[-1] + 3} bytes, the file ends after {n - last}"
    elif end < n:
        tail = end, f"truncated: {n - end} stray bytes at the end"
    bad = _invalid(H)
    orphans = _orphans(P, H) if bad.any() else ()
    if orphans:
        bad = _invalid(H, orphans=orphans)
    ds = np.flatnonzero(np.isin(typ, _DATA_SECTION_TYPES))
    data_start = int(P[ds[0]]) if ds.size else None
    damage, reason, keep_n = None, None, P.size
    k = np.flatnonzero(bad)
    if k.size:
        k0 = int(k[0])
        t = chr(typ[k0]) if 32 <= typ[k0] < 127 else f"0x{typ[k0]:02x}"
        reason = f"garbled: invalid message (type {t}, size {size[k0]}) at byte {P[k0]}"
        keep_n = k0
        if ds.size and k0 - SUSPECT_BEFORE_DAMAGE > ds[0]:
            keep_n = k0 - SUSPECT_BEFORE_DAMAGE  # messages just before the first invalid one may hold the damage
            reason += f" (the {SUSPECT_BEFORE_DAMAGE} messages before it are dropped too)"
        damage = int(P[keep_n])
    elif tail is not None:
        damage, reason = tail
        keep_n = int(np.searchsorted(P, damage))
    return FrameScan(n, P[:keep_n], damage, reason, data_start, _last_timestamp(H[:keep_n]), appended, orphans)


RESYNC_CHAIN = 8  # valid messages in a row that mark where the framing resumes after damage
MAX_RESYNCS = 64  # damaged regions skipped in one file before the rest is given up
RESYNC_CHUNK = 1 << 15  # bytes searched at a time for a resync point (the search's temporaries stay small)
MAX_TIMESTAMP_US = 1 << 62  # 146,000 years: a larger uint64 timestamp is damage (and overflows int64 arithmetic)
MAX_MESSAGE_BYTES = 0xFFFF  # a ULog message's size field is uint16
_TYPE_BYTES = {"int8_t": 1, "uint8_t": 1, "bool": 1, "char": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4,
               "uint32_t": 4, "float": 4, "int64_t": 8, "uint64_t": 8, "double": 8}  # nested types count 1 (a floor)


@dataclass(frozen=True)
class Resumed:
    """What is read of a file damaged in its data section: byte ranges in file order and what was skipped."""

    ranges: tuple[tuple[int, int], ...]  # [start, end) byte ranges handed to pyulog, the header first
    skipped: tuple[tuple[int, int], ...]  # [start, end) of each damaged region left out
    stale_messages: int  # data messages after a resync whose timestamp is not newer than the topic's last


def _data_heads(P: np.ndarray, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """msg_id, size and timestamp of the data messages at offsets P (the file as a uint8 array)."""
    size = arr[P].astype(np.int64) | (arr[P + 1].astype(np.int64) << 8)
    mid = arr[P + 3].astype(np.int64) | (arr[P + 4].astype(np.int64) << 8)
    ts = np.zeros(P.size, dtype=np.uint64)
    for j in range(8):
        ts |= arr[np.minimum(P + 5 + j, arr.size - 1)].astype(np.uint64) << np.uint64(8 * j)
    return mid, size, ts


def _find_resume(arr: np.ndarray, start: int, sizes: np.ndarray) -> int | None:
    """First offset >= start where a data message of a known topic and size begins and RESYNC_CHAIN valid
    messages follow (or the file ends cleanly after at least one)."""
    n = arr.size
    for c0 in range(start, n - 13, RESYNC_CHUNK):
        c1 = min(n - 13, c0 + RESYNC_CHUNK)
        o = np.arange(c0, c1)
        o = o[arr[o + 2] == ord("D")]
        if not o.size:
            continue
        mid, size, _ = _data_heads(o, arr)
        o = o[(sizes[mid] >= 10) & (sizes[mid] == size)]
        for cand in o:
            if _chain_ok(arr, int(cand), sizes):
                return int(cand)
    return None


def _chain_ok(arr: np.ndarray, o: int, sizes: np.ndarray) -> bool:
    n, p, heads = arr.size, o, []
    while len(heads) < RESYNC_CHAIN and p + 3 <= n:
        size = int(arr[p]) | (int(arr[p + 1]) << 8)
        if p + 3 + size > n:
            break
        heads.append(arr[np.minimum(np.arange(p, p + HEAD), n - 1)])
        p += size + 3
    if not heads or (len(heads) < RESYNC_CHAIN and p + 3 <= n):
        return False
    return not _invalid(np.stack(heads), sizes).any()


def resume_after_damage(path: Path, scan: FrameScan) -> Resumed:
    """The data section after each garbled region: find where the framing resumes (``_find_resume``), keep the
    valid run from there, repeat. A resumed data message whose timestamp is not newer than its topic's last one
    before the damage is stale (a duplicated range) and is left out, so damage never adds samples."""
    with path.open("rb") as f:
        buf = f.read()
    arr = np.frombuffer(buf, dtype=np.uint8)
    f = io.BytesIO(buf)
    P = scan.positions
    del buf
    typ = arr[P + 2]
    sizes = np.full(1 << 16, -2, dtype=np.int64)
    A = P[typ == ord("A")]
    sizes[arr[A + 4].astype(np.int64) | (arr[A + 5].astype(np.int64) << 8)] = -1
    last_ts = np.zeros(1 << 16, dtype=np.uint64)
    D = P[typ == ord("D")]
    if D.size:
        mid, size, ts = _data_heads(D, arr)
        sizes[mid] = size
        np.maximum.at(last_ts, mid, ts)
    ranges, skipped, stale = [(0, int(scan.damage_offset))], [], 0
    pos = int(scan.damage_offset)
    for _ in range(MAX_RESYNCS):
        r = _find_resume(arr, pos + 1, sizes)
        if r is None:
            skipped.append((pos, arr.size))
            break
        P2, H2, end = _heads(f, arr.size, [r, arr.size])
        if end > arr.size:  # the file ends inside the last message
            P2, H2 = P2[:-1], H2[:-1]
        bad = np.flatnonzero(_invalid(H2, sizes))
        k = max(0, int(bad[0]) - SUSPECT_BEFORE_DAMAGE) if bad.size else P2.size
        P2, H2 = P2[:k], H2[:k]
        skipped.append((pos, r))
        is_d = H2[:, 2] == ord("D")
        keep = np.ones(P2.size, dtype=bool)
        if is_d.any():
            mid, size, ts = _data_heads(P2[is_d], arr)
            fresh = ts > last_ts[mid]  # the first resumed sample of a topic must be newer than its last one
            keep[np.flatnonzero(is_d)[~fresh]] = False
            stale += int((~fresh).sum())
            sizes[mid[sizes[mid] < 0]] = size[sizes[mid] < 0]
            np.maximum.at(last_ts, mid[fresh], ts[fresh])
        is_a = H2[:, 2] == ord("A")
        if is_a.any():
            new = _u16(H2[is_a], 4)
            sizes[new[sizes[new] == -2]] = -1
        sz = _u16(H2, 0)
        for i in np.flatnonzero(keep):  # contiguous runs of kept messages
            a, b = int(P2[i]), int(P2[i] + sz[i] + 3)
            if ranges and ranges[-1][1] == a:
                ranges[-1] = (ranges[-1][0], b)
            else:
                ranges.append((a, b))
        if not bad.size:
            tail = int(P2[-1] + sz[-1] + 3) if P2.size else r
            if tail < arr.size:  # stray bytes or a cut message at the very end
                skipped.append((tail, arr.size))
            break
        pos = int(P2[-1] + sz[-1] + 3) if P2.size else r
    return Resumed(tuple(ranges), tuple(skipped), stale)


def _last_timestamp(H: np.ndarray) -> int | None:
    """Largest timestamp among the last data message of each msg_id (PX4 topics start with uint64 timestamp)."""
    D = H[H[:, 2] == ord("D")]
    if not D.size:
        return None
    _, last = np.unique(_u16(D, 3)[::-1], return_index=True)
    ts = np.ascontiguousarray(D[::-1][last][:, 5:13]).view("<u8")[:, 0]
    ts = ts[ts < (1 << 62)]
    return int(ts.max()) if ts.size else None


def _check_header(path: Path) -> None:
    with path.open("rb") as f:
        head = f.read(HEADER_SIZE)
    if not head.startswith(ULOG_MAGIC):
        raise LogFormatError(f"{path}: not a ULog file (bad magic bytes)")
    if len(head) < HEADER_SIZE:
        raise LogFormatError(f"{path}: ULog header truncated ({len(head)} of {HEADER_SIZE} bytes)")


def _parse(path: Path, source, topics, header_only: bool = False):
    from pyulog import ULog
    from pyulog.core import ULogException

    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            u = ULog(source, message_name_filter_list=list(topics) if topics is not None else None,
                     parse_header_only=header_only)
    except ULogException as e:
        raise LogFormatError(f"{path}: pyulog cannot parse the file: {e}") from None
    except (struct.error, ValueError, IndexError, KeyError, UnicodeDecodeError, RecursionError) as e:
        raise LogFormatError(f"{path}: corrupt ULog definitions ({type(e).__name__}: {e})") from None
    for line in out.getvalue().splitlines():
        if line.strip():
            log.debug("pyulog: %s", line.strip())
    return u


def _definition_offsets(path: Path, kind: bytes, names: set[str], limit: int = 1 << 24) -> dict[str, int]:
    """Byte offsets of the definition messages of type ``kind`` ('P' parameter, 'F' format) naming ``names``:
    the framing is walked from the header (only called for damaged entries, so the cost does not matter)."""
    found: dict[str, int] = {}
    with path.open("rb") as f:
        buf = f.read(limit)
    p = HEADER_SIZE
    while p + 3 <= len(buf) and len(found) < len(names):
        size, typ = buf[p] | (buf[p + 1] << 8), buf[p + 2]
        body = buf[p + 3: p + 3 + size]
        if typ == kind[0]:
            if kind == b"F":
                name = body.split(b":", 1)[0].decode("utf-8", "replace")
            else:
                klen = body[0] if body else 0
                name = body[1: 1 + klen].decode("utf-8", "replace").partition(" ")[2]
            if name in names and name not in found:
                found[name] = p
        elif typ in b"ADL":
            break
        p += size + 3
    return found


def _param_float(value) -> float | None:
    """A parameter value as pyulog hands it back, as a float; None if it is not a finite number. pyulog returns
    the raw bytes for a type it does not know and a str for char[] types: a damaged type byte ends up there."""
    if isinstance(value, (bool, int, float, np.integer, np.floating)):
        v = float(value)
        return v if np.isfinite(v) else None
    return None


def numeric_params(path: Path, raw: dict, notes: list[str] | None = None) -> dict[str, float]:
    """The parameters whose values are finite numbers; each damaged one is named with its message's byte offset
    in ``notes`` (and logged), so one flipped byte costs that parameter only."""
    params, bad = {}, {}
    for k, v in raw.items():
        f = _param_float(v)
        if f is None:
            bad[k] = v
        else:
            params[k] = f
    if bad:
        offs = _definition_offsets(path, b"P", set(bad))
        texts = [f"parameter {k}{f' (message at byte {offs[k]})' if k in offs else ''}: value {v!r:.40} is not a "
                 "number (damaged type); ignored" for k, v in bad.items()]
        log.warning("%s: %d damaged parameter(s) ignored, first: %s", path, len(texts), texts[0])
        if notes is not None:
            notes.extend(texts)
    return params


def read_ulog_params(path: str | Path) -> dict[str, float]:
    """Initial parameters of a ULog (the definitions section only; fast). Damaged parameters are left out."""
    path = check_input_file(path)
    _check_header(path)
    scan = scan_frames(path)  # pyulog's definitions parser can loop forever on a damaged message: cut it off first
    if scan.positions.size == 0:
        raise LogFormatError(f"{path}: ULog header but no messages ({scan.size_bytes} bytes)")
    end = scan.data_start if scan.data_start is not None else scan.size_bytes
    if scan.damage_offset is not None and scan.damage_offset < end:
        end = scan.damage_offset
        log.warning("%s: ULog definitions damaged at byte %d (%s); parameters read up to there", path, end,
                    scan.damage_reason)
    with path.open("rb") as f:
        head = f.read(end)
    u = _parse(path, io.BytesIO(head), [], header_only=True)
    return numeric_params(path, u.initial_parameters)


def untimed_formats(path: Path, scan: FrameScan) -> dict[str, int]:
    """Formats in the definitions section without a ``uint64_t timestamp`` field, with their byte offsets.
    pyulog reads a topic's sample times at the timestamp field's offset; without one it reads past the message
    and stops parsing the whole file there. Such a topic is left out of the parse, so it alone is lost."""
    end = scan.data_start if scan.data_start is not None else scan.size_bytes
    with path.open("rb") as f:
        head = f.read(end)
    out: dict[str, int] = {}
    for p in scan.positions[scan.positions < end]:
        p = int(p)
        if head[p + 2] != ord("F"):
            continue
        size = head[p] | (head[p + 1] << 8)
        name, _, fields = head[p + 3: p + 3 + size].decode("utf-8", "replace").partition(":")
        if "uint64_t timestamp" not in fields.split(";"):
            out.setdefault(name, p)
        nbytes = sum(_TYPE_BYTES.get(t, 1) * int(n or 1) for t, n in re.findall(r"(\w+)(?:\[(\d+)\])?\s", fields))
        if nbytes > MAX_MESSAGE_BYTES:  # pyulog would build a field list (and dtype) that large
            raise LogFormatError(f"{path}: ULog definitions damaged at byte {p}: format {name[:40]!r} declares "
                                 f"{nbytes} bytes, more than a ULog message holds ({MAX_MESSAGE_BYTES})")
    return out


def _nesting_cycles(path: Path, scan: FrameScan) -> dict[str, tuple[int, list[str]]]:
    """Formats nesting their own type (px4mix.logs.ulog.nesting), from the definitions section."""
    from px4mix.logs.ulog.nesting import format_cycles

    end = scan.data_start if scan.data_start is not None else scan.size_bytes
    with path.open("rb") as f:
        head = f.read(end)
    return format_cycles(head, scan.positions[scan.positions < end])


def _renamed(data: bytes, cycles: dict) -> bytes:
    """``data`` with the cyclic formats renamed so pyulog cannot recurse into them (same length)."""
    if not cycles:
        return data
    from px4mix.logs.ulog.nesting import rename_formats

    buf = bytearray(data)
    del data
    rename_formats(buf, cycles)
    return bytes(buf)


def _timed_data(path: Path, u, meta: LogMetadata) -> list:
    """The parsed topics that have a time base. A topic's samples are placed in time by its ``timestamp`` field;
    a format definition without one (a damaged 'F' message) costs that topic only: it is skipped and named
    with the byte offset of its definition."""
    keep, untimed = [], []
    for d in u.data_list:
        t = d.data.get("timestamp")
        if t is None or t.ndim != 1 or not np.issubdtype(t.dtype, np.number):
            untimed.append(d.name)
        else:
            keep.append(d)
    if untimed:
        offs = _definition_offsets(path, b"F", set(untimed))
        for name in sorted(set(untimed)):
            at = f" at byte {offs[name]}" if name in offs else ""
            meta.corruption.append(f"format definition of {name}{at} has no numeric timestamp field: topic skipped")
    return keep


def _time_base(data_list, header_start_us: int) -> int:
    firsts, firsts_after = [], []
    for d in data_list:
        t = d.data["timestamp"]
        t = t[(t > 0) & (t < MAX_TIMESTAMP_US)]
        if t.size:
            firsts.append(int(t.min()))
            after = t[t >= header_start_us]
            if after.size:
                firsts_after.append(int(after.min()))
    if firsts_after:
        return min(firsts_after)
    if firsts:
        return min(firsts)
    return header_start_us


def _topics(path: Path, data_list, t0_us: int, meta: LogMetadata) -> Topics:
    topics: Topics = {}
    for d in data_list:
        t_raw = d.data["timestamp"]
        keep = (t_raw > 0) & (t_raw < MAX_TIMESTAMP_US)
        raw_t = t_raw.astype(np.int64)
        label = f"{d.name}[{d.multi_id}]"
        absurd = int((t_raw >= MAX_TIMESTAMP_US).sum())
        if absurd:
            meta.warnings.append(f"{label}: {absurd} samples with a timestamp beyond 2^62 us (damaged) dropped")
        if not keep.any():
            continue
        fields = {k: v[keep] for k, v in d.data.items()} if not keep.all() else dict(d.data)
        raw_t = raw_t[keep]
        steps = np.diff(raw_t)
        back = int(np.sum(steps < 0))
        if back:
            first = int(np.flatnonzero(steps < 0)[0]) + 1
            where = f"first at sample {first}, t={(raw_t[first] - t0_us) * 1e-6:.3f} s"
            if back > MAX_BACKWARDS_FRACTION * steps.size:
                raise LogFormatError(f"{path}: {label}: timestamps go backwards {back} times in {raw_t.size} "
                                     f"samples ({where}): no usable time base")
            text = f"{label}: timestamps go backwards {back} times ({where}); samples sorted by time"
            meta.warnings.append(text)
            warnings.warn(f"{path}: {text}", UserWarning, stacklevel=4)
            order = np.argsort(raw_t, kind="stable")
            raw_t = raw_t[order]
            fields = {k: v[order] for k, v in fields.items()}
        t_s = (raw_t - t0_us) * 1e-6
        ts = fields.get("timestamp_sample")
        t_sample = None
        if ts is not None:
            ts = ts.astype(np.int64)
            if np.all(ts > 0):
                t_sample = (ts - t0_us) * 1e-6
        topics.setdefault(d.name, []).append(Topic(d.name, d.multi_id, t_s, t_sample, fields))
    return topics


def _version(u) -> str | None:
    sw = u.msg_info_dict.get("ver_sw")
    rel = u.msg_info_dict.get("ver_sw_release")
    text = None
    if isinstance(rel, int) and rel > 0:
        major, minor, patch, kind = (rel >> 24) & 0xFF, (rel >> 16) & 0xFF, (rel >> 8) & 0xFF, rel & 0xFF
        suffix = "" if kind == 255 else " rc" if kind >= 192 else " beta" if kind >= 128 else " alpha" if kind >= 64 else " dev"
        text = f"v{major}.{minor}.{patch}{suffix}"
    if isinstance(sw, str) and sw:
        sw = sw[:8] if re.fullmatch(r"[0-9a-f]{40}", sw) else sw  # a git hash: its short form
        text = f"{text} ({sw})" if text else f"git {sw}"
    return text


def _messages(u, t0_us: int) -> list[LogMessage]:
    msgs = [(m.timestamp, m.log_level_str(), m.message) for m in u.logged_messages]
    for tagged in u.logged_messages_tagged.values():
        msgs.extend((m.timestamp, m.log_level_str(), m.message) for m in tagged)
    msgs.sort(key=lambda m: m[0])
    return [LogMessage(round((t - t0_us) * 1e-6, 6), lvl.lower(), _ANSI.sub("", txt).strip()) for t, lvl, txt in msgs]


def read_ulog(path: str | Path, *, segment: bool = True) -> FlightLog:
    """Read a PX4 ULog into a FlightLog (see the module docstring for damage handling and the time base)."""
    path = check_input_file(path)
    _check_header(path)
    scan = scan_frames(path)
    meta = LogMetadata(path=str(path), source_format="ulog", autopilot="px4")
    if scan.positions.size == 0:
        raise LogFormatError(f"{path}: ULog header but no messages ({scan.size_bytes} bytes)")
    if scan.damage_offset is not None and (scan.data_start is None or scan.damage_offset <= scan.data_start):
        raise LogFormatError(f"{path}: ULog definitions damaged at byte {scan.damage_offset} "
                             f"({scan.damage_reason}): no data can be read")
    untimed = untimed_formats(path, scan)
    cycles = _nesting_cycles(path, scan)
    lost = {n for _, nesting in cycles.values() for n in nesting}
    topics_wanted = [t for t in TOPICS if t not in untimed and t not in lost]
    for name, (at, nesting) in sorted(cycles.items(), key=lambda kv: kv[1][0]):
        meta.corruption.append(f"format definition of {name} at byte {at} nests its own type: "
                               f"{', '.join(nesting[:5])}{' ...' if len(nesting) > 5 else ''} skipped")
    for name, at in sorted(untimed.items(), key=lambda kv: kv[1]):
        if name in TOPICS:
            meta.corruption.append(f"format definition of {name} at byte {at} has no uint64_t timestamp field: "
                                   "topic skipped")
    if scan.damage_offset is not None:
        resumed = None
        if scan.damage_reason.startswith("garbled") and not scan.appended_offsets:
            resumed = resume_after_damage(path, scan)
        if resumed is not None and len(resumed.ranges) > 1:
            with path.open("rb") as f:
                buf = f.read()
            data = b"".join(buf[a:b] for a, b in resumed.ranges)
            lost = sum(b - a for a, b in resumed.skipped)
            regions = ", ".join(f"[{a}, {b})" for a, b in resumed.skipped[:5])
            text = (f"{scan.damage_reason}; {len(resumed.skipped)} damaged region(s) skipped ({lost} bytes: "
                    f"{regions}{', ...' if len(resumed.skipped) > 5 else ''}), the rest read"
                    + (f"; {resumed.stale_messages} stale data messages after a resync left out"
                       if resumed.stale_messages else ""))
        else:
            with path.open("rb") as f:
                data = f.read(scan.damage_offset)
            pct = 100.0 * scan.damage_offset / scan.size_bytes
            text = f"{scan.damage_reason}; read the first {scan.damage_offset} of {scan.size_bytes} bytes ({pct:.1f} %)"
        meta.corruption.append(text)
        warnings.warn(f"{path}: {text}", ULogDamageWarning, stacklevel=2)
        u = _parse(path, io.BytesIO(_renamed(data, cycles)), topics_wanted)
    elif cycles:
        with path.open("rb") as f:
            u = _parse(path, io.BytesIO(_renamed(f.read(), cycles)), topics_wanted)
    else:
        with path.open("rb") as f:
            u = _parse(path, f, topics_wanted)
    for mid, count, at in scan.orphans:
        meta.corruption.append(f"{count} data messages of msg_id {mid} (first at byte {at}) have no subscription "
                               "(a damaged 'A' message): that topic skipped")
    if u.file_corruption and scan.damage_offset is None and not cycles and not scan.orphans:
        meta.corruption.append(f"pyulog reported corruption somewhere in bytes {HEADER_SIZE}..{scan.size_bytes} "
                               "that the framing check did not locate")
    data_list = _timed_data(path, u, meta)
    t0_us = _time_base(data_list, int(u.start_timestamp))
    topics = _topics(path, data_list, t0_us, meta)
    meta.warnings.extend(instance_zero_missing(topics))
    params = numeric_params(path, u.initial_parameters, meta.corruption)
    t_end = max((float(t.t_s[-1]) for ts in topics.values() for t in ts), default=0.0)
    mapped = map_px4(topics, params, t_end)
    _fill_metadata(meta, u, scan, mapped, params, t0_us)
    flight = FlightLog({s.name: s for s in _logged_signals(mapped.signals, meta)}, meta)
    _check_spans(flight)
    if segment:
        from px4mix.logs.segmentation import segment_flight

        flight.segments = segment_flight(flight)
    return flight


def _logged_signals(signals, meta: LogMetadata):
    """PX4 logs NaN for quantities it does not estimate (e.g. xyz_derivative before 1.12, position without a fix):
    a signal that is NaN throughout was not measured, so it is left out and its absence reported."""
    for sig in signals:
        if len(sig) and np.isnan(sig.values).all():
            meta.assumptions.append(f"{sig.name.value}: {sig.source} is NaN throughout the log: not available")
            continue
        yield sig


def _fill_metadata(meta: LogMetadata, u, scan: FrameScan, mapped, params: dict, t0_us: int) -> None:
    header_start = int(u.start_timestamp)
    meta.autopilot_version = _version(u)
    hw, sub = (v if isinstance(v, str) else None for v in (u.msg_info_dict.get(k) for k in ("ver_hw", "ver_hw_subtype")))
    meta.hardware = f"{hw} ({sub})" if hw and sub else hw
    meta.vehicle_type = mapped.vehicle_type
    meta.rotor_count = mapped.rotor_count
    meta.params = params
    meta.messages = _messages(u, t0_us)
    meta.dropouts = [Dropout(round((d.timestamp - t0_us) * 1e-6, 6), d.duration * 1e-3) for d in u.dropouts]
    meta.assumptions.extend(mapped.assumptions)
    meta.warnings.extend(mapped.warnings)
    meta.extra.update(mapped.extra)
    meta.extra["t0_us"] = t0_us
    meta.extra["header_start_us"] = header_start
    meta.extra["file_size_bytes"] = scan.size_bytes
    if scan.appended_offsets:
        meta.extra["appended_offsets"] = list(scan.appended_offsets)
        meta.assumptions.append(f"log has {len(scan.appended_offsets)} appended data section(s) at bytes "
                                f"{', '.join(map(str, scan.appended_offsets))}; read in file order")
    changed = [(t, k, _param_float(v)) for t, k, v in u.changed_parameters]
    if any(v is None for _, _, v in changed):
        meta.corruption.append(f"{sum(v is None for _, _, v in changed)} parameter change(s) in the data section "
                               "are not numbers (damaged type); ignored")
    changed = [c for c in changed if c[2] is not None]
    if changed:
        meta.extra["changed_params"] = [{"t_s": round((t - t0_us) * 1e-6, 6), "name": k, "value": v}
                                        for t, k, v in changed]
    if scan.last_timestamp_us is not None:
        meta.header_duration_s = round((scan.last_timestamp_us - header_start) * 1e-6, 6)


def _check_spans(flight: FlightLog) -> None:
    meta = flight.meta
    starts = [float(s.t_s[0]) for s in flight.signals.values() if len(s)]
    if not starts:
        meta.warnings.append("no mapped PX4 topic has data")
        return
    span = flight.duration_s - max(0.0, min(starts))
    meta.extra["data_span_s"] = round(span, 6)
    hd = meta.header_duration_s
    if hd is not None and hd > span * 1.5 + HEADER_MISMATCH_MIN_S:
        meta.warnings.append(f"header/data duration mismatch: the log's timestamps span {hd:.1f} s from the header "
                             f"start but the flight data cover {span:.1f} s; using the data span")
