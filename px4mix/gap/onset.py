"""Time-localised faults: where an effect switches on. A change-point scan of one regressor's coefficient.

For a regressor x (N, 6) (one motor's thrust terms, the rotor specific force) the residual is modelled as
theta x on one side of the onset and nothing on the other; for every candidate onset the least-squares fit comes
from prefix/suffix sums of a_r = x_r'x_r and b_r = x_r'y_r, so the whole flight is scanned at the grid rate in
O(N). The onset is the best split; its interval is the profile-likelihood set
n_eff ln(SSE(t) / SSE(t_best)) < 3.84 (n_eff from the residual's autocorrelation time, as in selection), the
usual approximation for a change point (it is not exact: the profile of a change point is not quadratic).
"""

from __future__ import annotations

import numpy as np

from px4mix.gap.residuals import GapData

MIN_SIDE_S = 2.0  # an onset needs this much usable data on each side (else it is "throughout")
CHI2_95_1DOF = 3.84


def scan(data: GapData, x: np.ndarray, side: str = "after", sign: int = -1) -> dict | None:
    """Best onset of a one-signed change. ``side`` "after": the coefficient is 0 before the onset and <= 0 from it
    on (a motor losing efficiency); "before": <= 0 before and 0 after (a payload carried, then dropped: the
    specific force per thrust is lower while it is on). ``sign`` +1 asks for a coefficient >= 0 instead (a thrust
    gain). Returns the scan's result or None if too short.

    One sign and one side on purpose: a free step in time fits any regime change that happens once in a flight
    (the first low hover looks like extra thrust until t), and ground effect, drag and wind have the other sign."""
    from px4mix.gap.select import effective_sample_size

    rows = np.flatnonzero(data.ok & (data.block >= 0))
    if rows.size < 10:
        return None
    w = 1.0 / data.noise_sigma
    xf = data.lowpass(x)[rows] * w
    y = data.resid[rows] * w
    a = np.sum(xf * xf, axis=1)
    b = np.sum(xf * y, axis=1)
    A, B, S0 = float(a.sum()), float(b.sum()), float(np.sum(y * y))
    if A <= 0:
        return None
    As = np.cumsum(a[::-1])[::-1]  # suffix sums: rows j.. are after the onset
    Bs = np.cumsum(b[::-1])[::-1]
    Aa, Ba = (As, Bs) if side == "after" else (A - As, B - Bs)
    t = data.t_s[rows]
    ok = (t - t[0] >= MIN_SIDE_S) & (t[-1] - t >= MIN_SIDE_S) & (Aa > 1e-9 * A)
    if not ok.any():
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where(Aa > 0, Ba / Aa, 0.0)
        th = np.minimum(th, 0.0) if sign < 0 else np.maximum(th, 0.0)
    red = np.where(ok, 2 * th * Ba - th ** 2 * Aa, -np.inf)
    j = int(np.argmax(red))
    if not red[j] > 0:
        return None
    sse = np.maximum(S0 - red, 1e-300)
    on = (np.arange(rows.size) >= j) if side == "after" else (np.arange(rows.size) < j)
    e = y - on[:, None] * th[j] * xf
    # autocorrelation time of what the fit leaves: computed once per log (it is the noise + filter memory, the
    # same for every motor's scan) and reused; an FFT of the whole flight per motor would dominate the scan
    tau = getattr(data, "_onset_tau", None)
    if tau is None:
        max_lag = int(min(rows.size // 4, round(3.0 / data.dt_s)))
        tau = effective_sample_size(e, max_lag)[1]
        data._onset_tau = tau
    n_eff = e.size / tau
    prof = n_eff * np.log(sse / sse[j])
    inside = np.flatnonzero(ok & (prof < CHI2_95_1DOF))
    lo, hi = float(t[inside.min()]), float(t[inside.max()])
    lo, hi = min(lo, t[j] - data.dt_s), max(hi, t[j] + data.dt_s)
    return {"row": int(rows[j]), "onset_s": float(t[j]), "ci95": [lo, hi], "std": (hi - lo) / (2 * 1.96),
            "theta": float(th[j]), "reduction": float(red[j]), "n_eff": float(n_eff),
            "at_edge": bool(t[j] - t[0] < MIN_SIDE_S + 1.0 or t[-1] - t[j] < MIN_SIDE_S + 1.0)}


def onset_candidate(data: GapData, x: np.ndarray, side: str = "after", sign: int = -1):
    """(X (N, 6, 1): x on its side of the onset, onset_s, onset interval) or None when no onset can be placed."""
    s = scan(data, x, side, sign)
    if s is None:
        return None
    step = (np.arange(data.n) >= s["row"]).astype(float)
    mask = step if side == "after" else 1.0 - step
    ci = {"std": s["std"], "ci95": s["ci95"], "method": "change-point profile likelihood" +
          (" (edge)" if s["at_edge"] else "")}
    return (x * mask[:, None])[:, :, None], s["onset_s"], ci
