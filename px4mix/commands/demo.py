"""`px4mix demo`: the main job end to end on a bundled default."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the end-to-end demo on a bundled default")
    p.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    p.set_defaults(func=run)


def run(args) -> int:
    raise NotImplementedError("demo is being built")
