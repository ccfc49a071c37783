"""The thrust-curve model's terms: the speed-dependent thrust terms (translational lift, axial inflow, rotor
damping, optional quadratic drag), the battery and drag terms, their model-form variants, and the design and
normal equations that put them beside the curve (px4mix.models.thrust_curve fits them; the formulas are in its
docstring).

The design always has every slot (the curve columns, then ``EXTRA``); a ``Variant`` masks the ones it uses, so
the variants that only switch terms share one set of normal equations per motor lag."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from px4mix.models.dataset import MixerDataset, WrenchSource
from px4mix.models.thrust_regress import contiguous_runs, lag
from px4mix.vehicle import VehicleDescription

AERO_TERMS = ("lift", "inflow", "quad", "damping")
AERO_SLOTS = {"lift": ("lift",), "inflow": ("inflow",), "quad": ("quad",), "damping": ("damp_p", "damp_q")}
NOMINAL_AERO = frozenset({"lift", "inflow", "damping"})  # speed-dependent thrust terms in the nominal model
VARIANT_AERO = frozenset()  # ... and switched on as model-form alternatives
PROFILE_ROWS = 100_000  # samples the motor-lag profile uses
MAX_ROWS = 200_000  # normal equations from at most this many evenly spaced samples (the lag runs on all of them)
@dataclass(frozen=True)
class Variant:
    tau_s: float
    drag: bool
    battery: bool
    lift: bool = False  # translational lift: + |v_trans|^2 on F_z
    inflow: bool = False  # axial inflow: - v_axial * (sum of lagged commands) on F_z (rotor speed x climb rate)
    quad: bool = False  # quadratic airframe drag along z: - |v| v_axial on F_z
    damping: bool = False  # rotor damping: roll/pitch moments - p, - q times the summed command
    inflow_lagged: bool = False  # the inflow inside the motor lag: - Lag(v_axial * sum x) (alternative form)


# the slots after the curve columns, in this order (the design always has all of them; ``use`` masks them)
EXTRA = ("drag", "lift", "inflow", "inflow_lag", "quad", "damp_p", "damp_q", "bat_sq", "bat_lin")
N_EXTRA = len(EXTRA)


def slot(p: int, name: str) -> int:
    return p - N_EXTRA + EXTRA.index(name)


def variant_name(v: Variant) -> str:
    on = lambda x: "on" if x else "off"  # noqa: E731
    return (f"tau {v.tau_s * 1000:.0f} ms, drag {on(v.drag)}, battery {on(v.battery)}, lift {on(v.lift)}, "
            f"inflow {'inside the lag' if v.inflow_lagged else on(v.inflow)}, quadratic drag {on(v.quad)}, "
            f"rotor damping {on(v.damping)}")


# --- the data the terms are built from ---------------------------------------------------------------------

@dataclass
class FitData:
    Y: np.ndarray  # (N, 4) wrench as produced by the rotors
    x_lin: np.ndarray  # (N, n) smoothed command
    x_sq: np.ndarray  # (N, n) smoothed command^2
    v_axial: np.ndarray | None
    v_trans: np.ndarray | None
    rates: np.ndarray | None  # (N, 2) body p, q, rad/s
    dv: np.ndarray | None  # relative battery voltage deviation
    t_s: np.ndarray
    flight: np.ndarray
    runs: list
    w: np.ndarray  # (4,) row weights
    B: np.ndarray  # (4, n)
    drag_stated: bool

    def head(self, cut: int) -> "FitData":
        """The first ``cut`` samples (their own runs; the row weights of the whole)."""
        part = lambda a: None if a is None else a[:cut]  # noqa: E731
        return FitData(self.Y[:cut], self.x_lin[:cut], self.x_sq[:cut], part(self.v_axial), part(self.v_trans),
                       part(self.rates), part(self.dv), self.t_s[:cut], self.flight[:cut],
                       contiguous_runs(self.t_s[:cut], self.flight[:cut]), self.w, self.B, self.drag_stated)


def fit_data(ds: MixerDataset, vehicle: VehicleDescription, tau_used_in_u: float) -> FitData:
    n = vehicle.rotor_count
    if tau_used_in_u == 0 and ds.config.wrench_source in (WrenchSource.KINEMATIC, WrenchSource.ACCELEROMETER):
        Y = ds.u
    else:
        Y = ds.wrenches.get("kinematic_lagged", ds.u)
    if ds.y_smoothed is not None:
        x_lin, x_sq = ds.y_smoothed[:, :n], ds.y_smoothed[:, n:]
    else:
        x_lin, x_sq = ds.y, ds.y**2
    names = ds.feature_names
    v_ax = ds.x[:, names.index("v_axial_mps")] if "v_axial_mps" in names else None
    v_tr = ds.x[:, names.index("v_trans_mps")] if "v_trans_mps" in names else None
    pq = (ds.x[:, [names.index("p_radps"), names.index("q_radps")]] if {"p_radps", "q_radps"} <= set(names)
          else None)
    dv = None
    if "battery_v" in names:
        v = ds.x[:, names.index("battery_v")]
        if np.all(np.isfinite(v)) and v.mean() > 0 and np.std(v / v.mean()) > 0.005:
            dv = v / v.mean() - 1.0
    w = 1.0 / np.maximum(Y.std(axis=0), 1e-6)  # each component in units of its own spread
    w[0] = max(w[0], 1.0 / max(abs(Y[:, 0].mean()) * 0.05, 1e-6))  # hover-dominated F_z still counts
    return FitData(Y, x_lin, x_sq, v_ax, v_tr, pq, dv, ds.t_s, ds.flight, contiguous_runs(ds.t_s, ds.flight), w,
                   vehicle.wrench_matrix(), vehicle.drag_stated("SIH_KDV"))


# --- design and normal equations ---------------------------------------------------------------------------


def design(d: FitData, v: Variant, per_rotor: bool, rows: np.ndarray, lagged=None) -> tuple[np.ndarray, np.ndarray]:
    """(len(rows), 4, p) design with every slot [curve..., drag, bat_sq, bat_lin] and the mask of slots in use."""
    xl, xs, vx = lagged if lagged is not None else lagged_columns(d, v.tau_s)
    xl, xs = xl[rows], xs[rows]
    B = d.B
    if per_rotor:
        curve = [B[None, :, :] * xs[:, None, :], B[None, :, :] * xl[:, None, :]]
    else:
        curve = [(xs @ B.T)[:, :, None], (xl @ B.T)[:, :, None]]
    N = xl.shape[0]
    extra = np.zeros((N, 4, N_EXTRA))
    use = use_mask(d, v, sum(c.shape[2] for c in curve))
    on = dict(zip(EXTRA, use[-N_EXTRA:]))
    k = {name: EXTRA.index(name) for name in EXTRA}
    if on["drag"]:
        extra[:, 0, k["drag"]] = -d.v_axial[rows]
    if on["lift"]:
        extra[:, 0, k["lift"]] = d.v_trans[rows] ** 2
    if on["inflow"]:
        extra[:, 0, k["inflow"]] = -d.v_axial[rows] * xl.sum(1)  # sqrt(x) instead: the same on RotorPy
    if on["inflow_lag"]:
        extra[:, 0, k["inflow_lag"]] = -vx[rows]
    if on["damp_p"]:
        extra[:, 1, k["damp_p"]] = -d.rates[rows, 0] * xl.sum(1)
        extra[:, 2, k["damp_q"]] = -d.rates[rows, 1] * xl.sum(1)
    if on["quad"]:
        va = d.v_axial[rows]
        vt = d.v_trans[rows] if d.v_trans is not None else 0.0
        extra[:, 0, k["quad"]] = -np.hypot(va, vt) * va
    if on["bat_sq"]:
        extra[:, :, k["bat_sq"]] = (xs @ B.T) * d.dv[rows, None]
        extra[:, :, k["bat_lin"]] = (xl @ B.T) * d.dv[rows, None]
    return np.concatenate(curve + [extra], axis=2), use


def use_mask(d: FitData, v: Variant, n_curve: int) -> np.ndarray:
    """Mask of the design's slots a variant uses: the curve, and each extra term it has on and the data allow."""
    on = {"drag": v.drag and d.v_axial is not None, "lift": v.lift and d.v_trans is not None,
          "inflow": v.inflow and d.v_axial is not None, "quad": v.quad and d.v_axial is not None,
          "inflow_lag": v.inflow_lagged and d.v_axial is not None,
          "damp_p": v.damping and d.rates is not None, "damp_q": v.damping and d.rates is not None,
          "bat_sq": v.battery and d.dv is not None, "bat_lin": v.battery and d.dv is not None}
    return np.r_[np.ones(n_curve, dtype=bool), np.array([on[name] for name in EXTRA], dtype=bool)]


