"""`px4mix inspect LOG [--json]` and `px4mix convert LOG --to csv|parquet [--rate HZ] [--out PATH]`."""

from __future__ import annotations

import contextlib
import json
import sys
import warnings
from pathlib import Path

from px4mix.commands import add_mapping_option


@contextlib.contextmanager
def _one_line_warnings(command: str):
    """Library warnings (damaged files, sorted time stamps) as one stderr line each, after the command ran."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                print(f"px4mix {command}: warning: {w.message}", file=sys.stderr)


def _inspect(args) -> int:
    from px4mix.logs import read_log
    from px4mix.logs.inspect import format_inspect, inspect_log

    with _one_line_warnings("inspect"):
        report = inspect_log(read_log(args.log, fmt=args.format, mapping=args.mapping))
    print(json.dumps(report, indent=2) if args.json else format_inspect(report))
    return 0


def _convert(args) -> int:
    from px4mix.logs import read_log
    from px4mix.logs.convert import convert_log

    with _one_line_warnings("convert"):
        log = read_log(args.log, fmt=args.format, mapping=args.mapping)
    out = Path(args.out) if args.out else Path.cwd() / f"{Path(args.log).stem}.{args.to}"
    res = convert_log(log, out, to=args.to, rate_hz=args.rate, max_gap_s=args.max_gap)
    gaps = f", {res.gaps} gaps left empty" if args.rate else ""
    print(f"wrote {res.path} ({res.rows} rows x {res.columns} columns{gaps})")
    return 0


def _common(p) -> None:
    p.add_argument("log", help="flight log: ULog (.ulg), MAVLink tlog, ArduPilot DataFlash (.bin) or CSV")
    p.add_argument("--format", choices=("ulog", "tlog", "dataflash", "csv"), default=None,
                   help="override format detection")
    add_mapping_option(p)


def register(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a flight log: vehicle, signals, flight, what it can serve")
    _common(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_inspect)

    p = sub.add_parser("convert", help="write a flight log as canonical CSV or Parquet")
    _common(p)
    p.add_argument("--to", choices=("csv", "parquet"), required=True, help="output format")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="resample every signal onto a uniform grid (default: each sample at its own time)")
    p.add_argument("--max-gap", type=float, default=0.25, metavar="S",
                   help="with --rate: never interpolate across gaps longer than this (s) or 3 sample periods")
    p.add_argument("--out", default=None, metavar="PATH", help="output file (default: ./<log name>.<format>)")
    p.set_defaults(func=_convert)
