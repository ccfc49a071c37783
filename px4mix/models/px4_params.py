"""PX4 (and ArduPilot) thrust-curve parameters fitted from flight data, with block-bootstrap confidence intervals.

Per rotor i the thrust curve is T_i = alpha_i x_i^2 + beta_i x_i (x the ESC command): PX4's THR_MDL_FAC form
rel_thrust = f x^2 + (1 - f) x with T_max = alpha + beta and f = alpha / T_max (REFERENCE.md section 3); ArduPilot's
MOT_THST_EXPO has the same form. The desired wrench is linear in (alpha, beta): u = B (alpha x^2 + beta x) with
B = vehicle.wrench_matrix(), so the fit is weighted linear least squares over all four wrench components, for any
rotor count. Samples are time-correlated, so the intervals come from a bootstrap over contiguous time blocks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.frames import GRAVITY_MPS2
from px4mix.models.dataset import MixerDataset
from px4mix.models.synthetic import invert_thrust_curve
from px4mix.vehicle import VehicleDescription, write_qgc_params


IDENTIFIED_CI_WIDTH = 0.3  # widest 95 % interval of THR_MDL_FAC we still call a measurement


@dataclass(frozen=True)
class Estimate:
    value: float
    ci95: tuple[float, float]

    def to_json(self) -> dict:
        return {"value": self.value, "ci95": list(self.ci95)}


@dataclass(frozen=True)
class ThrustCurveFit:
    thr_mdl_fac: Estimate  # f, shared by all rotors (also MOT_THST_EXPO)
    t_max_n: tuple[Estimate, ...]  # per rotor, N
    hover_thrust: Estimate  # MPC_THR_HOVER: thrust-linear collective at hover, m g / sum(T_max up_i)
    hover_command: Estimate  # ESC command at hover through the fitted curve
    per_rotor_fac: tuple[float, ...]
    residual_rms: tuple[float, ...]  # per wrench component, N / N m
    n_samples: int
    n_blocks: int
    method: str

    @property
    def identified(self) -> bool:
        """The data pins the curve down: f inside [0, 1] (within 0.05) and its 95 % interval narrower than 0.3."""
        f = self.thr_mdl_fac
        lo, hi = f.ci95
        return bool(np.isfinite(lo) and np.isfinite(hi) and -0.05 <= f.value <= 1.05 and hi - lo <= IDENTIFIED_CI_WIDTH)

    def to_json(self) -> dict:
        d = asdict(self)
        d["thr_mdl_fac"] = self.thr_mdl_fac.to_json()
        d["t_max_n"] = [e.to_json() for e in self.t_max_n]
        d["hover_thrust"] = self.hover_thrust.to_json()
        d["hover_command"] = self.hover_command.to_json()
        d["identified"] = self.identified
        return d


def _design(x_lin: np.ndarray, x_sq: np.ndarray, B: np.ndarray, per_rotor: bool) -> np.ndarray:
    """(N, 4, p): wrench component k of sample s per unit of each parameter (x_sq = x^2, smoothed like u)."""
    if per_rotor:
        return np.concatenate([np.einsum("ki,si->ski", B, x_sq), np.einsum("ki,si->ski", B, x_lin)], axis=2)
    return np.stack([x_sq @ B.T, x_lin @ B.T], axis=2)


def _derived(theta: np.ndarray, n: int, per_rotor: bool, up: np.ndarray, mass_kg: float):
    alpha, beta = (theta[:n], theta[n:]) if per_rotor else (np.full(n, theta[0]), np.full(n, theta[1]))
    tmax = alpha + beta
    f = float(alpha.sum() / tmax.sum())
    hover = mass_kg * GRAVITY_MPS2 / float(np.sum(tmax * up))
    return f, tmax, hover, alpha / tmax


def fit_thrust_curve(ds: MixerDataset, vehicle: VehicleDescription, *, n_boot: int = 200, block_s: float = 2.0,
                     seed: int = 0) -> ThrustCurveFit:
    n = vehicle.rotor_count
    if ds.n_motors != n:
        raise InsufficientDataError(f"dataset has {ds.n_motors} motors, vehicle '{vehicle.name}' has {n}")
    if len(ds) < 20:
        raise InsufficientDataError(f"thrust-curve fit needs >= 20 samples, got {len(ds)}")
    B = vehicle.wrench_matrix()
    up = -vehicle.rotor_axes_frd[:, 2]
    w = 1.0 / np.maximum(ds.u.std(axis=0), 1e-6)  # each component in units of its own spread
    w[0] = max(w[0], 1.0 / max(abs(ds.u[:, 0].mean()) * 0.05, 1e-6))  # hover-dominated F_z still counts
    per_rotor = True
    if ds.y_smoothed is not None:
        x_lin, x_sq = ds.y_smoothed[:, :n], ds.y_smoothed[:, n:]
    else:
        x_lin, x_sq = ds.y, ds.y**2
    X = _design(x_lin, x_sq, B, True) * w[None, :, None]
    Y = ds.u * w[None, :]
    Xf = X.reshape(-1, X.shape[2])
    sv = np.linalg.svd(Xf, compute_uv=False)
    if sv[-1] < 1e-8 * sv[0]:
        per_rotor = False
        X = _design(x_lin, x_sq, B, False) * w[None, :, None]
        Xf = X.reshape(-1, X.shape[2])
    yf = Y.reshape(-1)
    theta = np.linalg.lstsq(Xf, yf, rcond=None)[0]
    resid = (ds.u - np.einsum("skp,p->sk", X / w[None, :, None], theta))
    # block bootstrap over contiguous time blocks within each flight
    block = np.zeros(len(ds), dtype=np.int64)
    nb = 0
    for fl in np.unique(ds.flight):
        sel = np.flatnonzero(ds.flight == fl)
        b = np.floor((ds.t_s[sel] - ds.t_s[sel].min()) / block_s).astype(np.int64)
        _, b = np.unique(b, return_inverse=True)
        block[sel] = b + nb
        nb += int(b.max()) + 1
    G = np.zeros((nb, X.shape[2], X.shape[2]))
    h = np.zeros((nb, X.shape[2]))
    np.add.at(G, block, np.einsum("skp,skq->spq", X, X))
    np.add.at(h, block, np.einsum("skp,sk->sp", X, Y))
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(n_boot):
        c = rng.multinomial(nb, np.full(nb, 1.0 / nb)).astype(float)
        try:
            boot.append(np.linalg.solve(np.tensordot(c, G, 1), c @ h))
        except np.linalg.LinAlgError:
            continue
    f, tmax, hover, f_i = _derived(theta, n, per_rotor, up, vehicle.mass_kg)
    derived = [_derived(t, n, per_rotor, up, vehicle.mass_kg) for t in boot]

    def est(value, samples):
        if len(samples) < 10:
            return Estimate(float(value), (float("nan"), float("nan")))
        lo, hi = np.percentile(samples, [2.5, 97.5])
        return Estimate(float(value), (float(lo), float(hi)))

    x_h = float(invert_thrust_curve(np.array([hover]), min(max(f, 0.0), 1.0))[0])
    x_h_boot = [float(invert_thrust_curve(np.array([d[2]]), min(max(d[0], 0.0), 1.0))[0]) for d in derived]
    return ThrustCurveFit(
        thr_mdl_fac=est(f, [d[0] for d in derived]),
        t_max_n=tuple(est(tmax[i], [d[1][i] for d in derived]) for i in range(n)),
        hover_thrust=est(hover, [d[2] for d in derived]),
        hover_command=est(x_h, x_h_boot),
        per_rotor_fac=tuple(float(v) for v in f_i),
        residual_rms=tuple(float(v) for v in np.sqrt(np.mean(resid**2, axis=0))),
        n_samples=len(ds), n_blocks=nb,
        method=("per-rotor" if per_rotor else "shared") + f" linear LSQ, {block_s:g} s block bootstrap x{len(boot)}",
    )


def param_values(fit: ThrustCurveFit, autopilot: str = "px4") -> dict[str, float | None]:
    """Parameter name -> value as the autopilot names it (ArduPilot: MOT_THST_EXPO, MOT_THST_HOVER);
    None when the data does not identify the curve (see ThrustCurveFit.identified)."""
    if not fit.identified:
        keys = ("MOT_THST_EXPO", "MOT_THST_HOVER") if autopilot == "ardupilot" else ("THR_MDL_FAC", "MPC_THR_HOVER")
        return dict.fromkeys(keys)
    f = float(np.clip(fit.thr_mdl_fac.value, 0.0, 1.0))
    if autopilot == "ardupilot":
        return {"MOT_THST_EXPO": round(f, 4), "MOT_THST_HOVER": round(fit.hover_command.value, 4)}
    return {"THR_MDL_FAC": round(f, 4), "MPC_THR_HOVER": round(fit.hover_thrust.value, 4)}


def write_params_snippet(path, fit: ThrustCurveFit, autopilot: str = "px4", source: str = "") -> dict[str, float]:
    """QGroundControl .params snippet with the fitted values; intervals and provenance in the comments."""
    values = param_values(fit, autopilot)
    f, h = fit.thr_mdl_fac, fit.hover_thrust
    if not fit.identified:
        raise InsufficientDataError(
            f"thrust curve not identified by the data (factor {f.value:.3g}, 95% CI {f.ci95[0]:.3g}..{f.ci95[1]:.3g}); "
            "no parameter snippet written")
    comments = [
        f"px4mix fit from {source or 'flight data'}: {fit.n_samples} samples, {fit.method}",
        f"thrust-curve factor {f.value:.4f} (95% CI {f.ci95[0]:.4f} .. {f.ci95[1]:.4f})",
        f"hover thrust {h.value:.4f} (95% CI {h.ci95[0]:.4f} .. {h.ci95[1]:.4f}); hover ESC command "
        f"{fit.hover_command.value:.4f}",
        "per-rotor max thrust N: " + ", ".join(f"{e.value:.3f} [{e.ci95[0]:.3f}, {e.ci95[1]:.3f}]" for e in fit.t_max_n),
    ]
    write_qgc_params(path, values, comments)
    return values


def curve_from_baseline(art, vehicle: VehicleDescription) -> tuple[float, np.ndarray, np.ndarray]:
    """THR_MDL_FAC and per-rotor T_max implied by a fitted sqrt model w = k0 + sqrt(k1 + A u_n) (eq. 10).

    With x = k0 + sqrt(k0^2 + c T), k0 = -(1-f)/(2f) and c = 1/(f T_max): f_i = 1/(1 - 2 k0_i) and
    T_max_i = 1/(f_i c_i), c_i the projection of row A_i on the allocation row P_i scaled by the wrench std.
    Returns (mean f, per-rotor f, per-rotor T_max in N).
    """
    if art.kind == "nn":
        raise InsufficientDataError("curve_from_baseline needs a sqrt-baseline model, got an nn")
    P_n = vehicle.allocation_matrix() * np.asarray(art.meta["normalisation"]["wrench_std"])[None, :]
    out = art.meta["output"]
    off, sc = out.get("offset", 0.0), out.get("scale", 1.0)
    # off + sc (k0 + sqrt(k1 + A u)) = (off + sc k0) + sqrt(sc^2 k1 + sc^2 A u)
    A = art.weights["A"] * sc**2
    k0 = off + sc * art.weights["k0"]
    c = np.einsum("ij,ij->i", A, P_n) / np.einsum("ij,ij->i", P_n, P_n)
    f_i = 1.0 / (1.0 - 2.0 * k0)
    return float(f_i.mean()), f_i, 1.0 / (f_i * c)
