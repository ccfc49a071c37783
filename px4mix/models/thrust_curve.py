"""Thrust-curve identification with intervals that include model-form error, and priors that say what they assume.

Model (per rotor i, ESC command x_i in [0, 1], PX4's THR_MDL_FAC form, REFERENCE.md section 3):
  static thrust    T_i* = alpha_i x_i^2 + beta_i x_i,  T_max,i = alpha_i + beta_i,  f = sum alpha / sum T_max
  motor lag        T_i = Lag_tau(T_i*), first order (SIH_T_TAU): the lag filters the command terms x^2 and x, so
                   the model stays linear in (alpha, beta); the kinematic wrench is used as the rotors produced it
  drag along z     F_z,kinematic = sum T_i up_i - k v_axial (k fitted unless SIH_KDV is stated and added back)
  speed-dependent thrust (one model with the curve; each a coefficient fitted on the data):
                   translational lift  + c_h |v_trans|^2 on F_z (thrust grows with in-plane airspeed)
                   axial inflow        - c_z v_axial sum_i x_i on F_z (rotor speed x climb rate: a climb lowers
                                       the thrust, a descent raises it; the lagged command stands for rotor speed).
                                       Variant: the inflow inside the lag, - c_z Lag(v_axial sum_i x_i) (a gain on
                                       the command, as px4mix's own simulator has it); they differ by ~ tau x the
                                       vertical acceleration, which correlates with the thrust (up to 0.03 in f)
                   rotor damping       - c_p p sum_i x_i on M_x, - c_q q sum_i x_i on M_y (the same inflow at
                                       each rotor's own axial speed, omega x r_i)
                   (optional, off: quadratic airframe drag - |v| v_axial on F_z.) Without them the curve absorbs
                   them: on RotorPy flights with drag + translational lift THR_MDL_FAC came out 0.03 low and
                   15 % of the 95 % intervals missed (BENCHMARKS.md, fitting session 5). Ground speed stands for
                   airspeed: wind is not modelled (wind shows up as spread across flights).
  battery          T_i* (1 + kappa dV), dV = V / mean(V) - 1: two shared terms x^2 dV, x dV (when V varies)
  wrench           u = B T (B = vehicle.wrench_matrix()), all four components weighted by their spread
Per-rotor alpha_i, beta_i when the per-rotor design is well conditioned, else one curve shared by all rotors.

Uncertainty, as a Gaussian on the parameters: block bootstrap over contiguous time (noise, time correlation) +
spread across flights (or quarters of one flight) + spread across model assumptions (lag +-1 standard error, drag on/off,
battery term on/off, each speed-dependent term on/off where the data do not demand it, the inflow before or after
the motor lag). Priors: the stated mass and CA_ROTORn_CT (else a stated SIH_T_MAX) give the mean T_max with a
stated relative uncertainty (PRIOR_SD_*), combined with the data as a Gaussian update. Derived values come from
draws of the posterior truncated to the physical range (0 <= f <= 1, T_max > 0, hover thrust < 1): no value outside
it is ever reported. When the 95 % interval of THR_MDL_FAC is wider than IDENTIFIED_CI_WIDTH the values are null
with the reason (command span, condition number) and the manoeuvre that would separate T_max from the curvature.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.frames import GRAVITY_MPS2
from px4mix.models.dataset import MixerDataset, WrenchSource
from px4mix.vehicle import VehicleDescription

IDENTIFIED_CI_WIDTH = 0.12  # widest 95 % interval of THR_MDL_FAC still reported as a value
PRIOR_SD_MASS = 0.02  # relative 1-sigma of a stated SIH_MASS (a weighed vehicle; payload and battery vary)
PRIOR_SD_TMAX = 0.05  # relative 1-sigma of a stated CA_ROTORn_CT / SIH_T_MAX (a thrust-stand or datasheet value)
PX4_DEFAULT_CT = 6.5
MIN_PHYSICAL = 0.2  # below this fraction of physical posterior draws the static curve does not explain the data
TAU_SPREAD = 0.2  # relative 1-sigma of a stated SIH_T_TAU (combined with the lag the data show)
PER_ROTOR_MAX_COND = 1e4  # column-normalised condition number up to which per-rotor curves are fitted
N_DRAWS = 4000
AERO_TERMS = ("lift", "inflow", "quad", "damping")
AERO_SLOTS = {"lift": ("lift",), "inflow": ("inflow",), "quad": ("quad",), "damping": ("damp_p", "damp_q")}
NOMINAL_AERO = frozenset({"lift", "inflow", "damping"})  # speed-dependent thrust terms in the nominal model
VARIANT_AERO = frozenset()  # ... and switched on as model-form alternatives
SWEEP = ("fly a throttle sweep (climbs and descents across the throttle range, or PX4's system-identification "
         "flight) so the commands span >= 0.3")


@dataclass(frozen=True)
class Estimate:
    value: float | None
    ci95: tuple[float, float] | None
    reason: str | None = None  # why the value is null

    def to_json(self) -> dict:
        d = {"value": self.value, "ci95": list(self.ci95) if self.ci95 is not None else None}
        if self.reason:
            d["reason"] = self.reason
        return d


NULL = Estimate(None, None)


@dataclass(frozen=True)
class ThrustCurveFit:
    thr_mdl_fac: Estimate  # f, shared by all rotors (also MOT_THST_EXPO)
    t_max_n: tuple[Estimate, ...]  # per rotor, N
    hover_thrust: Estimate  # MPC_THR_HOVER: thrust-linear collective at hover, m g / sum(T_max up_i)
    hover_command: Estimate  # ESC command at hover through the fitted curve
    thrust_to_weight: Estimate
    per_rotor_fac: tuple[float | None, ...]
    residual_rms: tuple[float, ...]  # per wrench component, N / N m
    n_samples: int
    n_blocks: int
    method: str
    reason: str | None = None  # why THR_MDL_FAC is not identified
    diagnostics: dict = field(default_factory=dict)

    @property
    def identified(self) -> bool:
        return self.thr_mdl_fac.value is not None

    def to_json(self) -> dict:
        return {"thr_mdl_fac": self.thr_mdl_fac.to_json(), "t_max_n": [e.to_json() for e in self.t_max_n],
                "hover_thrust": self.hover_thrust.to_json(), "hover_command": self.hover_command.to_json(),
                "thrust_to_weight": self.thrust_to_weight.to_json(), "per_rotor_fac": list(self.per_rotor_fac),
                "residual_rms": list(self.residual_rms), "n_samples": self.n_samples, "n_blocks": self.n_blocks,
                "method": self.method, "identified": self.identified, "reason": self.reason,
                "diagnostics": self.diagnostics}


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


def _slot(p: int, name: str) -> int:
    return p - N_EXTRA + EXTRA.index(name)


def _variant_name(v: Variant) -> str:
    on = lambda x: "on" if x else "off"  # noqa: E731
    return (f"tau {v.tau_s * 1000:.0f} ms, drag {on(v.drag)}, battery {on(v.battery)}, lift {on(v.lift)}, "
            f"inflow {'inside the lag' if v.inflow_lagged else on(v.inflow)}, quadratic drag {on(v.quad)}, "
            f"rotor damping {on(v.damping)}")


# --- regressors --------------------------------------------------------------------------------------------------

def _runs(t_s: np.ndarray, flight: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs (same flight, no time gap > 1.5 median steps): the lag filter restarts at each."""
    if t_s.size == 0:
        return []
    dt = np.diff(t_s)
    step = np.median(dt[dt > 0]) if np.any(dt > 0) else 1.0
    cut = np.flatnonzero((np.diff(flight) != 0) | (dt > 1.5 * step) | (dt <= 0)) + 1
    return list(zip(np.r_[0, cut], np.r_[cut, t_s.size]))


