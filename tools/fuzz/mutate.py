"""Mutations for the fuzz campaign: generic byte damage plus structure-aware changes per format.

Every mutator takes ``(rng, data)`` (``random.Random`` and bytes) and returns ``(new_data, description)``; the
description names the mutation and the byte offset so a reproducer can be read without rerunning it. Nothing
here reads files or the clock: an input is a pure function of (seed, target, index).
"""

from __future__ import annotations

import json
import math
import re
import random
import struct

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 1e-45, -0.0, 0.0, -1.0, 65536.0, 1e308)
HOSTILE_F32 = tuple(v for v in HOSTILE_FLOATS if not (math.isfinite(v) and abs(v) > 3.4e38))
HOSTILE_INTS = (0, -1, 1, 255, 256, 65535, 65536, 2**31 - 1, -(2**31), 2**32, 2**63 - 1, -(2**63), 10**30)
HOSTILE_TEXT = ("", " ", "nan", "inf", "-inf", "1e999", "-0", "0x10", "abc", "\x00", "\ufeff", "é", '"', "'",
                "1,5", "1;2", "\\", "${x}", "9" * 400, "a" * 5000)


# --- generic byte damage --------------------------------------------------------------------------------------

def _span(rng: random.Random, n: int, max_len: int | None = None) -> tuple[int, int]:
    if n <= 1:
        return 0, n
    a = rng.randrange(n)
    length = min(n - a, max(1, int(rng.expovariate(1 / 64)) if max_len is None else rng.randint(1, max_len)))
    return a, a + length


def flip_bytes(rng, data: bytes):
    b = bytearray(data)
    k = rng.choice((1, 1, 1, 2, 4, 16, 64))
    offs = sorted(rng.randrange(len(b)) for _ in range(k))
    for o in offs:
        if rng.random() < 0.5:
            b[o] ^= 1 << rng.randrange(8)
        else:
            b[o] = rng.randrange(256)
    return bytes(b), f"flip {k} byte(s) first at {offs[0]}"


def cut(rng, data: bytes):
    at = rng.randrange(1, max(2, len(data)))
    return data[:at], f"cut at {at}"


def zero_range(rng, data: bytes):
    a, e = _span(rng, len(data))
    return data[:a] + bytes(e - a) + data[e:], f"zero [{a}, {e})"


def delete_range(rng, data: bytes):
    a, e = _span(rng, len(data))
    return data[:a] + data[e:], f"delete [{a}, {e})"


def duplicate_range(rng, data: bytes):
    a, e = _span(rng, len(data))
    at = rng.randrange(len(data) + 1)
    return data[:at] + data[a:e] + data[at:], f"duplicate [{a}, {e}) at {at}"


def splice(rng, data: bytes, other: bytes | None = None):
    other = other or data
    a, e = _span(rng, len(other), max_len=min(len(other), 4096))
    at = rng.randrange(len(data) + 1)
    cut_to = min(len(data), at + rng.randrange(0, 512))
    return data[:at] + other[a:e] + data[cut_to:], f"splice other[{a}, {e}) over [{at}, {cut_to})"


def random_bytes(rng, data: bytes):
    at = rng.randrange(len(data) + 1)
    junk = rng.randbytes(rng.choice((1, 7, 64, 1000)))
    return data[:at] + junk + data[at:], f"insert {len(junk)} random bytes at {at}"


BYTE_MUTATORS = (flip_bytes, cut, zero_range, delete_range, duplicate_range, splice, random_bytes)


def byte_damage(rng, data: bytes):
    if not data:
        return rng.randbytes(rng.randrange(1, 64)), "random bytes"
    return rng.choice(BYTE_MUTATORS)(rng, data)


# --- ULog (uint16 size, uint8 type, payload) -------------------------------------------------------------------

ULOG_HEADER = 16
ULOG_TYPES = ("int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t", "float",
              "double", "bool", "char")


def ulog_messages(data: bytes, limit: int = 1 << 62) -> list[tuple[int, int, int]]:
    """(offset, payload size, type) of each message while the framing chains (stops at the first gap)."""
    out, p, n = [], ULOG_HEADER, len(data)
    while p + 3 <= n and len(out) < limit:
        size = data[p] | (data[p + 1] << 8)
        out.append((p, size, data[p + 2]))
        p += size + 3
    return out


