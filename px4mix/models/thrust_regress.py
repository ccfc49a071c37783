"""The thrust-curve fit's regression machinery: the motor-lag filter, time blocks, the scaled least-squares solve,
the curve columns' condition number and the motor-lag profile (px4mix.models.thrust_curve uses them).

Nothing here knows which terms the model has: the design comes from px4mix.models.thrust_terms."""

from __future__ import annotations

import numpy as np


# --- the motor lag ----------------------------------------------------------------------------------------------

def contiguous_runs(t_s: np.ndarray, flight: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs (same flight, no time gap > 1.5 median steps): the lag filter restarts at each."""
    if t_s.size == 0:
        return []
    dt = np.diff(t_s)
    step = np.median(dt[dt > 0]) if np.any(dt > 0) else 1.0
    cut = np.flatnonzero((np.diff(flight) != 0) | (dt > 1.5 * step) | (dt <= 0)) + 1
    return list(zip(np.r_[0, cut], np.r_[cut, t_s.size]))


def first_order(x: np.ndarray, c: float, L: int = 64) -> np.ndarray:
    """y[k] = c y[k-1] + (1 - c) x[k], y[-1] = x[0] (steady state), for x (N, m): blocks of L samples as one
    triangular matrix product each, the state carried across blocks (scipy.signal would cost seconds to import)."""
    N, m = x.shape
    nb = -(-N // L)
    xb = np.zeros((nb * L, m))
    xb[:N] = x
    xb = xb.reshape(nb, L, m)
    j = np.arange(L)
    T = np.where(j[:, None] >= j[None, :], (1.0 - c) * c ** np.maximum(j[:, None] - j[None, :], 0), 0.0)
    yb = T @ xb  # each block from a zero state (batched GEMM)
    cp = c ** (j + 1)  # response to the state before the block
    state = x[0].astype(float)
    for b in range(nb):
        yb[b] += cp[:, None] * state[None, :]
        state = yb[b, -1]
    return yb.reshape(nb * L, m)[:N]


def lag(x: np.ndarray, t_s: np.ndarray, runs, tau_s: float) -> np.ndarray:
    """First-order lag y' = (x - y) / tau per run, discretised exactly for a command held over each step, starting
    in steady state (y = x at a run's first sample)."""
    if tau_s <= 0:
        return x
    out = np.empty_like(x)
    for a, b in runs:
        if b - a < 2:
            out[a:b] = x[a:b]
            continue
        step = float(np.median(np.diff(t_s[a:b])))
        out[a:b] = first_order(x[a:b], float(np.exp(-step / tau_s)))
    return out


# --- blocks, solve, conditioning -----------------------------------------------------------------------------

def time_blocks(t_s, flight, block_s: float) -> np.ndarray:
    block = np.zeros(t_s.size, dtype=np.int64)
    nb = 0
    for fl in np.unique(flight):
        sel = np.flatnonzero(flight == fl)
        b = np.floor((t_s[sel] - t_s[sel].min()) / block_s).astype(np.int64)
        _, b = np.unique(b, return_inverse=True)
        block[sel] = b + nb
        nb += int(b.max()) + 1
    return block


def resid_rms(d, chunks, theta) -> np.ndarray:
    ss, n = np.zeros(4), 0
    for r, X in chunks:
        e = d.Y[r] - X @ theta
        ss += (e**2).sum(0)
        n += len(r)
    return np.sqrt(ss / max(n, 1))


def solve_masked(G: np.ndarray, h: np.ndarray, use: np.ndarray) -> np.ndarray:
    theta = np.zeros(G.shape[0])
    idx = np.flatnonzero(use)
    Gs = G[np.ix_(idx, idx)]
    scale = np.sqrt(np.maximum(np.diag(Gs), 1e-300))
    sol = np.linalg.lstsq(Gs / np.outer(scale, scale), h[idx] / scale, rcond=1e-12)[0] / scale
    theta[idx] = sol
    return theta


def cond_curve(chunks, w: np.ndarray, use: np.ndarray, n_curve: int) -> float:
    """Condition number of the column-normalised curve columns (first chunk: up to 50,000 samples)."""
    X = chunks[0][1]
    Xf = (X * w[None, :, None]).reshape(-1, X.shape[2])[:, np.flatnonzero(use)[:n_curve]]
    Xf = Xf / np.maximum(np.linalg.norm(Xf, axis=0), 1e-300)
    sv = np.linalg.svd(Xf, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def corr_time(e: np.ndarray) -> float:
    """Integrated autocorrelation time (samples) of a residual series: sum of autocorrelations to the first <= 0."""
    e = e - e.mean()
    v = float(e @ e)
    if v <= 0 or e.size < 10:
        return 1.0
    f = np.fft.rfft(e, 2 * e.size)
    ac = np.fft.irfft(f * np.conj(f))[: e.size] / v
    neg = np.flatnonzero(ac <= 0)
    k = int(neg[0]) if neg.size else e.size
    return float(max(1.0, 1.0 + 2.0 * ac[1:k].sum()))


def profile_tau(point, d, grid=tuple(np.arange(0.0, 0.151, 0.01))) -> tuple[float, float]:
    """Motor time constant with the smallest weighted residual (10 ms grid, then 2 ms around its best, then a
    parabola) and its standard error: the profile's curvature with the residuals' correlation time counted,
    Delta SSE = SSE_min / N_eff per unit chi^2."""
    def sse(tau):
        _, _, _, chunks, th = point(float(tau))
        return float(np.sum((resid_rms(d, chunks, th) * d.w) ** 2)), chunks, th

    coarse = [sse(t)[0] for t in grid]
    k = int(np.argmin(coarse))
    fine = np.arange(max(grid[k] - 0.01, 0.0), grid[k] + 0.0101, 0.002)
    vals = [sse(t)[0] for t in fine]
    j = int(np.argmin(vals))
    best, curv = float(fine[j]), None
    if 0 < j < len(fine) - 1:
        y0, y1, y2 = vals[j - 1], vals[j], vals[j + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            h = fine[1] - fine[0]
            best = float(fine[j] + 0.5 * (y0 - y2) / den * h)
            curv = den / h**2  # d2 SSE / d tau2 (SSE is mean squared weighted residual summed over 4 components)
    s_min, chunks, th = sse(best)
    r, X = chunks[0]
    e = (d.Y[r, 0] - X[:, 0, :] @ th) * d.w[0]
    n_eff = max(sum(len(c[0]) for c in chunks) / corr_time(e), 2.0)
    if curv is None or curv <= 0:
        return best, max(0.5 * best, 0.01)
    return best, float(np.sqrt(2.0 * s_min / n_eff / curv))
