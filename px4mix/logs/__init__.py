"""Readers: every supported log format into one FlightLog.

``read_log`` sniffs the format from the file's first bytes (never from its name alone), dispatches to the
format's reader, then runs flight segmentation. Generic parsing (pyulog, pymavlink) stays in each reader;
autopilot meaning (PX4 topics, ArduPilot messages) is mapped to canonical signals there.
"""

from __future__ import annotations

from pathlib import Path

from px4mix.errors import InputFileError, LogFormatError
from px4mix.flightlog import FlightLog

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
MAVLINK_STX = (0xFE, 0xFD)
FORMATS = ("ulog", "tlog", "dataflash", "csv")

_KNOWN_FOREIGN = {
    b"\x89PNG": "a PNG image",
    b"\xff\xd8\xff": "a JPEG image",
    b"PK\x03\x04": "a ZIP archive",
    b"%PDF": "a PDF document",
    b"\x1f\x8b": "a gzip archive",
    b"PAR1": "a Parquet file",
}


def check_input_file(path: str | Path) -> Path:
    """Fail with one clear line if ``path`` is not a readable, non-empty regular file."""
    path = Path(path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file")
    if path.is_dir():
        raise InputFileError(f"{path}: is a directory, expected a log file")
    try:
        size = path.stat().st_size
        with path.open("rb"):
            pass
    except OSError as e:
        raise InputFileError(f"{path}: cannot read: {e.strerror}") from None
    if size == 0:
        raise LogFormatError(f"{path}: file is empty")
    return path


def detect_format(path: str | Path) -> str:
    path = check_input_file(path)
    with path.open("rb") as f:
        head = f.read(4096)
    if head.startswith(ULOG_MAGIC[:4]):
        if not head.startswith(ULOG_MAGIC[:7]) and len(head) >= 7:
            raise LogFormatError(f"{path}: ULog magic found but the header is damaged")
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    for magic, what in _KNOWN_FOREIGN.items():
        if head.startswith(magic):
            raise LogFormatError(f"{path}: this is {what}, not a flight log (ULog, tlog, DataFlash or CSV)")
    if len(head) >= 9 and head[8] in MAVLINK_STX:
        return "tlog"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is not None and ("," in text or "\t" in text or " " in text):
        return "csv"
    raise LogFormatError(f"{path}: unrecognised format (not ULog, MAVLink tlog, ArduPilot DataFlash or CSV)")


def read_log(path: str | Path, *, fmt: str | None = None, mapping: str | Path | None = None, **options) -> FlightLog:
    """Read any supported log into a FlightLog. ``fmt`` overrides detection; ``mapping`` is a CSV column map."""
    path = check_input_file(path)
    fmt = fmt or ("csv" if mapping is not None else detect_format(path))
    if fmt == "ulog":
        from px4mix.logs.ulog.reader import read_ulog as reader
    elif fmt == "tlog":
        from px4mix.logs.tlog.reader import read_tlog as reader
    elif fmt == "dataflash":
        from px4mix.logs.dataflash.reader import read_dataflash as reader
    elif fmt == "csv":
        from px4mix.logs.csv.reader import read_csv_log

        return read_csv_log(path, mapping=mapping, **options)
    else:
        raise LogFormatError(f"{path}: unknown format '{fmt}' (one of {', '.join(FORMATS)})")
    return reader(path, **options)