def _replace_msg(data: bytes, off: int, size: int, typ: int, payload: bytes) -> bytes:
    return data[:off] + struct.pack("<HB", len(payload) & 0xFFFF, typ) + payload + data[off + 3 + size:]


def _pick(rng, msgs, types: bytes):
    cand = [m for m in msgs if m[2] in types]
    return rng.choice(cand) if cand else None


def ulog_header_field(rng, data: bytes):
    msgs = ulog_messages(data, 20000)
    if not msgs:
        return byte_damage(rng, data)
    off, size, typ = rng.choice(msgs)
    b = bytearray(data)
    what = rng.randrange(3)
    if what == 0:
        new = rng.choice((0, 1, size + 1, max(0, size - 1), 0xFFFF, rng.randrange(65536)))
        struct.pack_into("<H", b, off, new)
        return bytes(b), f"ulog message at {off}: size {size} -> {new}"
    if what == 1:
        new = rng.choice(b"BFIMPQARDLCSOXZ\x00\xff")
        b[off + 2] = new
        return bytes(b), f"ulog message at {off}: type {chr(typ)!r} -> {chr(new)!r}"
    if typ == ord("D") and size >= 2:  # msg_id of a data message
        new = rng.choice((0, 1, 0xFFFF, rng.randrange(65536)))
        struct.pack_into("<H", b, off + 3, new)
        return bytes(b), f"ulog data message at {off}: msg_id -> {new}"
    return ulog_header_field(rng, data) if rng.random() < 0.5 else flip_bytes(rng, data)


def _edit_format(rng, text: str) -> tuple[str, str]:
    name, _, rest = text.partition(":")
    fields = [f for f in rest.split(";") if f]
    choice = rng.randrange(9)
    if choice == 0 and fields:
        ts = [i for i, f in enumerate(fields) if f.endswith(" timestamp")]
        i = ts[0] if ts and rng.random() < 0.7 else rng.randrange(len(fields))
        del fields[i]
        how = f"drop field {i}"
    elif choice == 1 and fields:
        i = rng.randrange(len(fields))
        t, _, fname = fields[i].partition(" ")
        fields[i] = f"{rng.choice(ULOG_TYPES + ('float32', 'struct', name, ''))} {fname}"
        how = f"field {i} type {t} -> {fields[i].partition(' ')[0]}"
    elif choice == 2 and fields:
        i = rng.randrange(len(fields))
        t, _, fname = fields[i].partition(" ")
        base = t.split("[")[0]
        fields[i] = f"{base}[{rng.choice((0, 1, 255, 65535, 10**6, -1))}] {fname}"
        how = f"field {i} array size -> {fields[i]}"
    elif choice == 3 and fields:
        i = rng.randrange(len(fields))
        t, _, fname = fields[i].partition(" ")
        fields[i] = f"{t} {rng.choice(('timestamp', '', fname + fname, 'x' * 300, 'é'))}"
        how = f"field {i} renamed"
    elif choice == 4 and fields:
        i = rng.randrange(len(fields))
        fields.insert(rng.randrange(len(fields) + 1), fields[i])
        how = f"duplicate field {i}"
    elif choice == 5:
        name = rng.choice(("", name + "_x", "vehicle_status", "actuator_outputs", "é", name[:1]))
        how = "rename format"
    elif choice == 6:
        fields = []
        how = "no fields"
    elif choice == 7 and len(fields) > 1:
        rng.shuffle(fields)
        how = "shuffle fields"
    else:
        fields.append(f"{rng.choice(ULOG_TYPES)} extra_{rng.randrange(100)}")
        how = "append field"
    return f"{name}:{';'.join(fields)};", how


def ulog_format_definition(rng, data: bytes):
    """Edit one 'F' (format) message's text: drop/retype/rename fields, array sizes, nested type names."""
    msgs = ulog_messages(data, 5000)
    m = _pick(rng, msgs, b"F")
    if m is None:
        return byte_damage(rng, data)
    off, size, typ = m
    text = data[off + 3: off + 3 + size].decode("latin-1")
    new, how = _edit_format(rng, text)
    return _replace_msg(data, off, size, typ, new.encode("latin-1", "replace")[:65535]), \
        f"ulog format at {off} ({text.partition(':')[0]}): {how}"