def _first_order(x: np.ndarray, c: float, L: int = 64) -> np.ndarray:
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
        out[a:b] = _first_order(x[a:b], float(np.exp(-step / tau_s)))
    return out


@dataclass
class _Data:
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


def _data(ds: MixerDataset, vehicle: VehicleDescription, tau_used_in_u: float) -> _Data:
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
    return _Data(Y, x_lin, x_sq, v_ax, v_tr, pq, dv, ds.t_s, ds.flight, _runs(ds.t_s, ds.flight), w, vehicle.wrench_matrix(),
                 vehicle.drag_stated("SIH_KDV"))


PROFILE_ROWS = 100_000  # samples the motor-lag profile uses
MAX_ROWS = 200_000  # normal equations from at most this many evenly spaced samples (the lag runs on all of them)


def _design(d: _Data, v: Variant, per_rotor: bool, rows: np.ndarray, lagged=None) -> tuple[np.ndarray, np.ndarray]:
    """(len(rows), 4, p) design with every slot [curve..., drag, bat_sq, bat_lin] and the mask of slots in use."""
    xl, xs, vx = lagged if lagged is not None else _lagged(d, v.tau_s)
    xl, xs = xl[rows], xs[rows]
    B = d.B
    if per_rotor:
        curve = [B[None, :, :] * xs[:, None, :], B[None, :, :] * xl[:, None, :]]
    else:
        curve = [(xs @ B.T)[:, :, None], (xl @ B.T)[:, :, None]]
    N = xl.shape[0]
    extra = np.zeros((N, 4, N_EXTRA))
    use = _use(d, v, sum(c.shape[2] for c in curve))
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


