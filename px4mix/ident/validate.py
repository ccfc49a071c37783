"""Validation of identified models: NRMSE fit, residual whiteness and input-residual cross-correlation.

fit % = 100 (1 - ||y - y_hat|| / ||y - mean(y)||) (REFERENCE.md section 2), summed over blocks with each block's
own mean, on held-out blocks only. Correlation tests use the normalised sample correlation of the one-step
residuals; under the null (white residuals independent of the input) each lag is ~N(0, 1/N), so the 95 % band
is +-1.96/sqrt(N). The verdicts use portmanteau statistics (Ljung-Box for whiteness, sum of squared
cross-correlations for independence) at the 5 % level, so a correct model fails them ~5 % of the time.
Closed-loop data: the residual feeds back into later inputs, so cross-correlations are tested at lags >= 0 only
(input leading the residual); negative lags are reported, not tested.
"""

from __future__ import annotations

import numpy as np

MAX_LAG = 25


def nrmse_fit(y_blocks: list[np.ndarray], yhat_blocks: list[np.ndarray]) -> float:
    """Fit % over blocks (each with its own mean); NaN predictions count as a failed fit (-inf -> None upstream)."""
    num = den = 0.0
    for y, yh in zip(y_blocks, yhat_blocks):
        ok = np.isfinite(y) & np.isfinite(yh)
        if not ok.all():
            return float("-inf")
        with np.errstate(over="ignore"):  # a diverging free run: its squares overflow to inf, a fit of -inf
            num += float(np.sum((y - yh) ** 2))
        den += float(np.sum((y - y.mean()) ** 2))
    if den <= 0:
        return float("nan")
    return 100.0 * (1.0 - np.sqrt(num / den))


def _xcorr(a: np.ndarray, b: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """r_ab(tau) = sum a[k] b[k + tau] / (N s_a s_b) for the given lags (one block)."""
    a = a - a.mean()
    b = b - b.mean()
    n = a.size
    den = n * a.std() * b.std()
    out = np.zeros(lags.size)
    if den <= 0:
        return out
    for i, t in enumerate(lags):
        if t >= 0:
            out[i] = np.dot(a[: n - t], b[t:]) / den
        else:
            out[i] = np.dot(a[-t:], b[: n + t]) / den
    return out


def correlations(e_blocks: list[np.ndarray], u_blocks: list[np.ndarray], max_lag: int = MAX_LAG) -> dict:
    """Residual autocorrelation (lags 1..L) and input-residual cross-correlation r_ue (lags -L..L), pooled over
    blocks (weighted by length), with the 95 % band and portmanteau tests."""
    from scipy.stats import chi2

    n_tot = int(sum(e.size for e in e_blocks))
    lags_a = np.arange(1, max_lag + 1)
    lags_x = np.arange(-max_lag, max_lag + 1)
    ra = np.zeros(lags_a.size)
    rx = np.zeros(lags_x.size)
    for e, u in zip(e_blocks, u_blocks):
        w = e.size / n_tot
        ra += w * _xcorr(e, e, lags_a)
        rx += w * _xcorr(u, e, lags_x)  # u[k] with e[k + tau]: tau > 0 means the input leads
    band = 1.96 / np.sqrt(max(n_tot, 1))
    q_lb = n_tot * (n_tot + 2) * float(np.sum(ra ** 2 / np.maximum(n_tot - lags_a, 1)))
    p_white = float(chi2.sf(q_lb, max_lag))
    pos = lags_x >= 0
    q_x = n_tot * float(np.sum(rx[pos] ** 2))
    p_indep = float(chi2.sf(q_x, int(pos.sum())))
    return {
        "n": n_tot,
        "band_95": band,
        "autocorr": {"lags": lags_a.tolist(), "r": ra.tolist(), "outside_band": int(np.sum(np.abs(ra) > band)),
                     "ljung_box_p": p_white},
        "crosscorr": {"lags": lags_x.tolist(), "r": rx.tolist(),
                      "outside_band_nonneg_lags": int(np.sum(np.abs(rx[pos]) > band)),
                      "outside_band_neg_lags": int(np.sum(np.abs(rx[~pos]) > band)), "p": p_indep},
        "whiteness_ok": bool(p_white > 0.05),
        "independence_ok": bool(p_indep > 0.05),
    }