def ulog_info_or_param(rng, data: bytes):
    """Edit an 'I'/'M'/'P'/'Q' message: its key's type (the pyulog raw-bytes case), key length, or value."""
    msgs = ulog_messages(data, 5000)
    m = _pick(rng, msgs, b"IMPQ")
    if m is None:
        return byte_damage(rng, data)
    off, size, typ = m
    payload = bytearray(data[off + 3: off + 3 + size])
    hdr = 2 if typ == ord("M") else 1  # 'M': is_continued byte first
    if len(payload) <= hdr:
        return byte_damage(rng, data)
    klen = payload[hdr - 1]
    key = bytes(payload[hdr: hdr + klen]).decode("latin-1")
    vtype, _, name = key.partition(" ")
    choice = rng.randrange(4)
    if choice == 0:
        nt = rng.choice(ULOG_TYPES + ("char[4]", "uint8_t[4]", "float[2]", "int32_t[0]", "bogus", ""))
        newkey = f"{nt} {name}".encode("latin-1")
        payload = payload[:hdr - 1] + bytes([len(newkey) & 0xFF]) + newkey + payload[hdr + klen:]
        how = f"key type {vtype} -> {nt}"
    elif choice == 1:
        payload[hdr - 1] = rng.choice((0, 1, 255, max(0, klen - 1), klen + 1))
        how = f"key length {klen} -> {payload[hdr - 1]}"
    elif choice == 2:
        vo = hdr + klen
        if vo + 4 <= len(payload):
            struct.pack_into("<f", payload, vo, rng.choice(HOSTILE_F32))
        how = "hostile value"
    else:
        payload = payload[: rng.randrange(len(payload) + 1)]
        how = "payload shortened"
    return _replace_msg(data, off, size, typ, bytes(payload)), f"ulog {chr(typ)} at {off} ({key[:40]}): {how}"