def _use(d: _Data, v: Variant, n_curve: int) -> np.ndarray:
    """Mask of the design's slots a variant uses: the curve, and each extra term it has on and the data allow."""
    on = {"drag": v.drag and d.v_axial is not None, "lift": v.lift and d.v_trans is not None,
          "inflow": v.inflow and d.v_axial is not None, "quad": v.quad and d.v_axial is not None,
          "inflow_lag": v.inflow_lagged and d.v_axial is not None,
          "damp_p": v.damping and d.rates is not None, "damp_q": v.damping and d.rates is not None,
          "bat_sq": v.battery and d.dv is not None, "bat_lin": v.battery and d.dv is not None}
    return np.r_[np.ones(n_curve, dtype=bool), np.array([on[name] for name in EXTRA], dtype=bool)]


def _all_terms(tau_s: float) -> Variant:
    """Every term on: one set of normal equations serves every variant of this lag (each solves its own slots)."""
    return Variant(tau_s, True, True, lift=True, inflow=True, quad=True, damping=True, inflow_lagged=True)


def _lagged(d: _Data, tau_s: float):
    """Lagged command, command^2 and (where the axial speed is known) axial speed x summed command, through one
    filter pass (its block loop is Python)."""
    n = d.x_lin.shape[1]
    cols = [d.x_lin, d.x_sq] + ([(d.v_axial * d.x_lin.sum(1))[:, None]] if d.v_axial is not None else [])
    y = lag(np.hstack(cols), d.t_s, d.runs, tau_s)
    return y[:, :n], y[:, n:2 * n], (y[:, 2 * n] if d.v_axial is not None else None)


def _blocks(t_s, flight, block_s: float) -> np.ndarray:
    block = np.zeros(t_s.size, dtype=np.int64)
    nb = 0
    for fl in np.unique(flight):
        sel = np.flatnonzero(flight == fl)
        b = np.floor((t_s[sel] - t_s[sel].min()) / block_s).astype(np.int64)
        _, b = np.unique(b, return_inverse=True)
        block[sel] = b + nb
        nb += int(b.max()) + 1
    return block


def _normal_eq(d: _Data, v: Variant, per_rotor: bool, rows: np.ndarray, groups: np.ndarray, n_groups: int):
    """Per-group normal equations G (g, p, p), h (g, p), the slots in use and the residual RMS per component."""
    lagged = _lagged(d, v.tau_s)
    G = h = use = None
    chunks = []
    for a in range(0, rows.size, 50_000):
        r = rows[a:a + 50_000]
        X, use = _design(d, v, per_rotor, r, lagged)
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


def _resid_rms(d: _Data, chunks, theta) -> np.ndarray:
    ss, n = np.zeros(4), 0
    for r, X in chunks:
        e = d.Y[r] - X @ theta
        ss += (e**2).sum(0)
        n += len(r)
    return np.sqrt(ss / max(n, 1))


def _solve(G: np.ndarray, h: np.ndarray, use: np.ndarray) -> np.ndarray:
    theta = np.zeros(G.shape[0])
    idx = np.flatnonzero(use)
    Gs = G[np.ix_(idx, idx)]
    scale = np.sqrt(np.maximum(np.diag(Gs), 1e-300))
    sol = np.linalg.lstsq(Gs / np.outer(scale, scale), h[idx] / scale, rcond=1e-12)[0] / scale
    theta[idx] = sol
    return theta


