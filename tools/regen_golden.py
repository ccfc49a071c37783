#!/usr/bin/env python3
"""Regenerate the golden inspect summaries in tests/golden/ from the real logs in ../shared/logs/.

Every log file listed in ../shared/logs/SOURCES.md is read with px4mix.logs.read_log (foreign text logs with
their bundled mapping) and summarised with px4mix.logs.inspect.inspect_log. Each golden is
``tests/golden/<dir>__<file>.json`` = {"source", "origin", "license", "report"}; tests/golden/LICENSES.md
repeats every source's origin and license (SOURCES.md asks that each notice travel with derived output).
A log whose reader fails is reported and its golden left as it was.

    python tools/regen_golden.py [--check]      # --check: compare only, exit 1 when a golden differs
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from px4mix.io import atomic_write_text  # noqa: E402

LOGS = REPO.parent / "shared" / "logs"
GOLDEN = REPO / "tests" / "golden"
MAPPING_BY_DIR = {"acsl": "acsl"}  # foreign text logs: bundled mapping name per directory


def golden_name(rel: str) -> str:
    return rel.replace("/", "__") + ".json"


def sources() -> list[dict]:
    """Rows of the SOURCES.md table: file, origin, license."""
    rows = []
    for line in (LOGS / "SOURCES.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and "/" in cells[0] and (LOGS / cells[0]).is_file():
            rows.append({"file": cells[0], "origin": cells[1], "license": cells[2]})
    return rows


def report_for(rel: str) -> dict:
    from px4mix.logs import read_log
    from px4mix.logs.inspect import inspect_log

    path = LOGS / rel
    mapping = MAPPING_BY_DIR.get(Path(rel).parts[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_log(path, mapping=mapping) if mapping else read_log(path)
    report = inspect_log(log)
    # machine-independent: no absolute paths in the texts
    return json.loads(json.dumps(report).replace(str(LOGS), "<logs>"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the stored goldens, write nothing")
    args = ap.parse_args(argv)
    if not LOGS.is_dir():
        print(f"real logs not found at {LOGS}", file=sys.stderr)
        return 2
    rows, failed, differ = sources(), [], []
    for row in rows:
        rel = row["file"]
        try:
            doc = {"source": rel, "origin": row["origin"], "license": row["license"], "report": report_for(rel)}
        except Exception as e:  # a reader that cannot read its log yet: keep the old golden, say so
            failed.append(f"{rel}: {type(e).__name__}: {e}")
            continue
        text = json.dumps(doc, indent=2, sort_keys=False) + "\n"
        target = GOLDEN / golden_name(rel)
        if args.check:
            if not target.exists() or target.read_text(encoding="utf-8") != text:
                differ.append(rel)
        else:
            atomic_write_text(target, text)
            print(f"wrote {target.relative_to(REPO)}")
    if not args.check:
        lines = ["# Licenses of the golden summaries", "",
                 "Each golden JSON here is derived from a real log in ../shared/logs (see SOURCES.md there);",
                 "the log's origin and license notice travel with it (also inside each JSON).", "",
                 "| golden | source log | origin | license |", "|---|---|---|---|"]
        lines += [f"| {golden_name(r['file'])} | {r['file']} | {r['origin']} | {r['license']} |" for r in rows]
        atomic_write_text(GOLDEN / "LICENSES.md", "\n".join(lines) + "\n")
    for f in failed:
        print(f"not regenerated: {f}", file=sys.stderr)
    for d in differ:
        print(f"differs: {d}", file=sys.stderr)
    return 1 if (differ or (failed and args.check)) else 0


if __name__ == "__main__":
    raise SystemExit(main())