def all_terms(tau_s: float) -> Variant:
    """Every term on: one set of normal equations serves every variant of this lag (each solves its own slots)."""
    return Variant(tau_s, True, True, lift=True, inflow=True, quad=True, damping=True, inflow_lagged=True)


def lagged_columns(d: FitData, tau_s: float):
    """Lagged command, command^2 and (where the axial speed is known) axial speed x summed command, through one
    filter pass (its block loop is Python)."""
    n = d.x_lin.shape[1]
    cols = [d.x_lin, d.x_sq] + ([(d.v_axial * d.x_lin.sum(1))[:, None]] if d.v_axial is not None else [])
    y = lag(np.hstack(cols), d.t_s, d.runs, tau_s)
    return y[:, :n], y[:, n:2 * n], (y[:, 2 * n] if d.v_axial is not None else None)


def normal_equations(d: FitData, v: Variant, per_rotor: bool, rows: np.ndarray, groups: np.ndarray, n_groups: int):
    """Per-group normal equations G (g, p, p), h (g, p), the slots in use and the residual RMS per component."""
    lagged = lagged_columns(d, v.tau_s)
    G = h = use = None
    chunks = []
    for a in range(0, rows.size, 50_000):
        r = rows[a:a + 50_000]
        X, use = design(d, v, per_rotor, r, lagged)
        Xw = X * d.w[None, :, None]
        Yw = d.Y[r] * d.w[None, :]
        p = X.shape[2]
        if G is None:
            G, h = np.zeros((n_groups, p, p)), np.zeros((n_groups, p))
        g = groups[r]  # rows are in time order, so each block is one contiguous run: one GEMM per block
        cut = np.r_[0, np.flatnonzero(np.diff(g)) + 1, len(r)]
        for a, b in zip(cut[:-1], cut[1:]):
            Xs = Xw[a:b].reshape(-1, p)
            G[g[a]] += Xs.T @ Xs
            h[g[a]] += Xs.T @ Yw[a:b].reshape(-1)
        chunks.append((r, X))
    return G, h, use, chunks


