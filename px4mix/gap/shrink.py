"""How far the gap shrinks: add the fitted effect (or the selected set of effects) to the nominal model and
re-run on held-out blocks.

For every cross-validation fold the effects are fitted on the other folds only, then added to the model on the
held-out fold: one-step residual RMS and open-loop replay RMSE are compared before and after.
"""

from __future__ import annotations

import numpy as np

from px4mix.gap.nominal import NominalModel
from px4mix.gap.residuals import CHANNELS, replay_error
from px4mix.gap.select import EffectScore, Prepared, folds


def heldout_correction(prep: Prepared, score: EffectScore) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) raw correction on held-out rows, each fold using parameters fitted without it; and the row mask."""
    data = prep.data
    corr = np.zeros((data.n, 6))
    mask = np.zeros(data.n, dtype=bool)
    blocks = np.unique(data.block[prep.rows])
    for f, (ci, th) in zip(folds(prep.n_blocks, len(score.fold_fits)), score.fold_fits):
        rows = np.isin(data.block, blocks[f])
        c = prep.cands[score.name][ci]
        pred = c.predict(th)
        corr[rows] = pred[rows]
        mask |= rows
    return corr, mask


def shrink(prep: Prepared, model: NominalModel, score, *, window_s: float = 1.0) -> dict:
    """``score``: one EffectScore, or a px4mix.gap.multi.SetFit (the whole selected set)."""
    data = prep.data
    corr, mask = score.heldout_correction(prep) if hasattr(score, "heldout_correction") else \
        heldout_correction(prep, score)
    test = score.test_sse_blocks
    n = len(prep.rows) * prep.y.shape[1]
    rms_before = float(np.sqrt(prep.s0.sum() / n))
    rms_after = float(np.sqrt(test.sum() / n))
    rows = prep.rows
    r_before = data.resid[rows]
    r_after = r_before - data.lowpass(corr)[rows]
    per_channel = [{"channel": ch, "before": float(np.sqrt(np.mean(r_before[:, j] ** 2))),
                    "after": float(np.sqrt(np.mean(r_after[:, j] ** 2)))} for j, ch in enumerate(CHANNELS)]
    rep_before = replay_error(data, model, None, window_s=window_s, rows=mask)
    rep_after = replay_error(data, model, corr, window_s=window_s, rows=mask)

    def frac(b, a):
        return float(1.0 - a / b) if b > 0 and np.isfinite(a) and np.isfinite(b) else float("nan")

    # replay: velocity and rate errors combined in units of their own before-RMSE
    vb, va = rep_before["vel_rmse_mps"], rep_after["vel_rmse_mps"]
    wb, wa = rep_before["rate_rmse_radps"], rep_after["rate_rmse_radps"]
    replay_frac = {"velocity": frac(vb, va), "rates": frac(wb, wa)}
    floor = data.white_noise_floor()
    excess_b = np.sqrt(max(rms_before ** 2 - floor ** 2, 0.0))
    excess_a = np.sqrt(max(rms_after ** 2 - floor ** 2, 0.0))
    return {
        "metric": "heldout_residual_rms",
        "before": rms_before,
        "after": rms_after,
        "fraction": frac(rms_before, rms_after),
        "noise_floor": floor,
        "fraction_above_noise": frac(excess_b, excess_a) if excess_b > 0.05 * rms_before else None,
        "units": "noise-weighted residual RMS (1 = sensor noise after the low-pass)",
        "replay": {"window_s": window_s, "windows": rep_before["windows"],
                   "vel_rmse_mps": {"before": vb, "after": va, "fraction": replay_frac["velocity"]},
                   "rate_rmse_radps": {"before": wb, "after": wa, "fraction": replay_frac["rates"]}},
        "per_channel": per_channel,
    }
