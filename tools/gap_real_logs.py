#!/usr/bin/env python3
"""What `px4mix gap` supports on every real log in ../shared/logs, and its verdict where it gives one (issue 11 A).

    python tools/gap_real_logs.py [--boot 100] [--json OUT]

Per log: inspect's supports.gap (the same decision gap takes), the mode (full_rate / averaged), the physics
source (PX4 SIH / real vehicle), the identified nominal terms (thrust-to-weight, linear drag as a nuisance term),
the verdict and the effect's summary, and the time taken. Prints a Markdown table for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LOGS = REPO.parent / "shared" / "logs"
MAPPING_BY_DIR = {"acsl": "acsl"}


def row(path: Path, boot: int) -> dict:
    from px4mix.gap import diagnose_gap
    from px4mix.logs import read_log
    from px4mix.logs.inspect import inspect_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flog = read_log(path, mapping=MAPPING_BY_DIR.get(path.parent.name)) if path.parent.name in MAPPING_BY_DIR \
            else read_log(path)
        sup = inspect_log(flog)["supports"]["gap"]
        t0 = time.perf_counter()
        r = diagnose_gap(flog, n_boot=boot)
        dt = time.perf_counter() - t0
    v = r["verdict"]
    nom = r.get("nominal") or {}
    ident = {i["name"]: i["value"] for i in nom.get("identified", [])}
    eff = next((e for e in r.get("effects", []) if e["name"] == v.get("leading", v["effect"])), None)
    return {"log": f"{path.parent.name}/{path.name}", "supported": sup["supported"], "agrees": sup["supported"] == v["supported"],
            "mode": sup.get("mode"), "physics": sup.get("physics"), "missing": sup["missing"],
            "t_max_over_mass": ident.get("SIH_T_MAX/SIH_MASS"),
            "drag_k_over_m": next((i["value"] for i in nom.get("nuisance", []) if "linear body drag" in i["name"]), None),
            "angular_drag": next((i["value"] for i in nom.get("nuisance", []) if "angular drag" in i["name"]), None),
            "verdict": v["effect"], "motor": v.get("motor"), "confidence": v["confidence"],
            "summary": eff.get("summary") if eff else None,
            "heldout": eff.get("heldout_reduction") if eff else None, "seconds": dt}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--boot", type=int, default=100)
    p.add_argument("--json", dest="json_out")
    a = p.parse_args(argv)
    files = sorted(f for f in LOGS.rglob("*") if f.is_file() and f.suffix.lower() in (".ulg", ".bin", ".tlog", ".log"))
    rows = []
    for f in files:
        try:
            rows.append(row(f, a.boot))
        except Exception as e:  # a reader failure is reported, not fatal for the table
            rows.append({"log": f"{f.parent.name}/{f.name}", "error": f"{type(e).__name__}: {e}"})
    print("| log | gap | mode | physics | T_max/m (1/rotor) | drag K/m (1/s) | verdict | held-out | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['log']} | reader error: {r['error'][:80]} | | | | | | | |")
            continue
        f = lambda x, fmt: "" if x is None else format(x, fmt)  # noqa: E731
        gap = "yes" if r["supported"] else "no: " + "; ".join(r["missing"])[:140]
        verdict = (f"{r['verdict']}" + (f" motor {r['motor']}" if r["motor"] is not None else "")
                   + f" ({r['confidence']:.2f})" + (f": {r['summary']}" if r["summary"] and r["verdict"] != "none" else "")) \
            if r["supported"] else "-"
        print(f"| {r['log']} | {gap} | {r['mode'] or ''} | {r['physics'] or ''} | {f(r['t_max_over_mass'], '.2f')} | "
              f"{f(r['drag_k_over_m'], '.3f')} | {verdict} | {f(r['heldout'], '.2f')} | {r['seconds']:.1f} |")
    bad = [r["log"] for r in rows if "error" not in r and not r["agrees"]]
    print(f"\ninspect supports.gap == gap outcome on {len(rows) - len(bad)}/{len(rows)} logs" + (f"; differs: {bad}" if bad else ""))
    if a.json_out:
        Path(a.json_out).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
