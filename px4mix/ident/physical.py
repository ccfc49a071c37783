"""Physical parameters of the rate plant (grey box) and frequency-domain summaries of identified models.

Rate plant, per axis (continuous time, input u = normalised torque setpoint held over each sample period T):
    omega_dot = -c omega + K (m + d0),    tau m_dot = -m + u(t - delay)
K (rad/s^2 per unit) is control effectiveness / inertia, tau the motor time constant, ``delay`` the transport
delay between the logged setpoint and the logged rate (it may be down to -T: a log whose rate sample already
reflects the setpoint of the same time stamp), c a rate damping (1/s), d0 a constant input disturbance.
The discretisation is exact for a zero-order-hold input with a fractional delay: omega(k+1) = a omega(k) +
K z(k) + K d0 T with z(k) the integral of the unit-gain lag output over the period (a = exp(-c T)); (a, K, K d0 T)
are linear least squares given (tau, delay), which a grid plus Nelder-Mead search finds. Inertia follows from K and
the moment per unit setpoint of the log's allocation (PX4: M = s / scale, scale from CA_ROTORn_*):
I = 1 / (scale K). Intervals (``intervals``): delete-one-block jackknife over the training blocks plus the
model-form spread over pre-filter / offset choices plus time-stamp quantisation of the delay.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from px4mix.ident.data import Block

log = logging.getLogger(__name__)

TAU_GRID_S = np.geomspace(0.005, 0.25, 8)
TAU_MAX_S = 0.3  # s: slower motor/ESC lags are not physical for a multicopter (typical 0.005..0.1 s)
TRANSIENT_S = 0.3  # s dropped at each block start (lag state and shifted input cross the join)
PREFILTER_HZ = 40.0  # Hz, identical zero-phase low-pass of input and output before the grey-box regression


@dataclass(frozen=True)
class GreyBox:
    K: float  # rad/s^2 per unit input
    tau_s: float
    delay_s: float
    damping_per_s: float
    offset: float  # constant input disturbance d0 (input units) at the mean collective thrust
    sse: float
    n: int
    thrust_coupling: float | None = None  # input units per unit of collective thrust setpoint (CoM offset)
    gyro_coupling: float | None = None  # 1/rad of omega_dot per product of the other two rates, e.g. roll:
    # (Iyy - Izz) / Ixx in omega_dot_x = ... + g q r (the gyroscopic moment; PX4's rate controller does not cancel it)

    def to_dict(self) -> dict:
        return {"K": self.K, "tau_s": self.tau_s, "delay_s": self.delay_s, "damping_per_s": self.damping_per_s,
                "input_offset": self.offset, "thrust_coupling": self.thrust_coupling,
                "gyro_coupling": self.gyro_coupling}


@dataclass
class Stacked:
    """Blocks concatenated once: input, output and the rows usable as regression targets (away from joins)."""

    u: np.ndarray
    y: np.ndarray
    f: np.ndarray | None  # collective thrust setpoint (None: not in every block)
    start: np.ndarray  # index of each block's first sample
    group: np.ndarray  # (N,) block index of each sample
    g: np.ndarray | None = None  # product of the other two body rates (None: not in every block)

    @classmethod
    def of(cls, blocks: list[Block], rate_hz: float | None = None, prefilter_hz: float | None = None) -> "Stacked":
        """Blocks stacked; with ``rate_hz`` >= 2.5 PREFILTER_HZ every block's input, output and thrust are first
        low-passed by the same zero-phase filter: the model is linear and shift-invariant, so its equation holds for
        the filtered sequences too, while the gyro noise in the output regressor (fed back into the input by the
        controller: errors in variables that bias damping, tau and delay) drops by the bandwidth ratio."""
        hz = PREFILTER_HZ if prefilter_hz is None else float(prefilter_hz)
        if rate_hz is not None and rate_hz >= 2.5 * hz:
            from scipy.signal import butter, sosfiltfilt

            sos = butter(2, hz / (rate_hz / 2), output="sos")
            filt = lambda x: None if x is None else (sosfiltfilt(sos, x) if x.size > 15 else x)  # noqa: E731
            blocks = [Block(b.flight, b.t0_s, filt(b.u), filt(b.y), b.role, filt(b.aux), filt(b.gyro))
                      for b in blocks]
        sizes = [b.u.size for b in blocks]
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        f = np.concatenate([b.aux for b in blocks]) if all(b.aux is not None for b in blocks) else None
        g = np.concatenate([b.gyro for b in blocks]) if all(b.gyro is not None for b in blocks) else None
        return cls(np.concatenate([b.u for b in blocks]), np.concatenate([b.y for b in blocks]), f, start,
                   np.repeat(np.arange(len(blocks)), sizes), g)

    def rows(self, T: float, keep_groups: np.ndarray | None = None) -> np.ndarray:
        """Rows k whose target y(k+1), lags and lag state lie well inside one block."""
        n = self.u.size
        ok = np.ones(n, dtype=bool)
        skip = int(math.ceil(TRANSIENT_S / T))
        ends = np.concatenate([self.start[1:], [n]])
        for s, e in zip(self.start, ends):
            ok[s: min(s + skip, e)] = False
            ok[max(e - 2 - int(math.ceil(0.1 / T)), s): e] = False  # y(k+1) and a negative delay stay inside
        if keep_groups is not None:
            ok &= np.isin(self.group, keep_groups)
        return ok


def _shifted(u: np.ndarray, n: int) -> np.ndarray:
    """v(k) = u(k - n), edges held (slices, not fancy indexing: this runs ~1000 times per fit)."""
    if n == 0:
        return u
    v = np.empty_like(u)
    if n > 0:
        v[n:] = u[:-n]
        v[:n] = u[0]
    else:
        v[:n] = u[-n:]
        v[n:] = u[-1]
    return v


def _z_series(u: np.ndarray, T: float, tau: float, delay: float) -> np.ndarray:
    """z(k), k = 0..N-1: integral over [kT, (k+1)T) of the unit-gain lag of u(t - delay) (edges clamped; the
    caller masks rows near block joins, where the lag state and the shifted input come from another block)."""
    from scipy.signal import lfilter

    tau = max(tau, 1e-4)
    n = int(math.floor(delay / T + 1e-9))
    f = delay / T - n
    h1, h2 = f * T, (1.0 - f) * T
    a1, a2 = math.exp(-h1 / tau), math.exp(-h2 / tau)
    v1, v0 = _shifted(u, n + 1), _shifted(u, n)
    w = a2 * (1 - a1) * v1 + (1 - a2) * v0
    m = lfilter([0.0, 1.0], [1.0, -a1 * a2], w)  # m(k) = alpha m(k-1) + w(k-1)
    return (tau * (1 - a1) + tau * (1 - a2) * a1) * m + (h1 - tau * (1 - a1) + tau * (1 - a2) * (1 - a1)) * v1 \
        + (h2 - tau * (1 - a2)) * v0


def _solve(st: Stacked, rows: np.ndarray, T: float, tau: float, delay: float, offset: bool):
    """(SSE, theta, n) of omega(k+1) = a omega(k) + K z(k) [+ c T + kf zf(k)] [+ g T w_i w_j(k)] on the given
    rows; zf is the same lag and delay applied to the collective thrust setpoint (a CoM offset turns thrust into
    torque); w_i w_j the product of the other two body rates (the gyroscopic moment acts at once, not through the
    motors). theta = [a, K, (c T, kf), (g T)]."""
    z = _z_series(st.u, T, tau, delay)
    idx = rows if rows.dtype != bool else np.flatnonzero(rows)
    cols = [st.y[idx], z[idx]] + ([np.full(idx.size, T)] if offset else [])
    if offset and st.f is not None:
        cols.append(_z_series(st.f - float(st.f.mean()), T, tau, delay)[idx])
    if st.g is not None:
        cols.append(T * st.g[idx])
    Y = st.y[idx + 1]
    p = len(cols)
    G, h = np.empty((p, p)), np.empty(p)
    for i in range(p):  # einsum, not BLAS: OpenBLAS threads its dot products and contends on a loaded machine
        h[i] = np.einsum("i,i->", cols[i], Y)  # (33 ms vs 0.03 ms per 40k-sample dot at load 12 on 2 cores)
        for j in range(i, p):  # (einsum "ni,nj->ij" on the stacked columns is 4x slower than this loop)
            G[i, j] = G[j, i] = np.einsum("i,i->", cols[i], cols[j])
    try:
        theta = np.linalg.solve(G, h)
    except np.linalg.LinAlgError:
        return math.inf, None, 0
    return float(np.einsum("i,i->", Y, Y) - theta @ h), theta, idx.size


def fit_rate_plant(blocks: list[Block] | Stacked, rate_hz: float, *, offset: bool = True, max_delay_s: float = 0.08,
                   start: tuple[float, float] | None = None, max_iter: int = 120,
                   keep_groups: np.ndarray | None = None, min_delay_s: float | None = None) -> GreyBox:
    """Grey-box (K, tau, delay, damping, offset) of the rate plant on ``blocks``. ``min_delay_s``: lowest delay
    searched (default -2 T, for logs whose rate sample already reflects the same stamp's setpoint; 0 for causal
    logs, where a negative delay would fit the feedback path u(k) <- omega(k) instead of the plant)."""
    from scipy.optimize import minimize

    T = 1.0 / rate_hz
    lo = -2.0 * T if min_delay_s is None else float(min_delay_s)
    st = blocks if isinstance(blocks, Stacked) else Stacked.of(blocks, rate_hz)
    rows = np.flatnonzero(st.rows(T, keep_groups))
    if rows.size < 50:
        from px4mix.errors import InsufficientDataError

        raise InsufficientDataError(f"{rows.size} usable samples for the rate-plant fit")
    if start is None:
        best = (math.inf, TAU_GRID_S[0], 0.0)
        for d in np.arange(max(lo, -1.5 * T), max_delay_s + 1e-9, max(T, 0.004)):
            for tau in TAU_GRID_S:
                sse = _solve(st, rows, T, tau, d, offset)[0]
                if sse < best[0]:
                    best = (sse, tau, d)
        start = (best[1], best[2])

    def obj(p):
        tau, d = math.exp(p[0]), p[1]
        if d < lo or d > max_delay_s + T or tau > TAU_MAX_S:
            return 1e300
        return _solve(st, rows, T, tau, d, offset)[0]

    res = minimize(obj, [math.log(start[0]), start[1]], method="Nelder-Mead",
                   options={"xatol": 1e-4, "fatol": 1e-12, "maxiter": max_iter,
                            "initial_simplex": [[math.log(start[0]), start[1]], [math.log(start[0]) + 0.3, start[1]],
                                                [math.log(start[0]), start[1] + T / 2]]})
    tau, d = math.exp(res.x[0]), float(res.x[1])
    sse, theta, n = _solve(st, rows, T, tau, d, offset)
    a, K = float(theta[0]), float(theta[1])
    d0 = float(theta[2]) / K if offset and abs(K) > 1e-12 else 0.0
    kf = float(theta[3]) / K if offset and st.f is not None and abs(K) > 1e-12 else None
    gc = float(theta[-1]) if st.g is not None else None
    return GreyBox(K, tau, d, -math.log(max(a, 1e-9)) / T, d0, sse, n, kf, gc)


def inertia_from_gain(K: float, moment_per_unit_nm: float) -> float:
    return moment_per_unit_nm / K if K > 0 else float("nan")


def _value(e: GreyBox, name: str, moment_per_unit_nm: float | None) -> float:
    if name == "inertia_kgm2":
        return inertia_from_gain(e.K, moment_per_unit_nm)
    if name == "effective_lag_s":
        return e.tau_s + e.delay_s
    return getattr(e, name)


def jackknife(blocks: list[Block], rate_hz: float, full: GreyBox, *, offset: bool = True, min_delay_s=None,
              moment_per_unit_nm: float | None = None, max_blocks: int = 8, st: Stacked | None = None) -> dict:
    """Sampling part of the intervals: delete-one-group jackknife over the training blocks (t quantile, g - 1
    dof). Only the sampling spread: see ``intervals`` for the model-form and time-stamp parts."""
    from scipy.stats import t as student_t

    st = st if st is not None else Stacked.of(blocks, rate_hz)
    g = min(max_blocks, len(blocks))
    if g < 3:
        return {}
    group_of_block = np.arange(len(blocks)) % g
    ests = []
    for i in range(g):
        keep = np.flatnonzero(group_of_block != i)
        ests.append(fit_rate_plant(st, rate_hz, offset=offset, start=(full.tau_s, full.delay_s), max_iter=20,
                                   keep_groups=keep, min_delay_s=min_delay_s))
    names = ["K", "tau_s", "delay_s", "effective_lag_s", "offset"]
    out = {}
    q = float(student_t.ppf(0.975, g - 1))
    for nm in names + (["inertia_kgm2"] if moment_per_unit_nm else []):
        vals = np.array([_value(e, nm, moment_per_unit_nm) for e in ests])
        theta = _value(full, nm, moment_per_unit_nm)
        pseudo = g * theta - (g - 1) * vals
        se = float(np.std(pseudo, ddof=1) / math.sqrt(g))
        out[nm] = {"estimate": float(theta), "se": se, "ci95": [float(theta - q * se), float(theta + q * se)]}
    out["method"] = f"delete-one-group jackknife over {g} groups of training blocks"
    out["t_quantile"] = q
    return out


MODEL_FORM_PREFILTERS_HZ = (25.0, 60.0)  # the grey box refitted with these pre-filters (and without the offset)
Z95 = 1.959964
VALLEY_POINTS = 6  # (tau, delay) points along tau + delay = const where an unresolved trade-off is evaluated


def _variants(blocks: list[Block], rate_hz: float, full: GreyBox, min_delay_s) -> list[GreyBox]:
    """The grey box under other equally defensible modelling choices: the pre-filter corner (25 / 60 Hz around
    the default 40 Hz, where the source rate allows it), which trades the gyro noise in the regressor (errors in
    variables) against the model's fit of the fast motor dynamics. Their spread is model-form error that no
    resampling of one model's residuals sees. (Dropping the input-offset term is not such a choice: with a CoM
    offset it moves K by tens of percent.)"""
    out = []
    for hz in MODEL_FORM_PREFILTERS_HZ:
        if rate_hz < 2.5 * hz:
            continue
        out.append(fit_rate_plant(Stacked.of(blocks, rate_hz, hz), rate_hz, start=(full.tau_s, full.delay_s),
                                  max_iter=25, min_delay_s=min_delay_s))
    return out


def intervals(blocks: list[Block], rate_hz: float, full: GreyBox, *, min_delay_s: float | None = None,
              moment_per_unit_nm: float | None = None, tau_resolved: bool = True,
              delay_resolved: bool = True) -> dict:
    """95 % intervals of K, tau, delay, offset and inertia with three parts added in quadrature:

    * sampling: the delete-one-group jackknife (``jackknife``);
    * model form: the largest change of each estimate under the ``_variants`` modelling choices (none below
      62.5 Hz, where no pre-filter applies);
    * time stamps (delay only): T / sqrt(12), the uniform half-period within which a logged stamp locates its
      sample (true delays are not multiples of the log period, and input and output are sampled apart);

    se = sqrt(se_jk^2 + mf^2 + (T/sqrt 12)^2); the interval's half-width is sqrt((t se_jk)^2 + (1.96 mf)^2 +
    (1.96 T/sqrt 12)^2) with t = t(0.975, g - 1) (only the jackknife part is estimated from g replicates), tau
    and delay clipped at their lower search bound. Where tau or delay sits at a search bound the data cannot split
    the lag between them: both intervals then span [bound, delay + tau + its margin], and the K / inertia intervals
    cover the K fitted at VALLEY_POINTS points along delay + tau = const (the trade-off moves K too)."""
    T = 1.0 / rate_hz
    lo_d = -2.0 * T if min_delay_s is None else float(min_delay_s)
    st = Stacked.of(blocks, rate_hz)
    jk = jackknife(blocks, rate_hz, full, min_delay_s=min_delay_s, moment_per_unit_nm=moment_per_unit_nm, st=st)
    if not jk:
        return {}
    q = jk.pop("t_quantile")
    variants = _variants(blocks, rate_hz, full, min_delay_s)
    out = {}
    for nm, item in list(jk.items()):
        if not isinstance(item, dict):
            continue
        vals = [_value(v, nm, moment_per_unit_nm) for v in variants]
        theta = item["estimate"]
        mf = max((abs(v - theta) for v in vals if math.isfinite(v)), default=0.0)
        stamp = T / math.sqrt(12.0) if nm in ("delay_s", "effective_lag_s") else 0.0
        se = math.sqrt(item["se"] ** 2 + mf ** 2 + stamp ** 2)
        # the t quantile widens only the part estimated from g replicates; the model-form and time-stamp parts
        # are not sample estimates and take the normal quantile
        half = math.sqrt((q * item["se"]) ** 2 + (Z95 * mf) ** 2 + (Z95 * stamp) ** 2)
        lo, hi = theta - half, theta + half
        if nm == "tau_s":
            lo = max(lo, 0.0)
        if nm in ("delay_s", "effective_lag_s"):
            lo = max(lo, lo_d)
        out[nm] = {"estimate": theta, "se": se, "half_width": half, "ci95": [float(lo), float(hi)],
                   "se_parts": {"jackknife": item["se"], "model_form": mf, "time_stamp": stamp}}
    if not (tau_resolved and delay_resolved):
        lag = full.tau_s + full.delay_s
        top = out["effective_lag_s"]["ci95"][1]
        out["tau_s"]["ci95"] = [0.0, float(max(top - lo_d, out["tau_s"]["ci95"][1]))]
        out["delay_s"]["ci95"] = [lo_d, float(max(top, out["delay_s"]["ci95"][1]))]
        rows = np.flatnonzero(st.rows(T))
        ks = []
        for tau in np.linspace(0.25 * T, max(lag - lo_d, 0.25 * T), VALLEY_POINTS):
            theta = _solve(st, rows, T, float(tau), float(max(lag - tau, lo_d)), True)[1]
            if theta is not None:
                ks.append(float(theta[1]))
        for nm, conv in (("K", lambda k: k), ("inertia_kgm2", lambda k: inertia_from_gain(k, moment_per_unit_nm))):
            if nm in out and ks:
                v = [conv(k) for k in ks if math.isfinite(conv(k))]
                m = out[nm]["half_width"]
                if v:
                    out[nm]["ci95"] = [float(min(out[nm]["ci95"][0], min(v) - m)),
                                       float(max(out[nm]["ci95"][1], max(v) + m))]
        out["trade_off"] = ("tau and delay not resolved: their intervals span the delay + tau trade-off, K and "
                            "inertia the gains fitted along it")
    corners = "/".join(f"{h:.0f}" for h in MODEL_FORM_PREFILTERS_HZ)
    out["method"] = (f"{jk['method']} (sampling) + model-form spread (pre-filter {corners} Hz where the rate "
                     f"allows) + time-stamp quantisation T/sqrt(12) on the delay, in quadrature "
                     f"(t({min(len(blocks), 8)} - 1) quantile on the jackknife part, 1.96 on the others)")
    return out


# --- frequency-domain summaries (python-control) --------------------------------------------------------------

def transfer_function(model):
    """python-control discrete TransferFunction of a LinearModel (z-domain, dt = model.dt_s)."""
    import control

    bf, a = model.b_full, model.a
    n = max(len(bf), len(a)) - 1
    num = np.concatenate([bf, np.zeros(n + 1 - len(bf))])
    den = np.concatenate([a, np.zeros(n + 1 - len(a))])
    return control.tf(num, den, model.dt_s)


def characterise(model, *, step_s: float = 1.0) -> dict:
    """Poles (z and s-equivalent), integrating?, DC gain, bandwidth, Bode samples, step response (python-control)."""
    import control

    sys = transfer_function(model)
    pz = np.atleast_1d(control.poles(sys))
    dt = model.dt_s
    integrating = bool(np.any(np.abs(pz - 1.0) < 2e-3))
    with np.errstate(divide="ignore", invalid="ignore"):
        ps = np.log(pz.astype(complex)) / dt
    nyq = 0.5 / dt
    f = np.geomspace(0.05, 0.98 * nyq, 200)
    resp = control.frequency_response(sys, 2 * np.pi * f)
    mag = np.abs(np.asarray(resp.complex).reshape(-1))
    phase = np.unwrap(np.angle(np.asarray(resp.complex).reshape(-1)))
    stable = bool(np.all(np.abs(pz) < 1.0 + 1e-9))
    if integrating:
        dc = float("inf")
        below = np.flatnonzero(np.degrees(phase) < -135.0)
        bw = float(f[below[0]]) if below.size else None
        bw_def = "first frequency where the phase passes -135 deg (integrator + 45 deg of lag)"
    else:
        dc = float(np.real(control.dcgain(sys)))
        below = np.flatnonzero(mag < abs(dc) / math.sqrt(2.0)) if np.isfinite(dc) and dc != 0 else np.zeros(0, int)
        bw = float(f[below[0]]) if below.size else None
        bw_def = "-3 dB below the DC gain"
    step = None
    if stable or integrating:
        n = int(round(step_s / dt)) + 1
        tt = np.arange(n) * dt
        with np.errstate(all="ignore"):
            sr = control.step_response(sys, T=tt)
        step = {"t_s": tt.tolist(), "y": np.asarray(sr.outputs).reshape(-1).tolist()}
    return {
        "poles": [[float(p.real), float(p.imag)] for p in pz],
        "poles_s": [[float(p.real), float(p.imag)] for p in ps],
        "stable": stable,
        "integrating": integrating,
        "dc_gain": dc if np.isfinite(dc) else None,
        "bandwidth_hz": bw,
        "bandwidth_definition": bw_def,
        "delay_s": model.orders.nk * dt,
        "bode": {"f_hz": f.tolist(), "mag": mag.tolist(), "phase_deg": np.degrees(phase).tolist()},
        "step": step,
    }
