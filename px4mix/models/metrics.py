"""Table-I-like metrics of a saved model, computed with the float64 reference ``artifact.forward``.

MSE in squared command units (and normalised by the target variance, the paper's "normalised units"),
per-motor error mean and standard deviation (eq. 19), error histograms, NRMSE fit % (REFERENCE.md section 2).
"""

from __future__ import annotations

import numpy as np

from px4mix.models.artifact import MixerArtifact, forward
from px4mix.models.dataset import MixerDataset

HIST_BINS = 41


def predict(art: MixerArtifact, ds: MixerDataset, idx: np.ndarray | None = None, chunk: int = 50_000) -> np.ndarray:
    """Float64 reference predictions, in chunks (a quadratic feature map is n_features^2 wide)."""
    idx = np.arange(len(ds)) if idx is None else np.asarray(idx)
    out = np.empty((len(idx), art.n_motors))
    for a in range(0, len(idx), chunk):
        sel = idx[a:a + chunk]
        out[a:a + chunk] = forward(art, ds.u[sel], ds.features_at(art.features, sel) if art.features else None)
    return out


def nrmse_fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """fit = 100 (1 - ||y - y_hat|| / ||y - mean(y)||), per motor column then averaged."""
    num = np.linalg.norm(y - y_hat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return float(np.mean(100.0 * (1.0 - num / np.where(den > 0, den, np.nan))))


def evaluate(art: MixerArtifact, ds: MixerDataset, split: dict[str, np.ndarray], hist_range: float | None = None) -> dict:
    out: dict = {"mse": {}, "mse_normalised": {}}
    var = float(ds.y[split["train"]].var()) if len(split.get("train", [])) else float(ds.y.var())
    errs = {}
    for name, idx in split.items():
        if len(idx) == 0:
            continue
        e = predict(art, ds, idx) - ds.y[idx]
        errs[name] = e
        out["mse"][name] = float(np.mean(e**2))
        out["mse_normalised"][name] = float(np.mean(e**2) / var) if var > 0 else float("nan")
    key = "test" if "test" in errs else next(iter(errs))
    e = errs[key]
    out["per_motor"] = [{"mean": float(e[:, i].mean()), "std": float(e[:, i].std())} for i in range(e.shape[1])]
    out["fit_percent"] = nrmse_fit_percent(ds.y[split[key]], ds.y[split[key]] + e)
    r = hist_range or float(max(np.percentile(np.abs(e), 99.5), 1e-6))
    counts, edges = np.histogram(np.clip(e.ravel(), -r, r), bins=HIST_BINS, range=(-r, r))
    out["histogram"] = {"split": key, "edges": edges.tolist(), "counts": counts.tolist()}
    out["evaluated_on"] = key
    if art.meta.get("input_range") and art.features:  # the nn's training range (px4mix.models.nn_range)
        from px4mix.models.nn_range import outside_range

        out["outside_training_range"] = {name: outside_range(art, ds.features_at(art.features, idx))
                                         for name, idx in split.items() if len(idx)}
    return out