# --- model-form variants -----------------------------------------------------------------------------------

def weak_term(theta: np.ndarray, cov_data: np.ndarray, idx) -> bool:
    """Joint Wald test of a term's coefficients, ~3 sigma: True where the data do not demand the term."""
    idx = list(idx)
    c = cov_data[np.ix_(idx, idx)]
    chi2 = float(theta[idx] @ np.linalg.lstsq(c + 1e-300 * np.eye(len(idx)), theta[idx], rcond=None)[0])
    return chi2 < {1: 9.0, 2: 11.8}[len(idx)]


def assumption_variants(nominal: Variant, d: FitData, theta: np.ndarray, cov_data: np.ndarray, use: np.ndarray,
                        tau_sd: float, tau_alt: float | None, aero_variants) -> list[Variant]:
    """The plausible alternative models whose spread around ``nominal`` is model-form error: the lag one standard
    error either side (and a second lag the data or the description argue for), and each structural term toggled
    where the data do not demand it (|coefficient| < 3 sd: dropping a term the data clearly need is not a
    plausible alternative model, it is a worse one)."""
    p = theta.size
    alts = [replace(nominal, tau_s=max(nominal.tau_s - tau_sd, 0.0)), replace(nominal, tau_s=nominal.tau_s + tau_sd)]
    if tau_alt is not None and abs(tau_alt - nominal.tau_s) > tau_sd:
        alts.append(replace(nominal, tau_s=tau_alt))
    if d.v_axial is not None and (d.drag_stated or weak_term(theta, cov_data, [slot(p, "drag")])):
        alts.append(replace(nominal, drag=not nominal.drag))
    if d.dv is not None and weak_term(theta, cov_data, [slot(p, "bat_sq"), slot(p, "bat_lin")]):
        alts.append(replace(nominal, battery=False))
    for term in AERO_TERMS:  # the speed-dependent thrust terms: toggled where the data allow
        idx = [slot(p, t) for t in AERO_SLOTS[term]]
        if getattr(nominal, term) and use[idx[0]] and weak_term(theta, cov_data, idx):
            alts.append(replace(nominal, **{term: False}))
    if nominal.inflow and use[slot(p, "inflow")]:
        # where in the chain the inflow acts is itself uncertain: on the lagged rotor (RotorPy: rotor speed x climb
        # rate) or before the lag, as a gain on the command (px4mix's own simulator); the two differ by about
        # tau x the vertical acceleration, which correlates with the thrust and so with the curvature
        alts.append(replace(nominal, inflow=False, inflow_lagged=True))
    for term in aero_variants:  # terms off in the nominal model: switched on as a model-form alternative
        if not getattr(nominal, term):
            alts.append(replace(nominal, **{term: True}))
    return alts
