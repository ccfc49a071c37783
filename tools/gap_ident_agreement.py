"""How gap's timing verdicts and ident's rate-plant evidence (`gap --ident-evidence`) compare with the truth.

    nice -n 5 python tools/gap_ident_agreement.py --n 24 --seed 52 [--out rows.jsonl]

Flights: tools/ident_coverage.py's RotorPy flights (60 s random missions, SE3 gains kp_att 60 / kd_att 16,
250 Hz, a motor time constant drawn in 20-80 ms against the logged 50 ms, an actuator delay drawn in 0-30 ms,
inertia x0.6-1.6 per axis; cached by the generator). Truth: the delay is an effect when it holds the command back
at least one control step; the motor lag is when |tau - nominal| >= 10 ms (under 5 ms: absent; between: left
out as marginal). Per effect: how often gap names it rightly, how often ident's evidence is right, and who is
right where they disagree.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def flight_rows(n: int, seed: int, work: Path):
    from px4mix.gap.diagnose import diagnose_gap
    from px4mix.gap.ident_evidence import timing_evidence
    from px4mix.logs import read_log
    from tools.ident_coverage import _rotorpy_flight, flight_draws

    for i, tau, delay, scale in flight_draws(n, seed, inertia_min=0.6, inertia_max=1.6):
        path = work / f"f{i}.ulg"
        _rotorpy_flight(path, tau, delay, seed * 1000 + i, 60.0, 16.0, 60.0, scale)
        flog = read_log(path)
        c0 = time.process_time()
        r = diagnose_gap(flog, None, n_boot=100, seed=0)
        c1 = time.process_time()
        ev = timing_evidence(flog, r)
        v = r["verdict"]
        yield {"flight": i, "tau_s": tau, "delay_s": delay, "nominal_tau_s": r["nominal"]["motor_tau_s"],
               "alignment_s": r["nominal"]["timing_alignment_s"],
               "gap": [v["effect"]] + [a["effect"] for a in v.get("also", [])], "confidence": v["confidence"],
               "ident": {k: e["ident"] for k, e in ev["effects"].items()},
               "cpu_gap_s": round(c1 - c0, 2), "cpu_ident_s": round(time.process_time() - c1, 2)}


def truth(row: dict) -> dict:
    off = abs(row["tau_s"] - row["nominal_tau_s"])
    return {"actuator_delay": round(row["delay_s"] * 250.0) >= 1,
            "motor_lag": True if off >= 0.010 else False if off < 0.005 else None}


def score(rows: list[dict]) -> dict:
    out = {}
    for effect in ("actuator_delay", "motor_lag"):
        c = collections.Counter()
        for row in rows:
            t = truth(row)[effect]
            if t is None:
                c["marginal"] += 1
                continue
            gap = effect in row["gap"]
            ident = None if row["ident"][effect] == "cannot_tell" else row["ident"][effect] == "shows_it"
            c["present" if t else "absent"] += 1
            c["gap_right"] += gap == t
            c["ident_cannot_tell"] += ident is None
            c["ident_right"] += ident == t
            if ident is not None and ident != gap:
                c["disagree"] += 1
                c["disagree_ident_right"] += ident == t
        out[effect] = dict(c)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--seed", type=int, default=52)
    ap.add_argument("--out", type=Path, help="write one JSON row per flight here")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import tempfile

    from tqdm import tqdm

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for row in tqdm(flight_rows(args.n, args.seed, Path(tmp)), total=args.n, desc="flights", unit="flight"):
            rows.append(row)
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print(json.dumps(score(rows), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
