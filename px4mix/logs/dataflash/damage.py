"""DataFlash damage the pymavlink indexer leaves to its callers: FMT records that cannot describe their
messages, gaps between messages, a cut last message. Each finding is one line naming a byte offset."""

from __future__ import annotations

import contextlib
import re
import struct
import tempfile
from pathlib import Path

import numpy as np

from px4mix.errors import LogFormatError
from px4mix.flightlog import LogMetadata


def text(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("utf-8", "replace")


_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
# Fields a message must have (numeric unless listed in _TEXT_FIELDS) for its mapping in the module docstring
REQUIRED_FIELDS = {
    "PARM": ("Name", "Value"), "MSG": ("Message",), "MODE": ("ModeNum",), "EV": ("Id",), "ARM": ("ArmState",),
    "IMU": ("AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"), "ATT": ("Roll", "Pitch", "Yaw"),
    **{ekf: ("PN", "PE", "PD", "VN", "VE", "VD") for ekf in ("EKF1", "NKF1", "XKF1")},
    "POS": ("Lat", "Lng", "Alt"), "ESC": ("Instance",),
}
_TEXT_FIELDS = {"Name", "Message"}
_FMT_RECORD = struct.Struct("<BB4s16s64s")  # FMT body: Type, Length, Name, Format, Columns (89 bytes with header)


def _one_line(message) -> str:
    return " ".join(str(message).split())


def _binary_reader(DFReader, filename: str):
    """pymavlink's DFReader_binary(filename); where its constructor fails on a broken log, the file and map it had
    opened are closed here (pymavlink leaves them to the garbage collector, with a ResourceWarning)."""
    reader = DFReader.DFReader_binary.__new__(DFReader.DFReader_binary)
    try:
        reader.__init__(filename, zero_time_base=False)
    except BaseException:
        for name in ("data_map", "filehandle"):
            with contextlib.suppress(AttributeError, BufferError):  # not opened yet / still viewed: left to the GC
                getattr(reader, name).close()
        raise
    return reader


def open_reader(path: Path, DFReader):
    """pymavlink's reader, and damage found opening it. What pymavlink cannot get past is taken out of a private
    temporary copy (the input is never modified), so only the damaged part is lost:
    - an FMT record with a Length under the 3-byte message header: pymavlink's parser steps back to the same
      header and loops for ever in ``init_clock`` (found before pymavlink sees the file);
    - a message header of a type no FMT record defines (a flipped type byte, or a type whose FMT was taken out):
      pymavlink's C indexer stops there and the rest of the log was lost (found when its index ends early);
    - an FMT record whose Length does not match its fields: pymavlink fails to unpack each of its messages and
      its ``recv_match`` in ``init_clock`` walked on from every one (quadratic: 122,000 parses for the 491 PARM of
      a 20 kB log). Its Format becomes filler of that Length, so pymavlink frames the messages; the type keeps the
      original problem for ``format_problem`` and is skipped as before;
    - an FMT record with a format char pymavlink does not know: it fails on the whole file (its Format is
      blanked, so that type is skipped by ``format_problem``)."""
    import mmap

    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as view:
        walked = walk_messages(view) if _fmt_candidates(view) else None
    first, reader = None, None
    if walked is None:
        try:
            reader = _binary_reader(DFReader, str(path))
        except Exception as e:  # pymavlink raises bare errors on broken FMT records
            first = f"{path}: DataFlash log unreadable: {type(e).__name__}: {_one_line(e)}"
        else:
            if not _index_ends_early(reader):
                return reader, []
            reader.close()  # its index is as large as the decoded data: not kept while the file is walked
    data = bytearray(path.read_bytes())
    bad = _unparseable_fmt_records(data) if first is not None or walked is not None else []
    short, undefined, missized = walked if walked is not None else walk_messages(data)
    if reader is not None and not (undefined or short or missized):  # the index ended at something else
        del data
        return _binary_reader(DFReader, str(path)), []
    if first is not None and not (bad or short or undefined or missized):
        raise LogFormatError(first)
    damage = []
    for ofs, name, length in short:
        data[ofs : ofs + 2] = bytes(2)  # no message header here any more: pymavlink skips the record's bytes
        damage.append(f"corrupt FMT record for {name} at byte offset {ofs}: length {length} is under the 3-byte "
                      "message header; its messages not read")
    for ofs, _, _ in missized:  # filler of its Length, and no column names (pymavlink looks up TimeUS etc. by name)
        data[ofs + 9 : ofs + 25] = _filler_format(data[ofs + 4] - 3).ljust(16, b"\0")
        data[ofs + 25 : ofs + 89] = bytes(64)
    for ofs in undefined:
        data[ofs : ofs + 2] = bytes(2)
    if undefined:
        types = sorted({data[o + 2] for o in undefined})
        damage.append(f"corrupt data: {len(undefined)} message header(s) of a type no FMT record defines "
                      f"({', '.join(map(str, types[:5]))}{' ...' if len(types) > 5 else ''}), first at byte "
                      f"offset {undefined[0]}: skipped, the messages after them read")
    for ofs, name, problem in bad:
        data[ofs + 9 : ofs + 25] = bytes(16)  # Format: empty, which format_problem then rejects
        damage.append(f"corrupt FMT record for {name} at byte offset {ofs}: {problem}; its messages not read")
    with tempfile.NamedTemporaryFile(prefix="px4mix-df-", suffix=".bin") as tmp:
        tmp.write(data)
        tmp.flush()
        del data
        try:
            reader = _binary_reader(DFReader, tmp.name)  # maps the file: unlinking is safe
        except Exception as e:
            what = f"{type(e).__name__}: {_one_line(e)}"
            skipped = damage[0] if damage else f"corrupt FMT record at byte offset {missized[0][0]}: {missized[0][2]}"
            if first is None:
                raise LogFormatError(f"{path}: DataFlash log unreadable after skipping damage ({skipped}): "
                                     f"{what}") from None
            raise LogFormatError(f"{first} (and after skipping {len(damage) + len(missized)} damaged parts: "
                                 f"{what})") from None
    for ofs, _, problem in missized:
        tid = reader.data_map[ofs + 3]
        if tid in reader.formats and fmt_offset(reader, tid) == ofs:  # the definition pymavlink kept
            reader.formats[tid].px4mix_problem = problem
    return reader, damage


def _filler_format(nbytes: int) -> bytes:
    """Format chars (64/16/4/1-byte fields) that take exactly ``nbytes``: at most 12 chars for 252 bytes."""
    out = b""
    for ch, k in ((b"Z", 64), (b"N", 16), (b"n", 4), (b"B", 1)):
        q, nbytes = divmod(nbytes, k)
        out += ch * q
    return out


def _index_ends_early(reader) -> bool:
    """Whether a message header follows the last message pymavlink's index holds (its C indexer stops at a
    header of an undefined type)."""
    end = max((int(offs[-1]) + reader.formats[k].len for k, offs in enumerate(reader.offsets)
               if len(offs) and k in reader.formats), default=0)
    return reader.data_map.find(b"\xa3\x95", end) >= 0


def _fmt_offsets(data) -> list[int]:
    """Byte offsets of the FMT records pymavlink's indexer finds (its framing, so a 0xA3 0x95 0x80 inside another
    message's payload is not taken for one)."""
    from pymavlink import dfindexer

    if dfindexer.available:
        return list(dfindexer.build_offsets(memoryview(data), 0x80, 89, 3, 4, 0xA3, 0x95)[0x80])
    return [m.start() for m in re.finditer(rb"\xa3\x95\x80", data)]


def _label(name: bytes) -> str:
    label = text(name)
    return label if _COLUMN_NAME.fullmatch(label) else repr(label)


def _fmt_candidates(data) -> bool:
    """Cheap pre-check: some 0xA3 0x95 0x80 FMT header has a Length under 3, or one that its fields do not take."""
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    n = len(data)
    for m in re.finditer(rb"\xa3\x95\x80", data):
        if m.start() + 89 <= n:
            _, flen, _, fmt, _ = _FMT_RECORD.unpack_from(data, m.start() + 3)
            chars = fmt.split(b"\0", 1)[0].decode("latin-1")
            if flen < 3 or (all(c in FORMAT_TO_STRUCT for c in chars) and _struct_size(chars) != flen - 3):
                return True
    return False


def _struct_size(chars: str) -> int:
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    return struct.calcsize("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in chars))


def walk_messages(data) -> tuple[list[tuple[int, str, int]], list[int], list[tuple[int, str, str]]]:
    """The messages as pymavlink's Python parser frames them (header sync, each type's length as its FMT record
    says, a body its struct cannot unpack skipped after the header), as if the damage found were taken out.
    Returns the FMT records with a length under the 3-byte header (offset, name, length), the offsets of
    message headers of a type no FMT record defined (yet) where a message could start, and the FMT records whose
    Length their fields do not take (offset, name, ``format_problem``'s text), framed as if given filler."""
    from types import SimpleNamespace

    from pymavlink.DFReader import FORMAT_TO_STRUCT

    n = len(data)
    lens, sizes = {0x80: 89}, {0x80: 86}  # type -> message length, and the size its struct unpacks
    short, undefined, missized, o = [], [], [], 0
    while o + 3 <= n:
        t = data[o + 2]
        if data[o] != 0xA3 or data[o + 1] != 0x95 or t not in lens:
            if data[o] == 0xA3 and data[o + 1] == 0x95:
                undefined.append(o)
            o = data.find(b"\xa3\x95", o + 1)
            if o < 0:
                break
            continue
        length = lens[t]
        if o + length > n:
            break
        if sizes[t] != length - 3:  # pymavlink: "Failed to parse", then on after the header
            o += 3
            continue
        if t == 0x80:
            ftype, flen, name, fmt, _ = _FMT_RECORD.unpack_from(data, o + 3)
            if flen < 3:
                short.append((o, _label(name), flen))
                o += 1  # its header is taken out: resynchronise inside it, as pymavlink will
                continue
            chars = fmt.split(b"\0", 1)[0].decode("latin-1")
            known = all(c in FORMAT_TO_STRUCT for c in chars)  # else its Format is blanked (open_reader)
            lens[ftype] = flen
            sizes[ftype] = _struct_size(chars) if known else 0
            if known and sizes[ftype] != flen - 3:
                cols = text(bytes(data[o + 25: o + 89])).split(",")
                problem = format_problem(SimpleNamespace(format=chars, columns=[] if cols == [""] else cols,
                                                         len=flen))
                missized.append((o, _label(name), problem))
                sizes[ftype] = flen - 3  # open_reader gives it filler of that length
        o += length
    return short, undefined, missized


def _unparseable_fmt_records(data: bytearray) -> list[tuple[int, str, str]]:
    """(offset, name, problem) of FMT records pymavlink cannot construct a format from."""
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    out = []
    for ofs in _fmt_offsets(data):
        if ofs + 89 > len(data):
            continue
        _, _, name, fmt, _ = _FMT_RECORD.unpack_from(data, ofs + 3)
        chars = fmt.split(b"\0", 1)[0].decode("latin-1")
        unknown = [c for c in chars if c not in FORMAT_TO_STRUCT]
        if unknown:
            out.append((int(ofs), _label(name), f"unsupported format char {unknown[0]!r}"))
    return out


def find_gaps(reader, meta: LogMetadata) -> list[str]:
    """Damage found in the message index: gaps between consecutive messages, a cut last message."""
    starts, lens, types = [], [], []
    for k, offs in enumerate(reader.offsets):
        if len(offs) and k in reader.formats:
            starts.append(np.asarray(offs, dtype=np.int64))
            lens.append(np.full(len(offs), reader.formats[k].len, dtype=np.int64))
            types.append(np.full(len(offs), k, dtype=np.int64))
    if not starts:
        raise LogFormatError(f"{meta.path}: no DataFlash messages found")
    s = np.concatenate(starts)
    order = np.argsort(s, kind="stable")
    s, ln, ty = s[order], np.concatenate(lens)[order], np.concatenate(types)[order]
    e = s + ln
    found = []
    if s[0] > 0:
        found.append(f"corrupt data: {s[0]} bytes before the first message header at byte offset 0")
    for j in np.flatnonzero(s[1:] > e[:-1]):
        found.append(f"corrupt data: skipped {s[j + 1] - e[j]} bytes at byte offset {e[j]}")
    size = reader.data_len
    if e[-1] > size:
        name = reader.formats[int(ty[-1])].name
        name = name if _COLUMN_NAME.fullmatch(name) else repr(name)
        found.append(f"truncated mid-message: {name} at byte offset {s[-1]} needs {ln[-1]} bytes, "
                     f"{size - s[-1]} present; read up to byte offset {s[-1]}")
    elif e[-1] < size:
        found.append(f"trailing garbage: {size - e[-1]} bytes from byte offset {e[-1]} are not a message")
    return found


NP_CODES = {"b": "i1", "B": "u1", "e": "f2", "h": "i2", "H": "u2", "i": "i4", "I": "u4", "f": "f4", "d": "f8",
             "q": "i8", "Q": "u8", "4s": "S4", "16s": "S16", "64s": "S64"}


def format_problem(fmt) -> str | None:
    """Why a parsed FMT record cannot describe its messages (None if it can): the checks pymavlink skips."""
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    if getattr(fmt, "px4mix_problem", None):  # its Format was replaced by filler (open_reader): the original's
        return fmt.px4mix_problem
    chars = list(fmt.format)
    if not chars or not fmt.columns:
        return "no fields"
    if len(chars) != len(fmt.columns):
        return f"{len(chars)} format chars for {len(fmt.columns)} columns"
    bad = [c for c in fmt.columns if not _COLUMN_NAME.fullmatch(c)]
    if bad:
        return f"bad column name {bad[0]!r}"
    if len(set(fmt.columns)) != len(fmt.columns):
        return "duplicate column names"
    if any(ch not in FORMAT_TO_STRUCT or FORMAT_TO_STRUCT[ch][0] not in NP_CODES for ch in chars):
        return f"unsupported format {fmt.format!r}"
    size = 3 + struct.calcsize("<" + "".join(FORMAT_TO_STRUCT[ch][0] for ch in chars))
    if size != fmt.len:
        return f"length {fmt.len} but its fields {fmt.format!r} take {size} bytes"
    return None


def fmt_offset(reader, tid: int) -> int | None:
    """Byte offset of the FMT record that (last) defined message type ``tid``."""
    offs = [o for o in reader.offsets[0x80] if o + 3 < reader.data_len and reader.data_map[o + 3] == tid]
    return offs[-1] if offs else None


def fields_missing(name: str, fmt) -> list[str]:
    """Fields the mapping of message ``name`` needs that ``fmt`` lacks (or has with the wrong kind)."""
    kinds = dict(zip(fmt.columns, fmt.format))
    text = set("nNZ")
    missing = [f for f in REQUIRED_FIELDS.get(name, ()) if f not in kinds or (f in _TEXT_FIELDS) != (kinds[f] in text)]
    missing += [f"numeric {t}" for t in ("TimeUS", "TimeMS") if kinds.get(t, "Q") in text]
    if name == "RCOU" and not any(re.fullmatch(r"(C|Ch)\d+", c) and k not in text for c, k in kinds.items()):
        missing.append("C1..")
    return missing
