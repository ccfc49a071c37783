"""CLI subcommands, one module per area; each exposes register(subparsers)."""


def add_mapping_option(parser) -> None:
    """``--mapping`` for every command that reads a log (the reader's error hints name it for foreign CSV/text)."""
    parser.add_argument("--mapping", default=None, metavar="TOML",
                        help="column mapping for CSV/text logs: a TOML file or a bundled name (e.g. acsl); "
                             "applied to the inputs detected as CSV/text")