def ulog_data_fields(rng, data: bytes):
    """Hostile values in 'D' messages: timestamps backwards/zero/huge, NaN/inf floats, many messages at once."""
    msgs = [m for m in ulog_messages(data) if m[2] == ord("D") and m[1] >= 10]
    if not msgs:
        return byte_damage(rng, data)
    b = bytearray(data)
    k = rng.choice((1, 10, 100, len(msgs)))
    picks = rng.sample(msgs, min(k, len(msgs)))
    mode = rng.randrange(3)
    for off, size, _ in picks:
        if off + 13 > len(b):  # a message cut by the end of the file (ulog #27676, seed 15): no room for a field
            continue
        if mode == 0:
            struct.pack_into("<Q", b, off + 5, rng.choice((0, 1, 2**63, 2**64 - 1, rng.getrandbits(64))))
        elif mode == 1 and size >= 14:
            fo = off + 13 + 4 * rng.randrange((size - 10) // 4)
            if fo + 4 <= min(off + 3 + size, len(b)):
                struct.pack_into("<f", b, fo, rng.choice(HOSTILE_F32))
        else:
            ts = struct.unpack_from("<Q", b, off + 5)[0]
            struct.pack_into("<Q", b, off + 5, max(0, ts - rng.randrange(1, 10**8)))
    return bytes(b), f"ulog {len(picks)} data message(s) first at {picks[0][0]}: {('timestamp', 'float', 'backwards')[mode]}"


def ulog_subscription(rng, data: bytes):
    msgs = ulog_messages(data, 20000)
    m = _pick(rng, msgs, b"A")
    if m is None:
        return byte_damage(rng, data)
    off, size, typ = m
    payload = bytearray(data[off + 3: off + 3 + size])
    choice = rng.randrange(3)
    if choice == 0 and len(payload) >= 3:
        struct.pack_into("<H", payload, 1, rng.randrange(65536))
        how = "msg_id"
    elif choice == 1:
        payload[0] = rng.choice((0, 1, 9, 255))
        how = f"multi_id -> {payload[0]}"
    else:
        payload = payload[:3] + rng.choice((b"", b"no_such_topic", b"actuator_outputs", b"\xff\xfe"))
        how = "topic name"
    return _replace_msg(data, off, size, typ, bytes(payload)), f"ulog subscription at {off}: {how}"


def ulog_flag_bits(rng, data: bytes):
    msgs = ulog_messages(data, 3)
    m = _pick(rng, msgs, b"B")
    if m is None or m[1] < 40:
        return byte_damage(rng, data)
    off = m[0]
    b = bytearray(data)
    i = rng.randrange(3)
    v = rng.choice((0, 1, len(data) - 1, len(data) // 2, 2**64 - 1, rng.randrange(len(data))))
    struct.pack_into("<Q", b, off + 3 + 16 + 8 * i, v)
    if rng.random() < 0.5:
        b[off + 3 + 8] |= 1  # incompat flag: data appended
    return bytes(b), f"ulog flag bits at {off}: appended offset {i} -> {v}"


ULOG_MUTATORS = (ulog_header_field, ulog_format_definition, ulog_format_definition, ulog_info_or_param,
                 ulog_info_or_param, ulog_data_fields, ulog_subscription, ulog_flag_bits)


# --- MAVLink tlog (8-byte big-endian usec, then a frame) -------------------------------------------------------

def tlog_records(data: bytes, limit: int = 200000) -> list[tuple[int, int]]:
    """(offset of the timestamp, total record length) for records that frame cleanly."""
    out, p, n = [], 0, len(data)
    while p + 9 < n and len(out) < limit:
        stx = data[p + 8]
        if stx == 0xFD and p + 18 <= n:
            ln = data[p + 9]
            total = 8 + 10 + ln + 2 + (13 if data[p + 10] & 1 else 0)
        elif stx == 0xFE and p + 14 <= n:
            total = 8 + 6 + data[p + 9] + 2
        else:
            break
        out.append((p, total))
        p += total
    return out


def _mav():
    from pymavlink.dialects.v20 import common as mav

    return mav


def mavlink2_frame(msg_id: int, payload: bytes, sysid: int = 1, compid: int = 1, seq: int = 0) -> bytes:
    """A MAVLink 2 frame with a valid CRC for ``msg_id`` (crc_extra from the common dialect; 0 if unknown)."""
    from pymavlink.generator.mavcrc import x25crc

    mav = _mav()
    payload = payload[:255]
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid & 0xFF, compid & 0xFF,
                      msg_id & 0xFFFF, (msg_id >> 16) & 0xFF)
    crc = x25crc(hdr[1:] + payload)
    entry = mav.mavlink_map.get(msg_id)
    crc.accumulate(struct.pack("B", entry.crc_extra if entry is not None else 0))
    return hdr + payload + struct.pack("<H", crc.crc)


def hostile_payload(rng, msg_id: int, finite_floats: bool = True) -> bytes:
    """A wire payload for ``msg_id`` (its struct layout) whose floats hold NaN/inf/extremes and ints their limits.
    ``finite_floats=False``: every float is NaN or +-inf (so the message is invalid, never a command to obey)."""
    cls = _mav().mavlink_map.get(msg_id)
    if cls is None:
        return rng.randbytes(rng.randrange(0, 64))
    out = bytearray()
    for count, code in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format):
        n = int(count or 1)
        if code == "s":
            out += bytes(rng.randrange(256) for _ in range(n))
            continue
        for _ in range(n):
            if code in "fd" and not finite_floats:
                out += struct.pack("<" + code, rng.choice((math.nan, math.inf, -math.inf)))
            elif code == "f":
                out += struct.pack("<f", rng.choice(HOSTILE_F32) if rng.random() < 0.7 else rng.uniform(-10, 10))
            elif code == "d":
                out += struct.pack("<d", rng.choice(HOSTILE_FLOATS))
            else:
                size = struct.calcsize("<" + code)
                out += rng.choice((b"\x00", b"\xff", b"\x7f", b"\x80", b"\x01", bytes([rng.randrange(256)]))) * size
    b = bytes(out)
    if rng.random() < 0.2:  # MAVLink 2 trims trailing zeros; a short payload is legal on the wire
        b = b[: rng.randrange(len(b) + 1)]
    return b


def tlog_hostile_frame(rng, data: bytes):
    """Replace or insert records with CRC-valid frames of a message the reader maps, with hostile payloads."""
    recs = tlog_records(data)
    ids = (0, 30, 31, 32, 33, 36, 105, 147, 22, 253, 140, 141, 245, 24, 74, 65, 241, 111, 331, 375, 376, 12345)
    msg_id = rng.choice(ids)
    frame = mavlink2_frame(msg_id, hostile_payload(rng, msg_id), sysid=rng.choice((1, 1, 1, 2, 255, 0)),
                           compid=rng.choice((1, 1, 0, 190)), seq=rng.randrange(256))
    ts = rng.choice((0, 1, 2**63, 2**64 - 1, None))
    if recs:
        p, total = rng.choice(recs)
        old_ts = struct.unpack_from(">Q", data, p)[0]
        ts = old_ts if ts is None else ts
        rec = struct.pack(">Q", ts) + frame
        if rng.random() < 0.5:
            return data[:p] + rec + data[p + total:], f"tlog record at {p} -> msg {msg_id} hostile (ts {ts})"
        return data[:p] + rec + data[p:], f"tlog insert msg {msg_id} hostile at {p} (ts {ts})"
    return data + struct.pack(">Q", ts or 0) + frame, f"tlog append msg {msg_id} hostile"


def tlog_timestamps(rng, data: bytes):
    recs = tlog_records(data)
    if not recs:
        return byte_damage(rng, data)
    b = bytearray(data)
    k = rng.choice((1, 5, 50, len(recs)))
    picks = rng.sample(recs, min(k, len(recs)))
    for p, _ in picks:
        struct.pack_into(">Q", b, p, rng.choice((0, 2**63, 2**64 - 1, rng.getrandbits(64),
                                                  max(0, struct.unpack_from(">Q", b, p)[0] - 10**7))))
    return bytes(b), f"tlog {len(picks)} timestamps first at {picks[0][0]}"


def tlog_payload_recrc(rng, data: bytes):
    """Flip payload bytes of an existing MAVLink 2 frame and recompute its CRC (valid frame, hostile content)."""
    recs = [(p, t) for p, t in tlog_records(data) if data[p + 8] == 0xFD]
    if not recs:
        return byte_damage(rng, data)
    p, total = rng.choice(recs)
    ln = data[p + 9]
    msg_id = data[p + 15] | (data[p + 16] << 8) | (data[p + 17] << 16)
    payload = bytearray(data[p + 18: p + 18 + ln])
    for _ in range(rng.choice((1, 4, 16))):
        if payload:
            payload[rng.randrange(len(payload))] = rng.randrange(256)
    if rng.random() < 0.3:
        payload = payload[: rng.randrange(len(payload) + 1)]
    frame = mavlink2_frame(msg_id, bytes(payload), data[p + 13], data[p + 14], data[p + 12])
    return data[:p + 8] + frame + data[p + total:], f"tlog frame at {p} (msg {msg_id}): payload changed, CRC valid"


TLOG_MUTATORS = (tlog_hostile_frame, tlog_hostile_frame, tlog_timestamps, tlog_payload_recrc, tlog_payload_recrc)


# --- ArduPilot DataFlash (0xA3 0x95 type; FMT = type 128) ------------------------------------------------------

DF_FORMAT_CHARS = "bBhHiIfdnNZcCeELMqQa"


def dataflash_fmts(data: bytes, limit: int = 400) -> list[int]:
    out, i = [], 0
    while len(out) < limit:
        i = data.find(b"\xa3\x95\x80", i)
        if i < 0:
            break
        out.append(i)
        i += 89
    return out


def dataflash_fmt(rng, data: bytes):
    """Edit one FMT record: its length, format characters, column names, name or the type it defines."""
    fmts = dataflash_fmts(data)
    if not fmts:
        return byte_damage(rng, data)
    o = rng.choice(fmts)
    b = bytearray(data)
    if o + 89 > len(b):
        return byte_damage(rng, data)
    choice = rng.randrange(6)
    fmt = bytes(b[o + 9: o + 25]).rstrip(b"\0").decode("latin-1")
    cols = bytes(b[o + 25: o + 89]).rstrip(b"\0").decode("latin-1")
    if choice == 0:
        b[o + 4] = rng.choice((0, 1, 3, 255, b[o + 4] + 1, max(0, b[o + 4] - 1)))
        how = f"length -> {b[o + 4]}"
    elif choice == 1:
        f = list(fmt) or ["f"]
        f[rng.randrange(len(f))] = rng.choice(DF_FORMAT_CHARS + "xX?\0")
        if rng.random() < 0.3:
            f = f[: rng.randrange(len(f) + 1)]
        b[o + 9: o + 25] = "".join(f).encode("latin-1")[:16].ljust(16, b"\0")
        how = f"format {fmt!r} -> {''.join(f)!r}"
    elif choice == 2:
        c = cols.split(",")
        op = rng.randrange(3)
        if op == 0 and c:
            del c[rng.randrange(len(c))]
        elif op == 1 and c:
            c.insert(rng.randrange(len(c) + 1), rng.choice(c))
        else:
            c.append(rng.choice(("", "TimeUS", "C1", "é")))
        b[o + 25: o + 89] = ",".join(c).encode("latin-1", "replace")[:64].ljust(64, b"\0")
        how = "columns edited"
    elif choice == 3:
        b[o + 5: o + 9] = rng.choice((b"RCOU", b"ATT\0", b"PARM", b"FMT\0", b"\0\0\0\0", b"\xff\xff\xff\xff"))
        how = f"name -> {bytes(b[o + 5: o + 9])!r}"
    elif choice == 4:
        b[o + 3] = rng.choice((0, 128, 255, rng.randrange(256)))
        how = f"defined type -> {b[o + 3]}"
    else:
        b[o + 9: o + 25] = rng.choice(DF_FORMAT_CHARS).encode() * 16
        how = "format all one char"
    return bytes(b), f"dataflash FMT at {o} ({fmt}): {how}"


def dataflash_records(rng, data: bytes):
    """Hostile values in data records (floats NaN/inf) or their type byte changed to another defined type."""
    b = bytearray(data)
    n = 0
    first = None
    for _ in range(rng.choice((1, 10, 200))):
        i = data.find(b"\xa3\x95", rng.randrange(len(data)))
        if i < 0 or i + 8 > len(b) or b[i + 2] == 0x80:
            continue
        first = i if first is None else first
        if rng.random() < 0.5:
            b[i + 2] = rng.randrange(256)
        else:
            j = i + 3 + rng.randrange(0, 16)
            if j + 4 <= len(b):
                struct.pack_into("<f", b, j, rng.choice(HOSTILE_F32))
        n += 1
    if not n:
        return byte_damage(rng, data)
    return bytes(b), f"dataflash {n} record(s) first at {first}: type or hostile float"


DATAFLASH_MUTATORS = (dataflash_fmt, dataflash_fmt, dataflash_records)


# --- text: CSV lines, params lines, TOML/JSON documents ---------------------------------------------------------

def csv_quoting(rng, data: bytes):
    """Quotes (balanced, unbalanced, embedded delimiters), hostile cells, extra/missing delimiters, line endings."""
    text = data.decode("utf-8", "replace")
    lines = text.split("\n")
    if not lines:
        return byte_damage(rng, data)
    i = rng.randrange(len(lines)) if rng.random() < 0.8 else 0
    cells = lines[i].split(",")
    j = rng.randrange(len(cells))
    op = rng.randrange(9)
    if op == 0:
        cells[j] = '"' + cells[j]
        how = "unbalanced quote"
    elif op == 1:
        cells[j] = '"' + cells[j] + ',' + cells[j] + '"'
        how = "quoted delimiter"
    elif op == 2:
        cells[j] = rng.choice(HOSTILE_TEXT)
        how = f"cell -> {cells[j][:12]!r}"
    elif op == 3:
        cells.insert(j, rng.choice(("", "1", '""')))
        how = "extra cell"
    elif op == 4:
        del cells[j]
        how = "missing cell"
    elif op == 5:
        lines[i] = ",".join(cells)
        lines.insert(rng.randrange(len(lines) + 1), lines[i])
        return "\n".join(lines).encode(), f"csv line {i} duplicated"
    elif op == 6:
        return ("\r\n".join(lines) if rng.random() < 0.5 else "\ufeff" + text).encode(), "CRLF or BOM"
    elif op == 7:
        k = rng.randrange(len(lines))
        lines[i], lines[k] = lines[k], lines[i]
        return "\n".join(lines).encode(), f"csv lines {i} and {k} swapped"
    else:
        cells[j] = '"' + cells[j].replace('"', '""') + '"'
        how = "properly quoted cell"
    lines[i] = ",".join(cells)
    return "\n".join(lines).encode(), f"csv line {i} cell {j}: {how}"


def csv_lines(rng, data: bytes, keep: int = 4000):
    """Keep a random window of lines (header kept) so a big text log stays quick to fuzz."""
    lines = data.split(b"\n")
    if len(lines) <= keep:
        return data
    a = rng.randrange(1, len(lines) - keep)
    return b"\n".join(lines[:1] + lines[a: a + rng.randrange(2, keep)])


def params_lines(rng, data: bytes):
    text = data.decode("utf-8", "replace")
    lines = text.split("\n")
    i = rng.randrange(len(lines))
    parts = lines[i].split("\t")
    op = rng.randrange(5)
    if op == 0 and len(parts) >= 4:
        parts[3] = rng.choice(HOSTILE_TEXT + ("nan", "1e400", "-1e400", "0", "-5"))
    elif op == 1 and len(parts) >= 3:
        parts[2] = rng.choice(("CA_ROTOR_COUNT", "CA_ROTOR0_PX", "SIH_MASS", "", "x" * 300, "CA_ROTOR99_CT"))
    elif op == 2:
        parts = parts[: rng.randrange(len(parts) + 1)]
    elif op == 3:
        lines.insert(i, lines[i])
    else:
        parts = [p.replace("\t", " ") for p in parts]
        lines[i] = " ".join(parts)
        return "\n".join(lines).encode(), f"params line {i}: spaces"
    lines[i] = "\t".join(parts)
    return "\n".join(lines).encode(), f"params line {i}: op {op}"


def hostile_value(rng):
    return rng.choice((math.nan, math.inf, -math.inf, 0, -1, 1e308, -1e308, 2**63 - 1, -(2**63), 10**20, 0.0, 1e-300,
                       "", "x", "a" * 2000, True, False, [], [math.nan, 1, "a"], {}, {"a": 1}, [[1, 2], [3]], [1e308] * 3,
                       [0.0] * 40, 7, 1000000))


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, path + (i,))
    if path:
        yield path


