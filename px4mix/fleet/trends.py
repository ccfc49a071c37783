"""Per-vehicle trends of the health quantities, a change test, and the alerts it raises.

Series (x: the vehicle's flight index in start-time order; each point also carries its date and the flight hours
before it):
  motor_efficiency[N]  (PX4 Motor N = rotor i + 1) exp(D_i(k) - median_j D_j(k)), D_i(k) = log r_i(k) - log r_i(baseline): motor i's efficiency
                       against its own baseline (median of the first BASELINE_FLIGHTS) with the change common to
                       the motors removed per flight, so one worn motor shows alone (fewer than half may change).
  thrust_to_weight     t2w(k) exp(median_j D_j(k)) / mean_j exp(D_j(k)): t2w (at the motors' mean efficiency)
                       moved to the healthy (median) motors' efficiency.
  battery_resistance   r_int_ohm;  thr_mdl_fac: identified THR_MDL_FAC;  gap_size: held-out residual RMS (fleet gap).
  ident_lag|delay|inertia|bandwidth[axis]  from `fleet ident` (px4mix.fleet.ident), where it was run.

Weighting: a series whose every point has a standard error is tested by weighted least squares with noise
variances phi^2 SE_k^2, phi the robust spread of consecutive differences over their combined SE (so the test stays
calibrated when the SEs are off by a common factor), if phi <= 1; SEs that understate the scatter (phi > 1: a
noise shared by every flight that one flight's SE cannot see) and series without SEs are tested unweighted.

Change test, per series of n points: H0 constant mean; H1 a drift from flight j on (y = a + b max(0, k - j)) or a
step at flight j (y = a + c [k >= j]), j over MIN_SEGMENT..n-MIN_SEGMENT. Statistic T = max over j and both shapes
of (RSS0 - RSS1) / sigma^2, sigma a robust noise scale from first differences (1.4826 MAD / sqrt 2, insensitive to
one step or a linear drift). The threshold is the (1 - alpha) quantile of T under H0 (independent Gaussian
flight-to-flight noise), by Monte Carlo with the same sigma estimate (cached per n, fixed seed: reproducible).
alpha = family_false_alarm / (number of series tested in the fleet) (Bonferroni), so the chance that a fleet of
stable vehicles raises any alert is <= family_false_alarm. An alert also needs the fitted change to exceed the
kind's minimum relevant change. The onset is the j of the best fit; its interval is the j whose
fit is within 3.84 sigma^2 of the best (profile likelihood, ~95 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

BASELINE_FLIGHTS = 5
MIN_SEGMENT = 3
MC_SIMS = 40000
PHI_MAX_WEIGHTED = 1.0
SE_FLOOR_OF_MEDIAN = 0.25  # per-flight SEs below this fraction of the series' median SE are raised to it
ONSET_PROFILE = 3.84  # chi2(1) 95 %


@dataclass(frozen=True)
class TrendConfig:
    family_false_alarm: float = 0.01  # P(any alert) for a fleet with no change, split over the series tested
    min_change: dict = field(default_factory=lambda: {  # minimum relevant total change per kind
        "motor_efficiency": 0.01,  # 1: relative efficiency
        "thrust_to_weight": 0.02,  # relative
        "battery_resistance": 0.10,  # relative
        "thr_mdl_fac": 0.15,  # absolute
        "gap_size": 0.25,  # relative
        "ident_lag": 0.25,  # relative: identified delay + motor lag
        "ident_delay": 0.005,  # s, absolute
        "ident_inertia": 0.10,  # relative
        "ident_bandwidth": 0.20,  # relative
    })
    min_flights: int = 2 * MIN_SEGMENT + 2
    weighted: bool = True  # weight flights by their per-flight standard errors where every point has one


RELATIVE = {"thrust_to_weight", "battery_resistance", "gap_size", "ident_lag", "ident_inertia", "ident_bandwidth"}


def robust_sigma(y: np.ndarray) -> np.ndarray:
    """Noise scale from first differences along the last axis (works on (..., n) arrays); where more than half
    the differences are equal (a quantized or repeating series) their standard deviation instead."""
    d = np.diff(y, axis=-1)
    med = np.median(d, axis=-1, keepdims=True)
    rob = 1.4826 * np.median(np.abs(d - med), axis=-1)
    return np.where(rob > 0, rob, np.std(d, axis=-1)) / math.sqrt(2.0)


@lru_cache(maxsize=64)
def _designs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centred, unit-norm regressors of every candidate onset: (onsets, hinge (J, n), step (J, n))."""
    k = np.arange(n, dtype=float)
    js = np.arange(MIN_SEGMENT, n - MIN_SEGMENT + 1)
    H = np.maximum(0.0, k[None, :] - js[:, None])
    S = (k[None, :] >= js[:, None]).astype(float)
    out = []
    for X in (H, S):
        X = X - X.mean(axis=1, keepdims=True)
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        out.append(X)
    return js, out[0], out[1]


