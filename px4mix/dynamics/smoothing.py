"""Centred smoothing and differentiation of uniformly sampled signals (offline, zero lag).

Both filters fit a local polynomial around every sample and evaluate it (or its derivative) at the centre, so a
symmetric window introduces no phase lag: offline we can look ahead. LOESS (as in the paper) weights the window
with the tricube kernel; Savitzky-Golay uses uniform weights. On a uniform grid both reduce to fixed FIR kernels
in the interior; near the ends of a run the fit uses the available one-sided window. NaN gaps split a signal into
runs that are filtered separately; runs shorter than the window stay NaN.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError


class SmootherKind(str, enum.Enum):
    LOESS = "loess"
    SAVGOL = "savgol"


@dataclass(frozen=True)
class Smoother:
    kind: SmootherKind = SmootherKind.LOESS
    window_s: float = 0.2  # full window length, s
    order: int = 3  # local polynomial degree (3: the first derivative has bias O(h^4) at the variance of degree 2)

    def __post_init__(self):
        object.__setattr__(self, "kind", SmootherKind(self.kind))
        if not (self.window_s > 0):
            raise ConfigError(f"smoother window_s must be > 0 s, got {self.window_s}")
        if not (1 <= self.order <= 5):
            raise ConfigError(f"smoother order must be 1..5, got {self.order}")

    def half_width(self, dt_s: float) -> int:
        """Half window in samples; at least enough points to fit the polynomial."""
        return max(int(round(self.window_s / (2 * dt_s))), (self.order + 2) // 2 + 1)


def _weights(offsets: np.ndarray, half: int, kind: SmootherKind) -> np.ndarray:
    if kind is SmootherKind.SAVGOL:
        return np.ones(offsets.shape)
    d = np.abs(offsets) / (half + 1.0)  # +1 keeps the window's end samples at non-zero weight
    return (1.0 - d**3) ** 3


def _kernels(offsets: np.ndarray, half: int, order: int, kind: SmootherKind, deriv_max: int) -> np.ndarray:
    """Rows k: coefficients c so that sum(c * y[offsets]) = k-th derivative (in samples) of the local fit at 0."""
    w = _weights(offsets.astype(float), half, kind)
    V = np.vander(offsets.astype(float), order + 1, increasing=True)  # columns 1, s, s^2, ...
    WV = V * w[:, None]
    # beta = (V^T W V)^-1 V^T W y ; derivative k at 0 is k! beta_k
    H = np.linalg.solve(V.T @ WV, WV.T)  # (order+1, len)
    fact = np.array([float(np.prod(np.arange(1, k + 1))) for k in range(deriv_max + 1)])
    return H[: deriv_max + 1] * fact[:, None]


def _filter_run(y: np.ndarray, dt_s: float, sm: Smoother, deriv_max: int) -> np.ndarray:
    """(deriv_max+1, n, k) smoothed value and derivatives of one finite run y (n, k)."""
    n = y.shape[0]
    half = sm.half_width(dt_s)
    order = min(sm.order, 2 * half)
    out = np.empty((deriv_max + 1, n, y.shape[1]))
    scale = dt_s ** -np.arange(deriv_max + 1, dtype=float)
    if n >= 2 * half + 1:
        offs = np.arange(-half, half + 1)
        K = _kernels(offs, half, order, sm.kind, deriv_max)
        # sliding windows (n-2h, 2h+1, k) as a view; contraction over the window
        win = np.lib.stride_tricks.sliding_window_view(y, 2 * half + 1, axis=0)  # (n-2h, k, 2h+1)
        out[:, half : n - half] = np.einsum("dw,nkw->dnk", K, win)
        edge = list(range(half)) + list(range(n - half, n))
    else:
        edge = list(range(n))
    for i in edge:
        lo, hi = max(0, i - half), min(n, i + half + 1)
        offs = np.arange(lo, hi) - i
        K = _kernels(offs, half, min(order, len(offs) - 1), sm.kind, deriv_max) if len(offs) > order else None
        if K is None or K.shape[0] < deriv_max + 1:
            out[:, i] = np.nan
        else:
            out[:, i] = K @ y[lo:hi]
    return out * scale[:, None, None]


def smooth_derivative(t_s: np.ndarray, y: np.ndarray, smoother: Smoother, deriv_max: int = 1) -> np.ndarray:
    """Smoothed signal and derivatives: array (deriv_max+1, N, k), index 0 the value, 1 the first derivative.

    ``t_s`` must be uniform (up to 1e-6 relative jitter): resample first (FlightLog.resample). Units: derivative
    d of a signal in X is in X / s^d.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(y, dtype=float)
    squeeze = v.ndim == 1
    if squeeze:
        v = v[:, None]
    if t.shape[0] != v.shape[0]:
        raise ConfigError(f"smooth_derivative: {t.shape[0]} times but {v.shape[0]} samples")
    if t.shape[0] < 3:
        raise InsufficientDataError(f"smooth_derivative: need at least 3 samples, got {t.shape[0]}")
    dt = np.diff(t)
    dt0 = float(np.median(dt))
    if not (dt0 > 0) or np.max(np.abs(dt - dt0)) > 1e-6 * max(dt0, 1e-9) + 1e-9:
        raise ConfigError("smooth_derivative: time base must be uniform; resample the signal first")
    out = np.full((deriv_max + 1,) + v.shape, np.nan)
    finite = np.all(np.isfinite(v), axis=1)
    # contiguous finite runs
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        out[:, a:b] = _filter_run(v[a:b], dt0, smoother, deriv_max)
    return out[..., 0] if squeeze else out
