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
    "px4mix.commands.ident",
]

log = logging.getLogger("px4mix")


def build_parser() -> argparse.ArgumentParser:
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
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
