"""Where the gap lies: nominal residual RMS by regime against the clean-regime baseline, with block-bootstrap
confidence intervals on the ratio, per axis and per motor (implied thrust error)."""

from __future__ import annotations

import numpy as np

from px4mix.gap.nominal import NominalModel
from px4mix.gap.residuals import CHANNELS, GapData

CONCENTRATION_RATIO = 1.25  # a regime "holds the gap" when its RMS CI lies above this multiple of the baseline
MIN_BIN_S = 2.0


def regime_variables(data: GapData, model: NominalModel) -> dict[str, tuple[np.ndarray, list[tuple[float, float]], str]]:
    """name -> (values per grid row, bin edges as (lo, hi) pairs, unit)."""
    R = model.rotor_radius_m
    out = {}
    if np.isfinite(data.height_m[data.ok]).mean() > 0.5:
        out["height"] = (data.height_m / R, [(0.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, np.inf)], "R")
    vh = np.linalg.norm(data.vel_ned_mps[:, :2], axis=1)
    out["horizontal_speed"] = (vh, [(0, 1), (1, 3), (3, 6), (6, np.inf)], "m/s")
    out["vertical_speed"] = (data.vel_ned_mps[:, 2], [(-np.inf, -1), (-1, 1), (1, np.inf)], "m/s down")
    thr = data.u.mean(axis=1)
    q = np.nanpercentile(thr[data.ok], [33, 67])
    out["throttle"] = (thr, [(-np.inf, q[0]), (q[0], q[1]), (q[1], np.inf)], "ESC command")
    if np.isfinite(data.battery_v[data.ok]).mean() > 0.8:
        qv = np.nanpercentile(data.battery_v[data.ok], [33, 67])
        out["battery_voltage"] = (data.battery_v, [(-np.inf, qv[0]), (qv[0], qv[1]), (qv[1], np.inf)], "V")
    tmax = float(np.nanmax(data.t_flight_s[data.ok]))
    edges = np.linspace(0, tmax + 1e-9, 5)
    out["time_in_flight"] = (data.t_flight_s, list(zip(edges[:-1], edges[1:])), "s")
    return out


def _clean_mask(data: GapData, model: NominalModel) -> tuple[np.ndarray, str]:
    vh = np.linalg.norm(data.vel_ned_mps[:, :2], axis=1)
    clean = data.ok & (vh < 3.0) & (np.abs(data.vel_ned_mps[:, 2]) < 1.0)
    desc = "horizontal speed < 3 m/s, |vertical speed| < 1 m/s"
    h = data.height_m / model.rotor_radius_m
    if np.isfinite(h[data.ok]).mean() > 0.5:
        clean &= np.nan_to_num(h, nan=0.0) > 10.0
        desc += ", height > 10 R"
    if clean.sum() * data.dt_s < 10.0:
        return data.ok.copy(), "whole flight (too little time in the clean regime)"
    return clean, desc


def where(data: GapData, model: NominalModel, *, n_boot: int = 200, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    rows = np.flatnonzero(data.ok & (data.block >= 0))
    y = data.resid[rows] / data.noise_sigma  # noise-weighted, so channels are comparable
    e2 = np.mean(y * y, axis=1)
    _, blk = np.unique(data.block[rows], return_inverse=True)
    nb = blk.max() + 1
    boots = [np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float) for _ in range(n_boot)]
    clean_rows, clean_desc = _clean_mask(data, model)
    clean = clean_rows[rows]

    def sums(mask):
        return np.bincount(blk[mask], weights=e2[mask], minlength=nb), np.bincount(blk[mask], minlength=nb).astype(float)

    cs, cn = sums(clean)
    base = float(np.sqrt(cs.sum() / max(cn.sum(), 1)))
    entries = []
    for name, (vals, bins, unit) in regime_variables(data, model).items():
        v = vals[rows]
        for lo, hi in bins:
            m = np.isfinite(v) & (v >= lo) & (v < hi)
            if m.sum() * data.dt_s < MIN_BIN_S:
                continue
            s, n = sums(m)
            rms = float(np.sqrt(s.sum() / n.sum()))
            ratios = []
            for w in boots:
                if w @ n > 0 and w @ cn > 0:
                    ratios.append(np.sqrt((w @ s) / (w @ n)) / np.sqrt((w @ cs) / (w @ cn)))
            lo_ci, hi_ci = (np.percentile(ratios, [2.5, 97.5]) * base) if ratios else (np.nan, np.nan)
            label = f"{name} {_fmt(lo)}..{_fmt(hi)} {unit}"
            entries.append({"regime": label, "variable": name, "rms": rms, "baseline_rms": base,
                            "ci": [float(lo_ci), float(hi_ci)], "ratio": rms / base if base > 0 else np.nan,
                            "seconds": float(m.sum() * data.dt_s),
                            "concentrated": bool(lo_ci > CONCENTRATION_RATIO * base)})
    per_axis = []
    for j, ch in enumerate(CHANNELS):
        r = data.resid[rows, j]
        per_axis.append({"channel": ch, "rms": float(np.sqrt(np.mean(r * r))), "mean": float(np.mean(r)),
                         "noise_sigma": float(data.noise_sigma[j])})
    # per motor: residual mapped to the thrust error of each rotor that would explain it (least squares)
    dT = data.resid[rows] @ np.linalg.pinv(model.thrust_jacobian).T
    per_motor = [{"motor": i, "implied_thrust_error_mean_n": float(dT[:, i].mean()),
                  "implied_thrust_error_rms_n": float(np.sqrt(np.mean(dT[:, i] ** 2)))} for i in range(dT.shape[1])]
    conc = sorted((e for e in entries if e["concentrated"]), key=lambda e: -e["ratio"])
    return {"baseline": {"regime": clean_desc, "rms": base}, "regimes": entries, "per_axis": per_axis,
            "per_motor": per_motor, "concentrated": [e["regime"] for e in conc]}


def _fmt(x: float) -> str:
    if np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.3g}"
