"""Generic .tlog framing: ``[8-byte big-endian microsecond timestamp][MAVLink 1 or 2 packet]`` records.

This module knows nothing about autopilots. It walks the file record by record, decodes each packet with a
pymavlink dialect module (CRC checked), and resynchronises on the next plausible record after damage, reporting
what it skipped and where (byte offsets into the file). A pymavlink dialect module is used directly rather than
``mavutil.mavlink_connection(dialect=...)`` because that call switches pymavlink's process-wide dialect, which
would change the behaviour of every other MAVLink user in the same process (the MAVLink vehicle, MAVSDK tests).
"""

from __future__ import annotations

import importlib
import struct
from dataclasses import dataclass, field
from typing import Iterator

STX_V1 = 0xFE
STX_V2 = 0xFD
TS_LEN = 8  # bytes of the big-endian microsecond timestamp before every packet
_V1_OVERHEAD = 6 + 2  # header + CRC
_V2_OVERHEAD = 10 + 2
_V2_SIGNATURE_LEN = 13
_MAVLINK_IFLAG_SIGNED = 0x01


def dialect_module(name: str = "ardupilotmega"):
    """The pymavlink v2.0 dialect module ``name`` (it decodes MAVLink 1 and 2 packets alike)."""
    try:
        return importlib.import_module(f"pymavlink.dialects.v20.{name}")
    except ImportError:
        from px4mix.errors import ConfigError

        raise ConfigError(f"unknown MAVLink dialect '{name}' (e.g. ardupilotmega, common, development)") from None


@dataclass
class FramingReport:
    """What the walk found besides good packets. Offsets are byte offsets into the file."""

    skipped: list[tuple[int, int]] = field(default_factory=list)  # (offset, n_bytes) of undecodable stretches
    trailing_at: int | None = None  # offset where undecodable data starts and runs to the end of the file
    truncated: bool = False  # that trailing data starts with a record header cut short by the end of the file
    unknown_ids: dict[int, int] = field(default_factory=dict)  # msgid -> count of well-framed packets not in dialect
    bad_crc: int = 0
    n_packets: int = 0
    n_mavlink1: int = 0
    n_mavlink2: int = 0


def _record_length(data, i: int, n: int) -> tuple[int, int] | None:
    """(total record length, msgid) of a record starting at ``i`` if its header fits, else None."""
    if i + TS_LEN + 2 > n:
        return None
    stx = data[i + TS_LEN]
    plen = data[i + TS_LEN + 1]
    if stx == STX_V2:
        if i + TS_LEN + 10 > n:
            return None
        flags = data[i + TS_LEN + 2]
        total = _V2_OVERHEAD + plen + (_V2_SIGNATURE_LEN if flags & _MAVLINK_IFLAG_SIGNED else 0)
        h = i + TS_LEN
        msgid = data[h + 7] | (data[h + 8] << 8) | (data[h + 9] << 16)
    else:
        if i + TS_LEN + 6 > n:
            return None
        total = _V1_OVERHEAD + plen
        msgid = data[i + TS_LEN + 5]
    return TS_LEN + total, msgid


def _next_candidate(data, start: int, n: int) -> int:
    """Smallest record start >= start whose byte 8 is an STX, or n if none."""
    best = n
    for stx in (b"\xfd", b"\xfe"):
        j = data.find(stx, start + TS_LEN)
        if j != -1 and j - TS_LEN < best:
            best = j - TS_LEN
    return best


_UNKNOWN_CHAIN = 8  # how many unknown-id records in a row may lead to a CRC-checked one


def _chain_valid(data, j: int, n: int, mav, mav_map, MAVError, depth: int) -> bool:
    """True if the record at ``j`` is the end of the file, a CRC-valid known packet, or an unknown-id record
    followed (within ``depth`` records) by one of those."""
    if j == n:
        return True
    if depth == 0 or j + TS_LEN >= n or data[j + TS_LEN] not in (STX_V1, STX_V2):
        return False
    hdr = _record_length(data, j, n)
    if hdr is None or j + hdr[0] > n:
        return False
    length, msgid = hdr
    if msgid not in mav_map:
        return _chain_valid(data, j + length, n, mav, mav_map, MAVError, depth - 1)
    try:
        mav.decode(bytearray(data[j + TS_LEN : j + length]))
    except (MAVError, struct.error, ValueError, IndexError):
        return False
    return True


def _hides_packet(data, start: int, stop: int, n: int, mav, mav_map, MAVError) -> bool:
    """True if a CRC-valid known packet record starts in [start, stop)."""
    j = _next_candidate(data, start, n)
    while j < stop:
        hdr = _record_length(data, j, n)
        if hdr is not None and hdr[1] in mav_map and j + hdr[0] <= n:
            try:
                mav.decode(bytearray(data[j + TS_LEN : j + hdr[0]]))
                return True
            except (MAVError, struct.error, ValueError, IndexError):
                pass
        j = _next_candidate(data, j + 1, n)
    return False


def iter_records(data: bytes, mod, report: FramingReport) -> Iterator[tuple[int, int, object]]:
    """Yield (offset, timestamp_us, message) for every record whose packet decodes with a good CRC."""
    mav = mod.MAVLink(None)
    mav.robust_parsing = True
    mav_map = mod.mavlink_map
    MAVError = mod.MAVError
    n = len(data)
    unpack_ts = struct.Struct(">Q").unpack_from
    i = 0
    bad_start: int | None = None
    cut_at: int | None = None

    def close_bad(upto: int) -> None:
        nonlocal bad_start, cut_at
        if bad_start is not None and upto > bad_start:
            report.skipped.append((bad_start, upto - bad_start))
        bad_start = cut_at = None

    while i < n:
        if i + TS_LEN < n and data[i + TS_LEN] in (STX_V1, STX_V2):
            hdr = _record_length(data, i, n)
            length, msgid = hdr if hdr is not None else (n + 1, -1)
            end = i + length
            if end > n:
                # runs past the end of the file: a record cut short, or a false STX inside garbage
                cut_at = i if cut_at is None else cut_at
            elif msgid in mav_map:
                try:
                    msg = mav.decode(bytearray(data[i + TS_LEN : end]))
                except (MAVError, struct.error, ValueError, IndexError):
                    msg = None
                    report.bad_crc += 1
                if msg is not None:
                    close_bad(i)
                    report.n_packets += 1
                    if data[i + TS_LEN] == STX_V2:
                        report.n_mavlink2 += 1
                    else:
                        report.n_mavlink1 += 1
                    yield i, unpack_ts(data, i)[0], msg
                    i = end
                    continue
            elif (bad_start is None and _chain_valid(data, end, n, mav, mav_map, MAVError, _UNKNOWN_CHAIN)
                  and not _hides_packet(data, i + 1, end, n, mav, mav_map, MAVError)):
                # in sync (the previous record ended here), well framed, followed by records that lead to a
                # CRC-checked packet or the end, and covering no CRC-valid packet: a message this dialect does
                # not know. Without a CRC, a corrupted header could otherwise swallow good records.
                close_bad(i)
                report.unknown_ids[msgid] = report.unknown_ids.get(msgid, 0) + 1
                i = end
                continue
        if bad_start is None:
            bad_start = i
        nxt = _next_candidate(data, i + 1, n)
        if nxt >= n:
            break
        i = nxt
    if bad_start is not None:
        report.skipped.append((bad_start, n - bad_start))
        report.trailing_at = bad_start
        report.truncated = cut_at is not None and cut_at >= bad_start
