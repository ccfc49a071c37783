"""Is the confidence a probability? Reliability table, expected calibration error and the logistic fit that maps
the verdict's evidence (px4mix.gap.confidence) to a calibrated confidence, from benchmark rows of known truth."""

from __future__ import annotations

import numpy as np

DEFAULT_BINS = tuple(np.round(np.linspace(0.0, 1.0, 11), 2))


def _bin_index(conf: np.ndarray, bins) -> np.ndarray:
    edges = np.asarray(bins, dtype=float)
    return np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, len(edges) - 2)


def reliability_table(conf, right, bins=DEFAULT_BINS) -> list[dict]:
    """Per confidence bin [lo, hi): count, mean confidence, fraction right (the last bin includes 1.0)."""
    conf = np.asarray(conf, dtype=float)
    right = np.asarray(right, dtype=bool)
    idx = _bin_index(conf, bins)
    out = []
    for b in range(len(bins) - 1):
        m = idx == b
        out.append({"lo": float(bins[b]), "hi": float(bins[b + 1]), "n": int(m.sum()),
                    "mean_confidence": float(conf[m].mean()) if m.any() else None,
                    "accuracy": float(right[m].mean()) if m.any() else None})
    return out


def expected_calibration_error(conf, right, bins=DEFAULT_BINS) -> float:
    """ECE = sum_b (n_b / N) |accuracy_b - mean confidence_b|."""
    conf = np.asarray(conf, dtype=float)
    if conf.size == 0:
        return float("nan")
    tab = reliability_table(conf, right, bins)
    return float(sum(b["n"] / conf.size * abs(b["accuracy"] - b["mean_confidence"]) for b in tab if b["n"]))


def fit_logistic(X: np.ndarray, y: np.ndarray, ridge: float = 1e-2, iters: int = 50) -> np.ndarray:
    """Logistic regression by Newton's method with a small ridge on the slopes: returns [b0, b1, ...] for
    p = sigmoid(b0 + X @ b[1:])."""
    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    A = np.hstack([np.ones((X.shape[0], 1)), X])
    b = np.zeros(A.shape[1])
    R = ridge * np.eye(A.shape[1])
    R[0, 0] = 0.0
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ b, -30, 30)))
        g = A.T @ (p - y) + R @ b
        H = (A * (p * (1 - p))[:, None]).T @ A + R + 1e-9 * np.eye(A.shape[1])
        step = np.linalg.solve(H, g)
        b -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return b
