"""px4mix command line: thin wrappers over library functions, one module per area in px4mix.commands.

Errors that px4mix raises on purpose become one line on stderr and the exit code of their class
(see px4mix.errors); any other exception is an internal error (exit 1). ``--debug`` shows tracebacks.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from px4mix import __version__
from px4mix.errors import Px4mixError

# Each module defines register(subparsers); its parsers set `func` to a callable taking the parsed args
# and returning an exit code.
COMMAND_MODULES = [  # in the order of the data path; help lists them so
    "px4mix.commands.demo",
    "px4mix.commands.logs",
    "px4mix.commands.sim",
    "px4mix.commands.fit",
    "px4mix.commands.export",
    "px4mix.commands.mavlink",
    "px4mix.commands.gap",
    "px4mix.commands.fleet",
    "px4mix.commands.ident",
]

# Every command with its module and one-line help, so `px4mix --help` and `px4mix CMD ...` import only the module of
# the command that runs (a command module may import torch, pymavlink, ...; `--help` answers without them).
# tests/test_cli.py checks this table against what the modules register.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("px4mix.commands.demo", "run the end-to-end demo on a bundled default"),
    "inspect": ("px4mix.commands.logs", "summarise a flight log: vehicle, signals, flight, what it can serve"),
    "convert": ("px4mix.commands.logs", "write a flight log as canonical CSV or Parquet"),
    "sim": ("px4mix.commands.sim", "simulate a flight and write a PX4 ULog (+ truth sidecar, optional tlog)"),
    "sim-batch": ("px4mix.commands.sim", "simulate many randomised flights across worker processes"),
    "fit": ("px4mix.commands.fit",
            "fit motor mixers (sqrt baseline, feature variants, neural mixer) from flight logs"),
    "evaluate": ("px4mix.commands.fit", "metrics of a saved mixer model on logs"),
    "export": ("px4mix.commands.export", "export a fitted mixer as fixed-point C (+ integer reference, ONNX)"),
    "verify": ("px4mix.commands.export", "verify an export: host bit-exactness, accuracy, Cortex-M cost"),
    "serve": ("px4mix.commands.mavlink", "serve the simulated vehicle over MAVLink (UDP, PX4 SITL ports, 127.0.0.1)"),
    "loopback-test": ("px4mix.commands.mavlink",
                      "fly the standard mission with PX4's mixer, the float model and the exported C over MAVLink; "
                      "pass/fail against tolerances"),
    "gap": ("px4mix.commands.gap",
            "diagnose the sim-to-real gap: where, which unmodelled effects (a primary plus secondaries, each with its "
            "share), how far it shrinks; motors are PX4's 1-based Motor N"),
    "fleet": ("px4mix.commands.fleet", "fleet scale: scan thousands of logs, per-vehicle trends, alerts, HTML report"),
    "ident": ("px4mix.commands.ident", "identify attitude dynamics (ARX, ARMAX, NARX) from logs; --against locates the "
              "sim-to-real gap in the dynamics"),
}

log = logging.getLogger("px4mix")


def _chosen_command(argv: list[str]) -> str | None:
    """The subcommand in argv: the first word that is not an option (px4mix's own options take no values)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command: str | None = None, *, every_module: bool = False) -> argparse.ArgumentParser:
    """The CLI parser. Only the module of ``command`` is imported (all with ``every_module``); every other command
    gets a placeholder with its help line, enough for the command list and for argparse to reject typos."""
    parser = argparse.ArgumentParser(
        prog="px4mix",
        description="Learned motor mixers for PX4 multicopters: logs in, mixers fitted, firmware exported, "
        "flown over MAVLink, sim-to-real gap diagnosed.",
        epilog="exit codes: 0 ok, 1 internal error, 2 usage, 3 input missing/unreadable, 4 corrupt or unsupported "
        "file, 5 data cannot support the operation, 6 invalid parameters, 7 verification failed, 8 export failed",
    )
    parser.add_argument("--version", action="version", version=f"px4mix {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    in_table = {module for module, _ in COMMANDS.values()}
    wanted = COMMANDS.get(command, (None, ""))[0]
    for module in COMMAND_MODULES:
        if every_module or module == wanted or module not in in_table:  # a module missing from COMMANDS loads eagerly
            importlib.import_module(module).register(sub)
        else:
            for name, (owner, help_line) in COMMANDS.items():
                if owner == module:
                    sub.add_parser(name, help=help_line, add_help=False)
    return parser


# glibc mallopt(3) parameters
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's upper limit on 64-bit
TRIM_THRESHOLD_BYTES = 1 << 30


def keep_freed_memory_in_heap() -> bool:
    """Serve numpy's large temporaries from the heap and keep freed memory there (glibc only; else a no-op).

    By default glibc maps every allocation above 128 kB afresh and unmaps it on free, so each large temporary
    costs page faults on first touch; its threshold adapts only after frees, which a short process never
    amortises. A 3-minute `gap` run took 244k faults and 1.3 s of system time, 77k and 0.6 s with this (wall
    8.2 -> 7.1 s, peak RSS +4 MB; BENCHMARKS.md "CLI start-up"). Set for the command-line process only, not on
    import: a library does not change its host's allocator."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
                    and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False


def run() -> int:
    """The `px4mix` program (console script and ``python -m px4mix``)."""
    keep_freed_memory_in_heap()
    return main()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_chosen_command(argv))
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s", stream=sys.stderr, force=True)
    logging.captureWarnings(True)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except Px4mixError as e:
        if args.debug:
            raise
        print(f"px4mix {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:  # e.g. `px4mix inspect LOG | head`: the reader left, nothing is wrong
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"px4mix {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # an internal error: still one line unless --debug
        if args.debug:
            raise
        print(f"px4mix {args.command}: internal error: {type(e).__name__}: {e} (rerun with --debug)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
