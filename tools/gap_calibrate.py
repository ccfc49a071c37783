#!/usr/bin/env python3
"""Fit px4mix.gap.confidence's calibration on benchmark rows of one suite, check it on another (issue 11).

  python tools/gap_calibrate.py --fit A.json [A2.json ...] --check B.json [--ridge 1.0]

A.json / B.json: ``tools/gap_benchmark.py --json`` runs (rows carry the verdict's ``confidence_evidence``). The
logistic maps (effect verdicts and `none` verdicts apart) are fitted on the --fit rows only: flights that stayed
in control (max tilt <= 45 deg) and that the diagnoser gave a verdict on. It prints the coefficients to paste
into px4mix/gap/confidence.py and, on the --check rows (a suite generated with another seed: never used for
fitting), the reliability table and the expected calibration error of the raw bootstrap frequency, of the
shipped map and of the one just fitted. The verdict does not depend on the confidence, so recomputing the
confidence from the stored evidence gives exactly what ``px4mix gap`` would say with those coefficients.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def load_rows(paths: list[str]) -> list[dict]:
    """Rows with evidence, one verdict each (refused and out-of-control flights left out)."""
    rows = []
    for p in paths:
        for r in json.loads(Path(p).read_text())["rows"]:
            if r.get("confidence_evidence") and not r.get("lost_control") and r["parsed"].get("supported", True):
                rows.append(r)
    return rows


def is_none(r: dict) -> bool:
    return r["parsed"]["primary"] == "none"


def confidences(rows: list[dict], coef: dict) -> np.ndarray:
    from px4mix.gap.confidence import effect_design, none_design

    out = []
    for r in rows:
        f = r["confidence_evidence"]
        x, c = (none_design(f), coef["NONE"]) if is_none(r) else (effect_design(f), coef["EFFECT"])
        out.append(1.0 / (1.0 + np.exp(-float(np.dot(c, x)))))
    return np.array(out)


def fit(rows: list[dict], ridge: float = 1.0) -> dict:
    from px4mix.gap.calibration import fit_logistic
    from px4mix.gap.confidence import effect_design, none_design

    coef = {}
    for kind, design, sel in (("EFFECT", effect_design, [r for r in rows if not is_none(r)]),
                              ("NONE", none_design, [r for r in rows if is_none(r)])):
        X = np.array([design(r["confidence_evidence"]) for r in sel], dtype=float)
        y = np.array([r["score"]["top1"] for r in sel], dtype=float)
        if len(sel) < 3 or y.min() == y.max():
            # every verdict of this kind right (or wrong): a logistic fit would run to infinity; keep the slope
            # on the raw frequency at 1 and set the intercept to the Laplace-smoothed rate at the mean raw score
            rate = (y.sum() + 1.0) / (len(y) + 2.0)
            b = np.zeros(X.shape[1])
            b[1] = 1.0
            mean_logit = float(np.mean(X[:, 1])) if len(sel) else 0.0
            b[0] = np.log(rate / (1.0 - rate)) - mean_logit
        else:
            b = fit_logistic(X[:, 1:], y, ridge=ridge)
        coef[kind] = tuple(round(float(v), 3) for v in b)
        coef[f"{kind}_n"] = (len(sel), int(y.sum()))
    return coef


def table(conf: np.ndarray, right: np.ndarray) -> tuple[float, list[dict]]:
    from px4mix.gap.calibration import expected_calibration_error, reliability_table

    return expected_calibration_error(conf, right), reliability_table(conf, right)


def report(label: str, conf: np.ndarray, right: np.ndarray) -> str:
    ece, tab = table(conf, right)
    lines = [f"{label}: n {len(conf)}, ECE {ece:.3f}"]
    lines += [f"  [{b['lo']:.1f}, {b['hi']:.1f}) n {b['n']:3d}  mean confidence {b['mean_confidence']:.2f}  "
              f"right {b['accuracy']:.2f}" for b in tab if b["n"]]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fit", nargs="+", required=True, help="benchmark JSONs to fit on")
    p.add_argument("--check", nargs="*", default=[], help="benchmark JSONs to check on (another seed)")
    p.add_argument("--ridge", type=float, default=1.0)
    a = p.parse_args(argv)
    from px4mix.gap import confidence as C

    train = load_rows(a.fit)
    coef = fit(train, a.ridge)
    shipped = {"EFFECT": C.EFFECT_COEF, "NONE": C.NONE_COEF}
    print(f"fitted on {len(train)} rows of {', '.join(a.fit)} (effect verdicts n/right {coef['EFFECT_n']}, "
          f"none verdicts {coef['NONE_n']}):")
    print(f"EFFECT_COEF = {coef['EFFECT']}\nNONE_COEF = {coef['NONE']}")
    y = np.array([r["score"]["top1"] for r in train], dtype=bool)
    print(report("in-sample, fitted map", confidences(train, coef), y))
    if a.check:
        test = load_rows(a.check)
        y = np.array([r["score"]["top1"] for r in test], dtype=bool)
        raw = np.array([r["confidence_evidence"]["raw"] for r in test])
        print(report(f"check on {', '.join(a.check)}, raw bootstrap frequency", raw, y))
        print(report("check, shipped px4mix.gap.confidence", confidences(test, shipped), y))
        print(report("check, map just fitted", confidences(test, coef), y))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