def doc_mutation(rng, doc):
    """Structure-aware edit of a parsed TOML/JSON document: a leaf or table gets a hostile value, is deleted,
    duplicated under a new key or gets an unknown sibling. Returns (doc, description)."""
    import copy

    doc = copy.deepcopy(doc)
    paths = list(_leaves(doc))
    if not paths:
        return {"x": hostile_value(rng)}, "empty doc"
    path = rng.choice(paths)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    op = rng.randrange(5)
    where = ".".join(map(str, path))
    if op <= 1:
        parent[key] = hostile_value(rng)
        return doc, f"{where} = {str(parent[key])[:40]}"
    if op == 2:
        del parent[key]
        return doc, f"delete {where}"
    if op == 3 and isinstance(parent, dict):
        parent[f"{key}_unknown"] = parent[key]
        return doc, f"unknown key next to {where}"
    if isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
        v = parent[key]
        parent[key] = rng.choice((v * 1e6, -v, v + 1, v * 1e-6, str(v)))
        return doc, f"{where} scaled"
    parent[key] = hostile_value(rng)
    return doc, f"{where} = {str(parent[key])[:40]}"


def _toml_scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_scalar(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def to_toml(doc: dict) -> str:
    """A small TOML writer (enough for px4mix's files): scalars, inline values, tables, arrays of tables."""
    out: list[str] = []

    def table(d: dict, prefix: str):
        simple = {k: v for k, v in d.items()
                  if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
        for k, v in simple.items():
            out.append(f"{json.dumps(str(k))} = {_toml_scalar(v)}")
        for k, v in d.items():
            if k in simple:
                continue
            name = f"{prefix}{json.dumps(str(k))}"
            if isinstance(v, dict):
                out.append(f"\n[{name}]")
                table(v, name + ".")
            else:
                for item in v:
                    out.append(f"\n[[{name}]]")
                    table(item, name + ".")

    table(doc, "")
    return "\n".join(out) + "\n"


def text_damage(rng, data: bytes):
    """Text-level damage: a line cut, duplicated or deleted, a character replaced, non-UTF-8 bytes."""
    lines = data.split(b"\n")
    i = rng.randrange(len(lines))
    op = rng.randrange(5)
    if op == 0:
        lines[i] = lines[i][: rng.randrange(len(lines[i]) + 1)]
    elif op == 1:
        lines.insert(i, lines[i])
    elif op == 2:
        del lines[i]
    elif op == 3 and lines[i]:
        j = rng.randrange(len(lines[i]))
        lines[i] = lines[i][:j] + rng.choice((b"=", b"[", b"]", b'"', b"\xff", b"\x00", b"#", b"{")) + lines[i][j + 1:]
    else:
        return byte_damage(rng, data)
    return b"\n".join(lines), f"text line {i}: op {op}"
