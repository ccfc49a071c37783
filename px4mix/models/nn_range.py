"""How much of a flight lies outside the nn's training range (``artifact.meta["input_range"]``).

Outside the range the network's inputs are held at the range's bound (``artifact.feature_bounds``): the model
then answers as at the edge of what it saw instead of extrapolating its ReLU pieces, but it is still guessing.
``px4mix fit`` and ``px4mix evaluate`` report the fraction and warn above ``WARN_FRACTION``.
"""

from __future__ import annotations

import logging

import numpy as np

from px4mix.models.artifact import MixerArtifact, feature_bounds

log = logging.getLogger(__name__)
WARN_FRACTION = 0.05  # warn when more than this fraction of the evaluated samples lies outside the training range
CHUNK = 100_000


def outside_range(art: MixerArtifact, x: np.ndarray) -> dict | None:
    """Fractions of the rows of x (N, n_features, physical) outside the training rows' min..max (``fraction``,
    any feature; ``per_feature``) and beyond the held bounds (``fraction_held``: the network saw the bound
    there). None when the artifact stores no range (made before session 6, or without features)."""
    b = feature_bounds(art)
    if b is None:
        return None
    r = art.meta["input_range"]
    vmin, vmax = np.asarray(r["feature_min"]), np.asarray(r["feature_max"])
    x = np.asarray(x, dtype=np.float64).reshape(-1, len(art.features))
    out_any = held_any = 0
    per = np.zeros(len(art.features), dtype=np.int64)
    for a in range(0, len(x), CHUNK):
        v = x[a:a + CHUNK]
        o = (v < vmin) | (v > vmax)
        per += o.sum(axis=0)
        out_any += int(o.any(axis=1).sum())
        held_any += int(((v < b[0]) | (v > b[1])).any(axis=1).sum())
    n = max(len(x), 1)
    return {"n": int(len(x)), "fraction": out_any / n, "fraction_held": held_any / n,
            "per_feature": {f: float(c / n) for f, c in zip(art.features, per)}, "margin": float(r["margin"])}


def describe(info: dict, what: str) -> str:
    """One sentence: how much of ``what`` lies outside the training range, and in which features."""
    worst = sorted(((v, k) for k, v in info["per_feature"].items() if v >= 0.005), reverse=True)[:3]
    feats = ", ".join(f"{k} {100 * v:.0f} %" for v, k in worst)
    return (f"{100 * info['fraction']:.1f} % of {what} lie outside the nn's training range ({feats}); there the "
            f"network's inputs are held at the range's bound ({100 * info['fraction_held']:.1f} % beyond the "
            f"{100 * info['margin']:.0f} % margin): it is extrapolating, fly flights that cover these states")


def warn_if_outside(info: dict | None, what: str) -> str | None:
    """Log a warning (and return its text) when more than WARN_FRACTION of the samples lie outside the range."""
    if info is None or info["fraction"] <= WARN_FRACTION:
        return None
    msg = describe(info, what)
    log.warning("%s", msg)
    return msg
