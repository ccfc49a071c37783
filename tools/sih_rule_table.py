"""Which SIH_* parameters describe the vehicle, per log, by px4mix.sih's rule: gap's kind (classify_physics) and
fit's stated / drag-stated keys (VehicleDescription), which follow the same rule (Markdown table on stdout).

    python tools/sih_rule_table.py [LOG ...]      (default: every real log in ../shared/logs)
"""

from __future__ import annotations

import argparse
import logging
import sys
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LOGS = REPO.parent / "shared" / "logs"
KEYS = ("SIH_MASS", "SIH_T_MAX", "SIH_T_TAU", "SIH_IXX", "SIH_KDV", "SIH_KDW")


def row(path: Path) -> str:
    from px4mix.errors import Px4mixError
    from px4mix.gap.nominal import classify_physics
    from px4mix.logs import read_log
    from px4mix.vehicle import vehicle_from_params

    name = path.relative_to(LOGS) if path.is_relative_to(LOGS) else path.name
    try:
        fl = read_log(path, mapping="acsl" if path.suffix == ".log" else None)
        m = fl.meta
        kind, why = classify_physics(dict(m.params), m.hardware, m.source_format, m.autopilot_version)
        v = vehicle_from_params(dict(m.params), name="x", origin=str(path))
    except Px4mixError as e:
        return f"| {name} | unreadable: {str(e)[:60]} | | | | |"
    short = lambda ks: ",".join(k[4:] for k in ks) or "-"  # noqa: E731
    p = m.params
    return (f"| {name} | {p.get('SYS_HITL', '-')} / {p.get('SYS_AUTOSTART', '-')} | {m.hardware} | {kind.value} | "
            f"{short([k for k in KEYS if v.stated(k)])} | {short([k for k in ('SIH_KDV', 'SIH_KDW') if v.drag_stated(k)])} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    warnings.simplefilter("ignore")
    paths = args.logs or sorted(p for p in LOGS.rglob("*") if p.is_file() and p.suffix.lower() != ".md")
    print("| log | SYS_HITL / SYS_AUTOSTART | hardware | gap: physics | fit: stated | fit: drag stated |")
    print("|---|---|---|---|---|---|")
    for p in paths:
        print(row(p))
    return 0


if __name__ == "__main__":
    sys.exit(main())