def _cond(chunks, w: np.ndarray, use: np.ndarray, n_curve: int) -> float:
    """Condition number of the column-normalised curve columns (first chunk: up to 50,000 samples)."""
    X = chunks[0][1]
    Xf = (X * w[None, :, None]).reshape(-1, X.shape[2])[:, np.flatnonzero(use)[:n_curve]]
    Xf = Xf / np.maximum(np.linalg.norm(Xf, axis=0), 1e-300)
    sv = np.linalg.svd(Xf, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _corr_time(e: np.ndarray) -> float:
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


def profile_tau(point, d: _Data, grid=tuple(np.arange(0.0, 0.151, 0.01))) -> tuple[float, float]:
    """Motor time constant with the smallest weighted residual (10 ms grid, then 2 ms around its best, then a
    parabola) and its standard error: the profile's curvature with the residuals' correlation time counted,
    Delta SSE = SSE_min / N_eff per unit chi^2."""
    def sse(tau):
        _, _, _, chunks, th = point(float(tau))
        return float(np.sum((_resid_rms(d, chunks, th) * d.w) ** 2)), chunks, th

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
    n_eff = max(sum(len(c[0]) for c in chunks) / _corr_time(e), 2.0)
    if curv is None or curv <= 0:
        return best, max(0.5 * best, 0.01)
    return best, float(np.sqrt(2.0 * s_min / n_eff / curv))


# --- priors --------------------------------------------------------------------------------------------------------

def t_max_prior(vehicle: VehicleDescription) -> tuple[float, str] | None:
    """Stated per-rotor maximum thrust, N: CA_ROTORn_CT unless all are PX4's default 6.5, else a stated SIH_T_MAX."""
    p = vehicle.params
    cts = [p.get(f"CA_ROTOR{i}_CT") for i in range(vehicle.rotor_count)]
    if all(c is not None for c in cts) and not all(abs(float(c) - PX4_DEFAULT_CT) < 1e-9 for c in cts):
        return float(np.mean(cts)), "CA_ROTORn_CT"
    if vehicle.stated("SIH_T_MAX"):
        return float(vehicle.max_thrust_n), "SIH_T_MAX"
    return None


# --- the fit -------------------------------------------------------------------------------------------------------

def fit_thrust_curve(ds: MixerDataset, vehicle: VehicleDescription, *, n_boot: int = 200, block_s: float = 2.0,
                     seed: int = 0, tau_s: float | None = None, prior_sd_mass: float = PRIOR_SD_MASS,
                     prior_sd_tmax: float = PRIOR_SD_TMAX, use_priors: bool = True,
                     aero_terms=None, aero_variants=None) -> ThrustCurveFit:
    """Identify THR_MDL_FAC, per-rotor T_max and the hover thrust; see the module docstring.

    ``tau_s``: motor time constant; default the stated SIH_T_TAU, else the best of 0-80 ms on the data.
    ``n_boot`` = 0 gives the point estimate with model-form spread only (no bootstrap)."""
    from px4mix.models.dataset import motor_tau

    aero_terms = NOMINAL_AERO if aero_terms is None else frozenset(aero_terms)
    aero_variants = VARIANT_AERO if aero_variants is None else frozenset(aero_variants)
    n = vehicle.rotor_count
    if ds.n_motors != n:
        raise InsufficientDataError(f"dataset has {ds.n_motors} motors, vehicle '{vehicle.name}' has {n}")
    if len(ds) < 20:
        raise InsufficientDataError(f"thrust-curve fit needs >= 20 samples, got {len(ds)}")
    tau_in_u = motor_tau(vehicle, ds.config)
    d = _data(ds, vehicle, tau_in_u)
    drag_free = not d.drag_stated and d.v_axial is not None
    have_bat = d.dv is not None
    groups = _blocks(d.t_s, d.flight, block_s)
    nb = int(groups.max()) + 1
    rows = np.arange(len(ds))[:: max(1, -(-len(ds) // MAX_ROWS))]

    cache: dict = {}

    def point(v: Variant, per_rotor: bool, keep: bool = False):
        """Normal equations of all terms at this lag (cached: the variants that only switch terms share them),
        solved for ``v``'s slots; ``keep`` also returns the design chunks (for the residuals)."""
        key = (float(v.tau_s), per_rotor)
        chunks = None
        if keep or key not in cache:
            G, h, _, chunks = _normal_eq(d, _all_terms(v.tau_s), per_rotor, rows, groups, nb)
            cache[key] = (G, h)
            chunks = chunks if keep else None
        G, h = cache[key]
        use = _use(d, v, 2 * n if per_rotor else 2)
        return G, h, use, chunks, _solve(G.sum(0), h.sum(0), use)

    # per-rotor curves only where the data separate the rotors (the condition number barely depends on the lag)
    tau_guess = float(vehicle.motor_tau_s) if vehicle.stated("SIH_T_TAU") else 0.04
    aero = {t: t in aero_terms for t in AERO_TERMS}
    v_guess = Variant(tau_guess, drag_free, have_bat, **aero)
    lag_guess = _lagged(d, tau_guess)
    cond_shared = _cond([(None, _design(d, v_guess, False, rows[:50_000], lag_guess)[0])], d.w,
                        _use(d, v_guess, 2), 2)
    cond_rotor = _cond([(None, _design(d, v_guess, True, rows[:50_000], lag_guess)[0])], d.w,
                       _use(d, v_guess, 2 * n), 2 * n)
    per_rotor = cond_rotor < PER_ROTOR_MAX_COND
    del lag_guess
    # lag: profiled on the data (the wrench carries it; a wrong lag biases the curvature), combined with a stated
    # SIH_T_TAU (+-TAU_SPREAD); the lag variants below sit one standard error either side
    tau_alt = None  # a second lag the data or the description argue for: their disagreement is model-form error
    if tau_s is None:
        # the profile on at most PROFILE_ROWS contiguous samples (whole flights first): 22 fits of all of a
        # 1M-sample dataset cost more than the rest of the identification
        cut = int(min(len(ds), PROFILE_ROWS))
        dp = _Data(d.Y[:cut], d.x_lin[:cut], d.x_sq[:cut], None if d.v_axial is None else d.v_axial[:cut],
                   None if d.v_trans is None else d.v_trans[:cut], None if d.rates is None else d.rates[:cut],
                   None if d.dv is None else d.dv[:cut], d.t_s[:cut], d.flight[:cut], _runs(d.t_s[:cut], d.flight[:cut]),
                   d.w, d.B, d.drag_stated)
        gp = groups[:cut]
        nbp = int(gp.max()) + 1
        rows_p = np.arange(cut)[:: max(1, -(-cut // MAX_ROWS))]

        def point_p(tau):
            v = Variant(tau, drag_free, have_bat, **aero)
            Gp, hp, use_p, chunks_p = _normal_eq(dp, v, per_rotor, rows_p, gp, nbp)
            return Gp, hp, use_p, chunks_p, _solve(Gp.sum(0), hp.sum(0), use_p)

        tau_p, sd_p = profile_tau(point_p, dp)
        if vehicle.stated("SIH_T_TAU") and vehicle.motor_tau_s > 0:
            tau_s, tau_sd = float(vehicle.motor_tau_s), TAU_SPREAD * float(vehicle.motor_tau_s)
            tau_alt = tau_p
            tau_src = (f"SIH_T_TAU stated, +-{100 * TAU_SPREAD:.0f} %; the data's best lag "
                       f"{tau_p * 1000:.0f} +- {sd_p * 1000:.0f} ms is a variant")
        else:
            tau_s, tau_sd = tau_p, sd_p
            tau_src = f"profiled on the data: {tau_p * 1000:.0f} +- {sd_p * 1000:.0f} ms"
    else:
        tau_sd, tau_src = TAU_SPREAD * tau_s, "given"
    nominal = Variant(float(tau_s), drag_free, have_bat, **aero)
    G, h, use, chunks, theta = point(nominal, per_rotor, keep=True)
    n_curve = 2 * n if per_rotor else 2
    rr = tuple(float(v) for v in _resid_rms(d, chunks, theta))
    del chunks
    # 1. noise: block bootstrap of the nominal model
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(n_boot):
        c = rng.multinomial(nb, np.full(nb, 1.0 / nb)).astype(float)
        boot.append(_solve(np.tensordot(c, G, 1), c @ h, use))
    p = theta.size
    cov_boot = np.cov(np.array(boot).T) if len(boot) >= 10 else np.zeros((p, p))
    # 2. spread across flights (or quarters of a single flight)
    flights = np.unique(d.flight)
    if len(flights) >= 2:
        unit = d.flight
    else:
        q = np.floor(4 * (d.t_s - d.t_s.min()) / max(np.ptp(d.t_s), 1e-9)).clip(0, 3).astype(int)
        unit = q
    per_unit = []
    for u_ in np.unique(unit):
        gsel = np.unique(groups[unit == u_])
        if (unit == u_).sum() >= 50:
            per_unit.append(_solve(G[gsel].sum(0), h[gsel].sum(0), use))
    J = len(per_unit)
    cov_units = np.cov(np.array(per_unit).T) / J if J >= 2 else np.zeros((p, p))
    # 3. spread across model assumptions
    alts = [replace(nominal, tau_s=max(nominal.tau_s - tau_sd, 0.0)), replace(nominal, tau_s=nominal.tau_s + tau_sd)]
    if tau_alt is not None and abs(tau_alt - nominal.tau_s) > tau_sd:
        alts.append(replace(nominal, tau_s=tau_alt))
    # a structural term is toggled only where the data do not demand it (|coefficient| < 3 sd): dropping a term
    # the data clearly need is not a plausible alternative model, it is a worse one
    cov_data = cov_boot + cov_units

    def weak(idx) -> bool:  # joint Wald test of the term's coefficients, ~3 sigma
        idx = list(idx)
        c = cov_data[np.ix_(idx, idx)]
        chi2 = float(theta[idx] @ np.linalg.lstsq(c + 1e-300 * np.eye(len(idx)), theta[idx], rcond=None)[0])
        return chi2 < {1: 9.0, 2: 11.8}[len(idx)]

    if d.v_axial is not None and (d.drag_stated or weak([_slot(p, "drag")])):
        alts.append(replace(nominal, drag=not nominal.drag))
    if have_bat and weak([_slot(p, "bat_sq"), _slot(p, "bat_lin")]):
        alts.append(replace(nominal, battery=False))
    for term in AERO_TERMS:  # the speed-dependent thrust terms: toggled where the data allow
        idx = [_slot(p, t) for t in AERO_SLOTS[term]]
        if getattr(nominal, term) and use[idx[0]] and weak(idx):
            alts.append(replace(nominal, **{term: False}))
    if nominal.inflow and use[_slot(p, "inflow")]:
        # where in the chain the inflow acts is itself uncertain: on the lagged rotor (RotorPy: rotor speed x climb
        # rate) or before the lag, as a gain on the command (px4mix's own simulator); the two differ by about
        # tau x the vertical acceleration, which correlates with the thrust and so with the curvature
        alts.append(replace(nominal, inflow=False, inflow_lagged=True))
    for term in aero_variants:  # terms off in the nominal model: switched on as a model-form alternative
        if not getattr(nominal, term):
            alts.append(replace(nominal, **{term: True}))
    dev = []
    for v in alts:
        Gv, hv, use_v, _, th_v = point(v, per_rotor)
        dev.append(th_v - theta)
    dev = np.array(dev)
    cov_assump = dev.T @ dev / len(dev) if len(dev) else np.zeros((p, p))
    cov = cov_boot + cov_units + cov_assump
    # priors on the mean T_max, in the data's newtons (computed with the stated mass)
    prior = t_max_prior(vehicle) if use_priors else None
    mass_stated = vehicle.stated("SIH_MASS")
    priors = {"mass": {"value": vehicle.mass_kg, "sd_rel": prior_sd_mass, "source": "SIH_MASS"} if mass_stated else None,
              "t_max": None}
    theta_post, cov_post = theta.copy(), cov.copy()
    if prior is not None and mass_stated:
        a = np.zeros(p)
        a[:n_curve] = 1.0 / n if per_rotor else 1.0
        sd = prior[0] * np.hypot(prior_sd_tmax, prior_sd_mass)
        s = float(a @ cov @ a) + sd**2
        k = cov @ a / s
        theta_post = theta + k * (prior[0] - a @ theta)
        cov_post = cov - np.outer(k, a @ cov)
        priors["t_max"] = {"value": prior[0], "sd_rel": prior_sd_tmax, "source": prior[1]}
    # derived values from draws of the posterior, truncated to the physical range
    up = -vehicle.rotor_axes_frd[:, 2]
    cov_post = 0.5 * (cov_post + cov_post.T)
    draws = rng.multivariate_normal(theta_post, cov_post + 1e-18 * np.eye(p), size=N_DRAWS, method="eigh")

    def derived(th: np.ndarray):
        th = np.atleast_2d(th)
        if per_rotor:
            al, be = th[:, :n], th[:, n:2 * n]
        else:
            al, be = np.repeat(th[:, :1], n, 1), np.repeat(th[:, 1:2], n, 1)
        tm = al + be
        f = al.sum(1) / tm.sum(1)
        hover = vehicle.mass_kg * GRAVITY_MPS2 / (tm * up).sum(1)
        return f, tm, hover, al / np.where(tm != 0, tm, np.nan)

    f_d, tm_d, hov_d, fi_d = derived(draws)
    phys = (f_d >= 0) & (f_d <= 1) & np.all(tm_d > 0, axis=1) & (hov_d > 0) & (hov_d < 1)
    frac_phys = float(phys.mean())
    f_pt, tm_pt, hov_pt, fi_pt = (v[0] for v in derived(theta_post))
    sd_f = {}
    for name, cv in (("noise (block bootstrap)", cov_boot), ("across flights", cov_units),
                     ("across lag/drag/battery assumptions", cov_assump)):
        dd = rng.multivariate_normal(theta, 0.5 * (cv + cv.T) + 1e-18 * np.eye(p), size=500, method="eigh")
        sd_f[name] = float(np.nanstd(derived(dd)[0]))
    cmd = ds.y.mean(axis=1)
    span = [float(np.percentile(cmd, 1)), float(np.percentile(cmd, 99))]
    diag = {"command_span": span, "condition_number": cond_shared, "condition_number_per_rotor": cond_rotor,
            "per_rotor": per_rotor, "tau_s": nominal.tau_s, "tau_sd_s": tau_sd, "tau_source": tau_src,
            "drag": ({"fitted_n_per_mps": float(theta[_slot(p, "drag")])} if nominal.drag else
                     {"stated_n_per_mps": vehicle.drag_linear_n_per_mps} if d.drag_stated else None),
            "speed_terms": {  # fitted coefficients (sd: noise + across flights), None where the term is off
                name: ({"value": float(theta[_slot(p, slot)]), "sd": float(np.sqrt(max(cov_data[_slot(p, slot), _slot(p, slot)], 0))),
                        "unit": unit} if use[_slot(p, slot)] else None)
                for name, slot, unit in (("lift", "lift", "N per (m/s)^2 of transverse speed"),
                                         ("inflow", "inflow", "N per m/s of axial speed per unit summed command"),
                                         ("damping_roll", "damp_p", "N m per rad/s per unit summed command"),
                                         ("damping_pitch", "damp_q", "N m per rad/s per unit summed command"),
                                         ("quadratic_drag", "quad", "N per (m/s)^2"))},
            "battery_kappa": (float((theta[_slot(p, "bat_sq")] + theta[_slot(p, "bat_lin")])
                                    / max(theta[:n_curve].sum() / (n if per_rotor else 1), 1e-9))
                              if nominal.battery else None),
            "priors": priors, "physical_fraction": frac_phys, "thr_mdl_fac_sd_by_source": sd_f,
            "n_flights_or_parts": J, "unconstrained_thr_mdl_fac": float(f_pt),
            "thr_mdl_fac_by_assumption": {_variant_name(v): float(derived(theta + dv_)[0][0])
                                          for v, dv_ in zip([nominal] + alts, [np.zeros(p)] + list(dev))}}

    def est(samples: np.ndarray, value: float, lo_hi=None) -> Estimate:
        s = samples[phys]
        lo, hi = np.percentile(s, [2.5, 97.5])
        if lo_hi is not None:
            value = float(np.clip(value, *lo_hi))
        # the interval always holds the point estimate (at a physical bound the truncated draws may not)
        return Estimate(float(value), (float(min(lo, value)), float(max(hi, value))))

    method = (("per-rotor" if per_rotor else "shared") + f" curve, lag {nominal.tau_s * 1000:.0f} +- {tau_sd * 1000:.0f} ms ({tau_src})"
              + (", drag fitted" if nominal.drag else ", stated drag" if d.drag_stated else "")
              + (", battery term" if nominal.battery else "")
              + (f", prior on T_max from {prior[1]} +-{100 * prior_sd_tmax:.0f} % and SIH_MASS +-{100 * prior_sd_mass:.0f} %"
                 if priors["t_max"] else "")
              + f"; {len(boot)} block bootstraps ({block_s:g} s), spread over {J} flights/parts and {len(alts)} "
              "assumption variants")
    if frac_phys < MIN_PHYSICAL:
        why = (f"a static thrust curve does not explain these data: only {100 * frac_phys:.0f} % of the posterior is "
               f"physical (unconstrained THR_MDL_FAC {f_pt:.3g}); unmodelled effects (ground effect, inflow, battery) "
               f"or wrong mass/inertia dominate")
        return _null(why, diag, rr, len(ds), nb, method, n)
    f_est = est(f_d, f_pt, (0.0, 1.0))
    hover = est(hov_d, hov_pt)
    twr = est(1.0 / hov_d, 1.0 / hov_pt)
    width = f_est.ci95[1] - f_est.ci95[0]
    if width > IDENTIFIED_CI_WIDTH:
        main = max(sd_f, key=sd_f.get)
        head = (f"THR_MDL_FAC not identified: 95 % interval {f_est.ci95[0]:.2f}-{f_est.ci95[1]:.2f} is wider than "
                f"{IDENTIFIED_CI_WIDTH:g}")
        wide_span = span[1] - span[0] >= 0.3
        if main.startswith("across lag") and wide_span:
            why = (f"{head}, mostly from the model assumptions (sd {sd_f[main]:.3f} {main}): effects the curve "
                   "does not model (ground effect, wind, battery) shift it; fly away from the ground at steady "
                   "battery, or fit a mixer with features instead")
        elif main == "across flights" and wide_span:
            why = (f"{head}, mostly because the flights disagree (sd {sd_f[main]:.3f} across {J} flights/parts; "
                   f"commands span {span[0]:.2f}-{span[1]:.2f}, condition number {cond_shared:.0f}): with this few "
                   "flights the spread between them is itself uncertain. To pin it down fly more flights of the same "
                   "vehicle, each with a throttle sweep (climbs and descents), in calm air")
        else:
            why = (f"{head}. The commands span {span[0]:.2f}-{span[1]:.2f} (1st-99th percentile), where x^2 and x "
                   f"are nearly collinear (condition number {cond_shared:.0f}): the data trade T_max against the "
                   f"curvature. To separate them {SWEEP}"
                   + ("" if priors["t_max"] else "; or state CA_ROTORn_CT and SIH_MASS (used as priors)"))
        out = _null(why, diag, rr, len(ds), nb, method, n)
        return ThrustCurveFit(out.thr_mdl_fac, out.t_max_n, hover, NULL, twr, out.per_rotor_fac, rr, len(ds), nb,
                              method, why, {**diag, "thr_mdl_fac_ci95_if_forced": list(f_est.ci95)})
    mass_draw = np.exp(prior_sd_mass * rng.standard_normal(N_DRAWS)) if mass_stated else np.ones(N_DRAWS)
    t_max = []
    for i in range(n):
        if not mass_stated:
            t_max.append(Estimate(None, None, "SIH_MASS not stated: the data give thrust per unit mass; "
                                              f"thrust-to-weight ratio {twr.value:.3f} instead"))
        else:
            t_max.append(est(tm_d[:, i] * mass_draw, tm_pt[i]))
    from px4mix.models.synthetic import invert_thrust_curve

    xh = np.array([invert_thrust_curve(np.array([hh]), ff)[0] for hh, ff in zip(hov_d[phys][:1000], f_d[phys][:1000])])
    xh_pt = float(invert_thrust_curve(np.array([hover.value]), f_est.value)[0])
    lo, hi = np.percentile(xh, [2.5, 97.5])
    h_cmd = Estimate(xh_pt, (float(min(lo, xh_pt)), float(max(hi, xh_pt))))
    per_fac = tuple(float(np.clip(v, 0, 1)) if np.isfinite(v) and -0.05 <= v <= 1.05 else None for v in fi_pt) \
        if per_rotor else (f_est.value,) * n
    return ThrustCurveFit(f_est, tuple(t_max), hover, h_cmd, twr, per_fac, rr, len(ds), nb, method, None, diag)


def _null(why: str, diag: dict, rr, n_samples: int, nb: int, method: str, n: int) -> ThrustCurveFit:
    e = Estimate(None, None, why)
    return ThrustCurveFit(e, (Estimate(None, None, "thrust curve not identified"),) * n, NULL, NULL, NULL,
                          (None,) * n, rr, n_samples, nb, method, why, diag)
