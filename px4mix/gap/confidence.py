"""Confidence that means something: the verdict's raw evidence mapped to a probability of being right.

Raw evidence: the bootstrap selection frequency of the verdict (how often a block resample picks the same
answer; for `none`, how often no effect reaches the held-out threshold). It is over-confident when the nominal
model itself is off (every resample sees the same model error), so it is combined with three checks that the
issue names (a logistic model whose coefficients are fitted on RotorPy flights, data px4mix did not generate,
by tools/gap_calibrate.py, and checked on a suite of another seed, BENCHMARKS.md):
  - the fix makes the open-loop replay worse (velocity or rate RMSE on held-out windows goes up);
  - the effect's parameter sits at a grid edge (lag/delay grid end, onset within 2 s of the data's ends);
  - another effect explains the residual within noise of the verdict (held-out CIs overlap).
"""

from __future__ import annotations

import math

import numpy as np

# logistic coefficients on effect_design / none_design (fitted: CALIBRATION_SOURCE)
# Fitted by tools/gap_calibrate.py (ridge 1) on 71 RotorPy flights that stayed in control (tuning suites: seed 0
# `all`, seed 1 pairs/onset/clean; 55 effect verdicts, 2 wrong; 16 none verdicts, 3 wrong), never on the seed-2
# suite the benchmark reports (BENCHMARKS.md "gap benchmark: RotorPy (session 3)"). The replay and grid-edge
# penalties did not occur in those flights and fitted to 0: kept at the fixed values of the first version.
EFFECT_COEF = (1.467, 0.454, -1.5, -1.0, -0.684, 0.168, 0.068)
NONE_COEF = (1.239, 0.915, -0.015)
CALIBRATION_SOURCE = ("logistic map fitted on 71 RotorPy tuning flights (seeds 0/1), checked on the held-out "
                      "seed-2 suite (tools/gap_calibrate.py)")
RAW_CLIP = 0.005  # logit of a frequency of 0 or 1 is clipped here (a 200-resample bootstrap cannot say more)
# A `none` while some effect cuts the held-out residual by a significant amount (block-bootstrap 2.5 % bound at
# least this) too small to name: the flight carries something (RotorPy: a ground effect of +0.5 % at 3.4 R was
# called none at 0.99-1.00 before the timing alignment) and `none` is a coin toss, not a certainty. Not fitted:
# after the nominal's timing alignment no clean RotorPy flight of suites A and B (22) had a bound above 0.0 %.
SMALL_SIGNIFICANT_LO = 0.005
SMALL_SIGNIFICANT_CAP = 0.5


def _logit(p: float) -> float:
    p = min(max(p, RAW_CLIP), 1.0 - RAW_CLIP)
    return math.log(p / (1.0 - p))


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def effect_design(f: dict) -> list[float]:
    """[1, logit(raw), replay worse, grid edge, rival within noise, held-out lower bound, shrink of the set]."""
    return [1.0, _logit(f["raw"]), float(f["replay_worse"]), float(f["grid_edge"]), float(f["rival_within_noise"]),
            f["heldout_lo"], f["shrink"]]


def none_design(f: dict) -> list[float]:
    """[1, logit(raw), the best effect's held-out reduction] (just below the threshold: less sure of none)."""
    return [1.0, _logit(f["raw"]), f["best_heldout"]]


def features(verdict: dict, shrink: dict | None, scores: list, info: dict) -> dict:
    """The evidence the calibrated confidence uses, reported in the JSON."""
    rep = (shrink or {}).get("replay") or {}
    fr_v = (rep.get("vel_rmse_mps") or {}).get("fraction")
    fr_w = (rep.get("rate_rmse_radps") or {}).get("fraction")
    replay_worse = any(f is not None and np.isfinite(f) and f < -0.02 for f in (fr_v, fr_w))
    lead = verdict.get("leading", verdict["effect"])
    top = next((s for s in scores if s.name.value == lead), None)
    edge = False
    if top is not None:
        edge = any("edge" in str(ci.get("method", "")) for ci in top.param_ci.values() if isinstance(ci, dict))
    rival = False
    if top is not None:
        others = [s for s in scores if s is not top and s.heldout_reduction > 0]
        rival = any(s.ci[1] >= top.ci[0] and s.name.value not in {m["effect"] for m in verdict.get("also", [])}
                    for s in others)
    best = max(scores, key=lambda s: s.heldout_reduction) if scores else None
    fr = (shrink or {}).get("fraction")
    return {"raw": float(verdict["confidence"]), "replay_worse": bool(replay_worse), "grid_edge": bool(edge),
            "rival_within_noise": bool(rival),
            "heldout_lo": float(top.ci[0]) if top is not None else 0.0,
            "best_heldout": float(best.heldout_reduction) if best is not None else 0.0,
            "shrink": float(fr) if fr is not None and np.isfinite(fr) else 0.0}


def apply_confidence(verdict: dict, shrink: dict | None, scores: list, info: dict) -> None:
    """Replace ``verdict["confidence"]`` by the calibrated probability; keep the raw value and the evidence."""
    if verdict.get("supported") is False:
        return
    f = features(verdict, shrink, scores, info)
    if verdict["kind"] == "none":
        p = _sigmoid(float(np.dot(NONE_COEF, none_design(f))))
        small = [s for s in scores if s.ci[0] >= SMALL_SIGNIFICANT_LO]
        if small:
            p = min(p, SMALL_SIGNIFICANT_CAP)
            verdict["possible"] = [s.name.value for s in small]
            verdict["reason"] += ("; confidence capped: " + ", ".join(
                f"{s.name.value} cuts the held-out residual by {100 * s.heldout_reduction:.1f} % (CI "
                f"{100 * s.ci[0]:.1f}..{100 * s.ci[1]:.1f} %), significant but too small to name" for s in small))
    else:
        p = _sigmoid(float(np.dot(EFFECT_COEF, effect_design(f))))
    verdict["confidence_raw"] = f["raw"]
    verdict["confidence"] = float(p)
    verdict["confidence_evidence"] = {**f, "calibration": CALIBRATION_SOURCE}
    notes = [k.replace("_", " ") for k in ("replay_worse", "grid_edge", "rival_within_noise") if f[k]]
    if notes and verdict["kind"] != "none":
        verdict["reason"] += "; confidence lowered: " + ", ".join(notes)


# a secondary that another effect fits as well (``ambiguous_with``): at most a coin's worth, as such a primary
AMBIGUOUS_SECONDARY_CONFIDENCE = 0.5


def apply_secondary_confidence(verdict: dict) -> None:
    """Each secondary (``also``) gets its own confidence: the verdict's (the set is selected on the same
    evidence, by a stopping rule every secondary passed), at most 0.5 where another effect fits the log as well
    (``ambiguous_with``). Not its keep frequency: that judges a member on all six channels, and a true wind
    beside blade flapping, accepted on the force channels it acts in, is kept in 0 % of resamples (the flapping's
    rest in roll/pitch drowns it; px4mix pairs seeds 7 and 8). Measured, not fitted (too few wrong secondaries
    to fit on): tools/gap_benchmark.py's summary "secondaries"."""
    for a in verdict.get("also", []):
        c = float(verdict.get("confidence") or 0.0)
        if a.get("ambiguous_with"):
            c = min(c, AMBIGUOUS_SECONDARY_CONFIDENCE)
        a["confidence"] = c