def _stat(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Y (m, n) -> T (m,), delta RSS per onset for hinge (m, J) and step (m, J), in units of sigma^2."""
    n = Y.shape[1]
    _, H, S = _designs(n)
    Yc = Y - Y.mean(axis=1, keepdims=True)
    sig2 = np.maximum(robust_sigma(Y), 1e-300) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        dh = np.nan_to_num((Yc @ H.T) ** 2 / sig2[:, None], nan=0.0)  # a constant series: no change
        ds = np.nan_to_num((Yc @ S.T) ** 2 / sig2[:, None], nan=0.0)
    return np.maximum(dh.max(axis=1), ds.max(axis=1)), dh, ds


@lru_cache(maxsize=64)
def null_distribution(n: int, sims: int = MC_SIMS, seed: int = 14) -> np.ndarray:
    """Sorted Monte Carlo draws of T under H0 for n flights."""
    rng = np.random.default_rng([seed, n])
    out = []
    for a in range(0, sims, 5000):
        out.append(_stat(rng.standard_normal((min(5000, sims - a), n)))[0])
    return np.sort(np.concatenate(out))


def _threshold(null: np.ndarray, alpha: float) -> float:
    q = min(max(1.0 - alpha, 0.0), 1.0)
    if alpha * null.size >= 5:
        return float(np.quantile(null, q))
    # alpha below what the draws resolve: fit the tail (the top 10 % of draws, exceedances ~ exponential)
    tail = null[int(0.9 * null.size):]
    lam = 1.0 / max(float(np.mean(tail - tail[0])), 1e-12)
    return float(tail[0] + math.log(0.1 / alpha) / lam)


def _raw_designs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = np.arange(n, dtype=float)
    js = np.arange(MIN_SEGMENT, n - MIN_SEGMENT + 1)
    return js, np.maximum(0.0, k[None, :] - js[:, None]), (k[None, :] >= js[:, None]).astype(float)


def noise_scale(Y: np.ndarray, se: np.ndarray) -> np.ndarray:
    """phi (m,): robust spread of consecutive differences of Y (m, n) over their combined SE (n,); 1 when the
    SEs describe the flight-to-flight noise, < 1 when they overstate it."""
    z = np.diff(Y, axis=-1) / np.sqrt(se[1:] ** 2 + se[:-1] ** 2)
    rob = 1.4826 * np.median(np.abs(z - np.median(z, axis=-1, keepdims=True)), axis=-1)
    return np.where(rob > 0, rob, np.std(z, axis=-1))


def _noise_model(Y: np.ndarray, se: np.ndarray) -> np.ndarray:
    """Per-point noise variances (m, n): the SEs' pattern scaled by phi^2 (noise_scale)."""
    return np.maximum(noise_scale(Y, se), 1e-6)[:, None] ** 2 * (se**2)[None, :]


def _stat_weighted(Y: np.ndarray, se: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The change statistic by weighted least squares: Y (m, n), se (n,) -> T (m,), dh (m, J), ds (m, J), v (m, n)."""
    n = Y.shape[1]
    _, H, S = _raw_designs(n)
    V = _noise_model(Y, se)
    w = 1.0 / np.sqrt(V)  # (m, n)
    yw = Y * w
    ww = np.sum(w * w, axis=1)
    yr = yw - (np.sum(yw * w, axis=1) / ww)[:, None] * w  # intercept projected out
    out = []
    for X in (H, S):
        Xw = X[None, :, :] * w[:, None, :]  # (m, J, n)
        Xr = Xw - (np.einsum("mjn,mn->mj", Xw, w) / ww[:, None])[:, :, None] * w[:, None, :]
        num = np.einsum("mjn,mn->mj", Xr, yr) ** 2
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            out.append(np.nan_to_num(num / np.maximum(np.einsum("mjn,mjn->mj", Xr, Xr), 1e-300), nan=0.0))
    dh, ds = out
    return np.maximum(dh.max(axis=1), ds.max(axis=1)), dh, ds, V


def change_test(y: np.ndarray, alpha: float, se: np.ndarray | None = None) -> dict:
    """The change test on one series (NaNs dropped by the caller). With per-point standard errors ``se`` (all
    finite and > 0) the flights are weighted by them (weighted least squares under the noise model of
    ``_noise_model``); without, unweighted. The threshold is the unweighted null's for n points (the weights
    change the correlation between candidate onsets little: with SEs spread 4:1 the false-alarm rate stays
    within Monte Carlo error of alpha, tests/test_fleet_s3.py). Returns
    the statistic, threshold, p-value, best shape and onset (index into y) with its interval and the fit."""
    y = np.asarray(y, dtype=float)
    n = y.size
    weighted = se is not None and np.all(np.isfinite(se)) and np.all(np.asarray(se) > 0)
    if weighted:
        se = np.asarray(se, dtype=float)
        se = np.maximum(se, SE_FLOOR_OF_MEDIAN * np.median(se))  # one flight cannot carry the whole series
        # SEs that understate the flight-to-flight scatter (phi > PHI_MAX_WEIGHTED) miss a noise every flight
        # shares (payload, weather, the mission): their pattern is no guide to the weights, test unweighted
        weighted = bool(noise_scale(y[None, :], se)[0] <= PHI_MAX_WEIGHTED)
    if weighted:
        T, dh, ds, V = _stat_weighted(y[None, :], se)
        v = V[0]
    else:
        T, dh, ds = _stat(y[None, :])
        v = np.full(n, float(robust_sigma(y[None, :])[0]) ** 2)
    null = null_distribution(n)  # weighted too: checked by Monte Carlo with unequal SEs (tests/test_fleet_s3.py)
    T = float(T[0])
    thr = _threshold(null, alpha)
    p = (1 + int(np.sum(null >= T))) / (1 + null.size)
    js, _, _ = _designs(n)
    shape = "drift" if dh.max() >= ds.max() else "step"
    prof = (dh if shape == "drift" else ds)[0]
    best = int(np.argmax(prof))
    j = int(js[best])
    within = js[prof >= prof[best] - ONSET_PROFILE]
    k = np.arange(n, dtype=float)
    x = np.maximum(0.0, k - j) if shape == "drift" else (k >= j).astype(float)
    X = np.column_stack([np.ones(n), x])
    wt = 1.0 / np.maximum(v, 1e-300)
    cov = np.linalg.inv(X.T @ (X * wt[:, None]))
    beta = cov @ (X.T @ (wt * y))
    return {"statistic": T, "threshold": thr, "p_value": p, "shape": shape, "onset_index": j,
            "onset_interval_index": [int(within.min()), int(within.max())], "baseline": float(beta[0]),
            "baseline_se": float(math.sqrt(cov[0, 0])), "slope_per_flight": float(beta[1]) if shape == "drift" else None,
            "step": float(beta[1]) if shape == "step" else None, "total_change": float(beta[1] * x[-1]),
            "total_change_se": float(math.sqrt(cov[1, 1]) * x[-1]), "sigma": float(np.sqrt(np.median(v))), "n": n,
            "weighted": bool(weighted), "significant": T > thr}


IDENT_SERIES = (  # (series kind, ident column, interval columns or None): px4mix.fleet.ident
    ("ident_lag", "effective_lag_s", None),
    ("ident_delay", "delay_s", ("delay_lo", "delay_hi")),
    ("ident_inertia", "inertia_kgm2", ("inertia_lo", "inertia_hi")),
    ("ident_bandwidth", "bandwidth_hz", None),
)


def _ident_series(add, rows: list[dict], ident: dict) -> None:
    """Per axis, the identified rate-loop lag, delay, inertia and bandwidth; SE = 95 % interval width / 3.92."""
    from px4mix.fleet.ident import AXES

    idr = [ident.get(r["sha256"]) or {} for r in rows]
    for ax in AXES:
        for kind, col, ci in IDENT_SERIES:
            y = [idr_k.get(f"{ax}_{col}") for idr_k in idr]
            if all(v is None for v in y):
                continue
            se = []
            for k in idr:
                lo, hi = (k.get(f"{ax}_{c}") for c in ci) if ci else (None, None)
                se.append((hi - lo) / 3.92 if lo is not None and hi is not None and hi > lo else np.nan)
            add(f"{kind}[{ax}]", kind, None, [np.nan if v is None else v for v in y], se)


def vehicle_series(rows: list[dict], gap_by_sha: dict | None = None, ident_by_sha: dict | None = None) -> dict[str, dict]:
    """rows of one vehicle (ok rows, sorted by start time) -> {series name: {kind, motor, y, se, idx}} where idx
    are flight indices (into rows) of the finite points."""
    n = len(rows)
    out: dict[str, dict] = {}

    def add(name, kind, motor, y, se):
        y = np.asarray(y, dtype=float)
        se = np.asarray(se, dtype=float)
        ok = np.isfinite(y)
        out[name] = {"kind": kind, "motor": motor, "y": y[ok], "se": se[ok], "idx": np.flatnonzero(ok)}

    n_mot = max((len(r["motor_eff"]) for r in rows if r.get("motor_eff")), default=0)
    E = np.full((n, n_mot), np.nan)
    Ese = np.full((n, n_mot), np.nan)
    for k, r in enumerate(rows):
        if r.get("motor_eff") and len(r["motor_eff"]) == n_mot:
            E[k] = r["motor_eff"]
            Ese[k] = r.get("motor_eff_se") or [np.nan] * n_mot
    c = np.full(n, np.nan)
    D = np.full((n, n_mot), np.nan)
    if n_mot:
        L = np.log(E)
        fin = np.all(np.isfinite(L), axis=1)
        if fin.sum() >= 1:
            base = np.median(L[fin][:BASELINE_FLIGHTS], axis=0)
            D = L - base
            c = np.where(fin, np.median(D, axis=1), np.nan)
            rel = np.exp(D - c[:, None])
            for i in range(n_mot):
                # series and alerts name PX4's 1-based Motor N (QGroundControl); motor_eff[i] is rotor i (CA_ROTORi)
                add(f"motor_efficiency[{i + 1}]", "motor_efficiency", i + 1, rel[:, i], Ese[:, i] / E[:, i] * rel[:, i])
    t2w = np.array([np.nan if r.get("t2w") is None else r["t2w"] for r in rows], dtype=float)
    t2w_se = np.array([np.nan if r.get("t2w_se") is None else r["t2w_se"] for r in rows], dtype=float)
    # t2w is at the motors' mean efficiency: moved to the healthy (median) motors' by the change of the median
    # over the change of the mean, so one worn motor leaves it flat and a heavier frame shows alone
    corr = np.ones(n)
    if n_mot:
        fin = np.isfinite(c)
        corr[fin] = np.exp(c[fin]) / np.mean(np.exp(D[fin]), axis=1)
    add("thrust_to_weight", "thrust_to_weight", None, t2w * corr, t2w_se * corr)
    for key, name in (("r_int_ohm", "battery_resistance"), ("thr_mdl_fac", "thr_mdl_fac")):
        se_key = "r_int_se" if key == "r_int_ohm" else "thr_mdl_fac_se"
        add(name, name, None, [np.nan if r.get(key) is None else r[key] for r in rows],
            [np.nan if r.get(se_key) is None else r[se_key] for r in rows])
    if gap_by_sha:
        g = [gap_by_sha.get(r["sha256"]) for r in rows]
        add("gap_size", "gap_size", None, [np.nan if v is None else v for v in g], [np.nan] * n)
    if ident_by_sha:
        _ident_series(add, rows, ident_by_sha)
    return out


def fleet_trends(rows: list[dict], cfg: TrendConfig = TrendConfig(), gap_by_sha: dict | None = None,
                 ident_by_sha: dict | None = None) -> dict:
    """All vehicles: {"vehicles": {vid: {"flights": [...], "series": {...}}}, "alerts": [...], "config": ...}."""
    by_vehicle: dict[str, list[dict]] = {}
    for r in rows:
        if not r.get("error") and r.get("vehicle_id"):
            by_vehicle.setdefault(r["vehicle_id"], []).append(r)
    vehicles, tested = {}, []
    for vid in sorted(by_vehicle):
        vr = sorted(by_vehicle[vid], key=lambda r: (r["start_utc"], r["path"]))
        hours = np.concatenate([[0.0], np.cumsum([(r.get("in_air_s") or 0.0) / 3600.0 for r in vr])])[:-1]
        flights = [{"index": k, "path": r["path"], "sha256": r["sha256"], "start_utc": _iso(r["start_utc"]),
                    "flight_hours_before": float(hours[k]), "in_air_s": r.get("in_air_s")} for k, r in enumerate(vr)]
        series = vehicle_series(vr, gap_by_sha, ident_by_sha)
        vehicles[vid] = {"flights": flights, "series": series}
        tested += [(vid, name) for name, s in series.items() if s["y"].size >= cfg.min_flights]
    alpha = cfg.family_false_alarm / max(len(tested), 1)
    alerts = []
    for vid, name in tested:
        v = vehicles[vid]
        s = v["series"][name]
        res = change_test(s["y"], alpha, s["se"] if cfg.weighted else None)
        s["test"] = res
        if not res["significant"]:
            continue
        size = res["total_change"] / res["baseline"] if s["kind"] in RELATIVE and res["baseline"] else res["total_change"]
        res["relevant_change"] = float(size)
        if abs(size) < cfg.min_change.get(s["kind"], 0.0):
            continue
        fl = v["flights"]
        idx = s["idx"]
        onset = int(idx[res["onset_index"]])
        lo, hi = (int(idx[i]) for i in res["onset_interval_index"])
        ev = {"series": name, "weighted": res["weighted"], "shape": res["shape"], "onset_flight": onset, "onset_interval": [lo, hi],
              "onset_utc": fl[onset]["start_utc"], "onset_path": fl[onset]["path"],
              "flight_hours_at_onset": round(fl[onset]["flight_hours_before"], 4),
              "baseline": res["baseline"], "total_change": res["total_change"],
              "total_change_se": res["total_change_se"], "relative_change": res["relevant_change"] if s["kind"] in RELATIVE else None,
              "slope_per_10_flights": None if res["slope_per_flight"] is None else 10 * res["slope_per_flight"],
              "statistic": res["statistic"], "threshold": res["threshold"], "p_value": res["p_value"],
              "false_alarm_rate": alpha, "n_flights": res["n"]}
        alerts.append({"vehicle_id": vid, "kind": s["kind"], "motor": s["motor"], "onset": fl[onset]["start_utc"],
                       "evidence": ev})
    return {"vehicles": vehicles, "alerts": alerts,
            "config": {"family_false_alarm": cfg.family_false_alarm, "alpha_per_series": alpha,
                       "series_tested": len(tested), "min_change": dict(cfg.min_change), "mc_sims": MC_SIMS, "weighted": cfg.weighted}}


def _iso(t) -> str:
    return t.strftime("%Y-%m-%dT%H:%M:%SZ") if hasattr(t, "strftime") else str(t)
