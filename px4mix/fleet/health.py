"""Per-log health quantities that trend across one vehicle's flights. Each comes with a standard error; a
quantity a log cannot support is None with the reason in ``notes``.

motor_eff[i]   relative thrust efficiency of motor i, normalised so the median motor is 1. In steady hover the
               rotor moments balance: sum_i M[:, i] eta_i d_i = tau_0 (M the moment rows of the vehicle's wrench
               matrix from CA_ROTORn_*, d_i the thrust-linear demand, tau_0 a constant offset such as a CoM offset).
               With n = 4 rotors the null vector of [M diag(d)] fixes eta up to scale; it is solved per 1 s hover
               block, median-normalised, and averaged (SE across blocks). A CoM offset's moment scales with the
               thrust exactly like an efficiency pattern, so the absolute pattern is NOT identifiable from hover
               (a 5 mm offset reads as +-3 %); its change from the vehicle's own baseline is (the trends use only
               that). The median normalisation assumes fewer than half the motors change at once.
t2w            thrust-to-weight at the motors' mean efficiency and the pack's full voltage: hover specific force
               -f_z = k (V / V_full) lag(sum_i eta_i d_i) and, with the efficiencies within a few % of their mean,
               sum_i eta_i d_i = mean(eta) sum_i d_i to second order -> t2w = k n / g, no per-motor estimate
               needed (thrust at a fixed command ~ V/V_full, REFERENCE.md section 6). k per 1 s hover block
               (|v_z| < 0.3 m/s: a climb adds drag), blocks beyond 5 MAD of their median dropped (a transient the
               steady test let through), mean and SE across blocks. A heavier frame lowers it.
r_int_ohm      pack internal resistance: V = OCV(q) - R I over the armed part of the flight, OCV a quadratic in
               the charge drawn q (A s); OLS with a block (2 s) sandwich SE times R_INT_SE_INFLATION: on a
               calibration fleet (px4mix.sim, 5 vehicles x 30 flights, truth R known) the sandwich SE alone gave
               75 % coverage of 95 % intervals (z spread 1.8); coverage on other fleets: BENCHMARKS.md "fleet".
thr_mdl_fac    THR_MDL_FAC identified from in-air data: -f_z = k lag_tau(x(t - delay)),
               x = (V / V_full) sum_i ((1-F) u_i + F u_i^2), u_i the ESC command (motor_output, [0, 1]); the motor
               lag tau and actuator delay profiled out on a grid (also stored: motor_tau_s, motor_delay_s), F on a
               grid over [-0.5, 1.5] (PX4 allows [0, 1]; the wider grid keeps the estimate unbiased at the bounds),
               SE from the curvature of the profile with an AR(1) correction for autocorrelated residuals.
Interval coverage against simulated truth (px4mix.sim and RotorPy): BENCHMARKS.md "fleet (session 3)".
"""

from __future__ import annotations

import numpy as np

from px4mix.errors import Px4mixError
from px4mix.flightlog import FlightLog, SignalName as S

GRAVITY_MPS2 = 9.80665
GRID_HZ = 50.0
HOVER_MAX_RATE_RADPS = 0.15  # |omega| below: no rotational manoeuvre
HOVER_MAX_ACC_MPS2 = 0.4  # |kinematic acceleration| below
HOVER_MAX_TILT_RAD = np.radians(8.0)
HOVER_MAX_VZ_MPS = 0.3  # |vertical velocity| below
TRIM_AIR_S = 1.5  # s left out at both ends of every in-air run for the THR_MDL_FAC and lag fits (-0.044 -> -0.016
#                   on a 19 s px4mix.sim flight whose truth is 0)
HOVER_BLOCK_S = 1.0
MIN_HOVER_BLOCKS = 3
BATTERY_BLOCK_S = 2.0
R_INT_SE_INFLATION = 2.0  # see the module docstring: calibrated on one fleet, checked on others
T2W_SE_INFLATION = 1.5  # calibrated: |z| q95 2.96 on 200 px4mix.sim flights; checked on 128 others (BENCHMARKS.md)
FAC_SE_INFLATION = 1.3  # calibrated: |z| q95 2.51 on the same 200 flights
LAG_GRID_S = np.round(np.arange(0.0, 0.1501, 0.01), 3)  # s, motor lag profiled out
DELAY_GRID_S = (0.0, 0.004, 0.008, 0.012, 0.016, 0.02, 0.03, 0.04)  # s, actuator delay profiled out


def _nan_result(n: int | None = None) -> dict:
    return {"motor_eff": None, "motor_eff_se": None, "t2w": None, "t2w_se": None, "r_int_ohm": None,
            "r_int_se": None, "thr_mdl_fac": None, "thr_mdl_fac_se": None, "motor_tau_s": None, "motor_delay_s": None, "hover_s": 0.0, "notes": []}


def health_quantities(flog: FlightLog) -> dict:
    out = _nan_result()
    notes = out["notes"]
    try:
        _motor_terms(flog, out)
    except Px4mixError as e:
        notes.append(f"motors: {e}")
    try:
        _battery_resistance(flog, out)
    except Px4mixError as e:
        notes.append(f"battery: {e}")
    return out


def _v_full(flog: FlightLog) -> float | None:
    p = flog.meta.params
    n = p.get("BAT1_N_CELLS", p.get("BAT_N_CELLS"))
    v = p.get("BAT1_V_CHARGED", p.get("BAT_V_CHARGED"))
    return float(n) * float(v) if n and v else None


def _motor_terms(flog: FlightLog, out: dict) -> None:
    from px4mix.errors import InsufficientDataError
    from px4mix.frames import R_frd2ned_from_quat
    from px4mix.vehicle import vehicle_from_params

    notes = out["notes"]
    demand = S.MOTOR_DEMAND if flog.has(S.MOTOR_DEMAND) else S.MOTOR_OUTPUT
    need = [demand, S.ANGULAR_VELOCITY, S.SPECIFIC_FORCE, S.ATTITUDE_Q]
    missing = [n.value for n in need if not flog.has(n)]
    if missing and demand == S.MOTOR_OUTPUT:
        missing[0] = "motor_demand or motor_output"
    if missing:
        raise InsufficientDataError(f"no {', '.join(missing)}")
    if not flog.segments.in_air:
        raise InsufficientDataError("never in the air")
    veh = vehicle_from_params(flog.meta.params, name="fleet", origin="log")
    n = veh.rotor_count
    M = veh.wrench_matrix()[1:]  # (3, n) moments per newton of thrust
    names = list(need)
    acc = S.ACCELERATION_NED if flog.has(S.ACCELERATION_NED) else None
    if acc:
        names.append(acc)
    vel = S.VELOCITY_NED if flog.has(S.VELOCITY_NED) else None
    if vel:
        names.append(vel)
    have_v = flog.has(S.BATTERY_VOLTAGE)
    if have_v:
        names.append(S.BATTERY_VOLTAGE)
    have_u = flog.has(S.MOTOR_OUTPUT) and demand != S.MOTOR_OUTPUT
    if have_u:
        names.append(S.MOTOR_OUTPUT)
    a, b = flog.segments.in_air[0][0], flog.segments.in_air[-1][1]
    rs = flog.resample(names, rate_hz=GRID_HZ, t_range_s=(a, b), max_gap_s=0.5)
    t = rs.t_s
    d = rs.data[demand]
    if demand == S.MOTOR_OUTPUT:  # no thrust-linear demand logged: the ESC command through the logged thrust curve
        fac = float(flog.meta.params.get("THR_MDL_FAC", flog.meta.params.get("MOT_THST_EXPO", 0.0)))
        if np.nanmax(d) > 1.5:
            raise InsufficientDataError("motor outputs not normalised to [0, 1]")
        d = (1.0 - fac) * d + fac * d * d
        notes.append(f"no motor_demand: motor_output through THR_MDL_FAC {fac:g} used as the thrust-linear demand")
    if d.shape[1] != n:
        raise InsufficientDataError(f"{d.shape[1]} motor demands but {n} rotors in the parameters")
    w = rs.data[S.ANGULAR_VELOCITY]
    f = rs.data[S.SPECIFIC_FORCE]
    q = rs.data[S.ATTITUDE_Q]
    q = np.where(np.all(np.isfinite(q), axis=1, keepdims=True), q, np.array([1.0, 0, 0, 0]))
    R = R_frd2ned_from_quat(q)
    tilt = np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0))
    ok = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(w), axis=1) & np.all(np.isfinite(f), axis=1)
    ok &= flog.segments.multicopter_in_air_mask(t)
    steady = ok & (np.linalg.norm(np.nan_to_num(w), axis=1) < HOVER_MAX_RATE_RADPS) & (tilt < HOVER_MAX_TILT_RAD)
    if acc:
        steady &= np.linalg.norm(np.nan_to_num(rs.data[acc], nan=99.0), axis=1) < HOVER_MAX_ACC_MPS2
    if vel:  # a climb adds the body's vertical drag to the specific force: hover means hovering
        steady &= np.abs(np.nan_to_num(rs.data[vel][:, 2], nan=99.0)) < HOVER_MAX_VZ_MPS
    steady &= np.all(d > 0.02, axis=1) & np.all(d < 0.98, axis=1)
    out["hover_s"] = float(steady.sum() / GRID_HZ)
    vfull = _v_full(flog)
    vs = np.ones(t.size)
    if have_v and vfull:
        vs = rs.data[S.BATTERY_VOLTAGE][:, 0] / vfull
    elif not vfull:
        notes.append("no BAT1_N_CELLS/BAT1_V_CHARGED: thrust not normalised to the pack's full voltage")
    # per hover block: null vector of the moment balance
    block = np.floor((t - t[0]) / HOVER_BLOCK_S).astype(int)
    effs = []
    for k in np.unique(block[steady]):
        sel = steady & (block == k)
        if sel.sum() < 0.6 * HOVER_BLOCK_S * GRID_HZ:
            continue
        A = (M[None, :, :] * d[sel][:, None, :]).reshape(-1, n)
        _, s, vt = np.linalg.svd(A, full_matrices=False)
        if n > 4 and s[-2] < 10 * s[-1]:
            continue  # the balance does not pin the efficiencies down in this block
        e = vt[-1] * np.sign(vt[-1].sum())
        if np.any(e <= 0):
            continue
        effs.append(e / np.median(e))
    if len(effs) < MIN_HOVER_BLOCKS:
        raise InsufficientDataError(f"{len(effs)} steady hover blocks of {HOVER_BLOCK_S:.0f} s, need {MIN_HOVER_BLOCKS}")
    E = np.array(effs)
    r = E.mean(axis=0)
    out["motor_eff"] = r.tolist()
    out["motor_eff_se"] = (E.std(axis=0, ddof=1) / np.sqrt(len(E))).tolist()
    # motor lag: thrust follows the demand through a first-order lag; profiled on all in-air samples
    fz = -f[:, 2]
    fit_ok = _trim_runs(ok, TRIM_AIR_S)  # take-off and landing: ground contact, the gear, the spool-up
    unsat = fit_ok & np.all((d > 0.02) & (d < 0.98), axis=1) & np.isfinite(vs)
    if have_u:
        _thr_mdl_fac(rs.data[S.MOTOR_OUTPUT], fz, vs, np.ones(n), fit_ok, out)
    tau = out["motor_tau_s"] if out["motor_tau_s"] is not None else _lag_profile(vs * d.sum(axis=1), fz, unsat)
    out["motor_tau_s"] = tau
    # thrust-to-weight at the motors' mean efficiency: -f_z = k (V/V_full) lag(sum_i eta_i d_i) and, with the
    # efficiencies within a few % of their mean, sum_i eta_i d_i = mean(eta) sum_i d_i to second order, so
    # k = T_max mean(eta) / m needs no per-motor estimate (which a CoM offset biases: see motor_eff)
    s_all = _lag(_delayed(vs * d.sum(axis=1), out["motor_delay_s"] or 0.0), tau)
    kb = []
    for bk in np.unique(block[steady]):
        sel = steady & (block == bk)
        if sel.sum() >= 0.6 * HOVER_BLOCK_S * GRID_HZ:
            kb.append(float(np.sum(fz[sel] * s_all[sel]) / np.sum(s_all[sel] ** 2)))
    kb = np.array(kb)
    if kb.size >= MIN_HOVER_BLOCKS:
        med = np.median(kb)
        mad = 1.4826 * np.median(np.abs(kb - med))
        kb = kb[np.abs(kb - med) <= max(5.0 * mad, 1e-3 * abs(med))]  # a transient a steady test let through
    if kb.size >= MIN_HOVER_BLOCKS:
        out["t2w"] = float(kb.mean()) * n / GRAVITY_MPS2
        out["t2w_se"] = T2W_SE_INFLATION * float(kb.std(ddof=1) / np.sqrt(kb.size)) * n / GRAVITY_MPS2
    else:
        notes.append(f"t2w: {kb.size} consistent hover blocks, need {MIN_HOVER_BLOCKS}")


def _trim_runs(mask: np.ndarray, trim_s: float) -> np.ndarray:
    """``mask`` with ``trim_s`` removed at both ends of every run of True."""
    out = mask.copy()
    k = int(round(trim_s * GRID_HZ))
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        out[a:min(b, a + k)] = False
        out[max(a, b - k):b] = False
    return out


def _fill(x: np.ndarray) -> np.ndarray:
    """NaNs replaced by linear interpolation (a lag filter must run through short gaps)."""
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x)
    if bad.any() and (~bad).sum() >= 2:
        i = np.arange(x.size)
        x = x.copy()
        x[bad] = np.interp(i[bad], i[~bad], x[~bad])
    return x


def _lag(x: np.ndarray, tau_s: float) -> np.ndarray:
    """First-order lag exp(-dt/tau) at GRID_HZ, started at the first sample (tau 0: x itself)."""
    if tau_s <= 0:
        return np.asarray(x, dtype=float)
    from scipy.signal import lfilter

    x = _fill(x)
    a = float(np.exp(-1.0 / (GRID_HZ * tau_s)))
    return lfilter([1.0 - a], [1.0, -a], x, zi=[a * x[0]])[0]


def _lag_profile(x: np.ndarray, y: np.ndarray, ok: np.ndarray) -> float:
    """The lag (s, on LAG_GRID_S) with which y = k lag(x) fits best over the samples ``ok``."""
    sel = ok & np.isfinite(y)
    best, tau_best = np.inf, 0.0
    for tau in LAG_GRID_S:
        xl = _lag(x, tau)[sel]
        k = np.dot(xl, y[sel]) / np.dot(xl, xl)
        sse = float(np.sum((y[sel] - k * xl) ** 2))
        if sse < best:
            best, tau_best = sse, float(tau)
    return tau_best


def _delayed(x: np.ndarray, delay_s: float) -> np.ndarray:
    """x(t - delay) on the GRID_HZ grid (linear interpolation, held at the start)."""
    x = _fill(x)
    if delay_s <= 0:
        return x
    i = np.arange(x.size, dtype=float)
    return np.interp(i - delay_s * GRID_HZ, i, x)


def _thr_mdl_fac(u: np.ndarray, fz: np.ndarray, vs: np.ndarray, r: np.ndarray, ok: np.ndarray, out: dict) -> None:
    """F by least squares of -f_z = k lag_tau((1-F) lin + F sq)(t - delay), lin = (V/V_full) sum_i u_i, sq with
    u_i^2; the thrust follows the ESC command through the motor's lag and the actuator delay (fitting without
    them biased F by -0.15 on px4mix.sim and -0.05 on RotorPy), profiled out on a (delay, tau) grid. For fixed
    (delay, tau) the SSE is closed-form in F (x = a + F b), so the profile over F costs five dot products."""
    sel = ok & np.all(np.isfinite(u), axis=1) & np.all((u > 0.02) & (u < 0.98), axis=1) & np.isfinite(vs)
    if sel.sum() < 200 or np.nanmax(u) > 1.5:
        out["notes"].append("thr_mdl_fac: motor outputs not normalised to [0, 1] or too few in-air samples")
        return
    y = fz[sel]
    grid = np.linspace(-0.5, 1.5, 201)  # beyond [0, 1] so a value at a bound still gets a curvature
    lin0, sq0 = vs * (u @ r), vs * ((u * u) @ r)
    yy = float(y @ y)
    prof = np.full(grid.size, np.inf)
    arg = np.zeros((grid.size, 2))
    for delay in DELAY_GRID_S:
        lin_d, sq_d = _delayed(lin0, delay), _delayed(sq0, delay)
        for tau in LAG_GRID_S:
            a = _lag(lin_d, tau)[sel]
            b = _lag(sq_d, tau)[sel] - a
            xy = a @ y + grid * (b @ y)
            xx = a @ a + 2 * grid * (a @ b) + grid**2 * (b @ b)
            sse = yy - xy**2 / xx
            better = sse < prof
            prof[better] = sse[better]
            arg[better] = (delay, tau)
    j = int(np.argmin(prof))
    F = grid[j]
    if j in (0, grid.size - 1):
        out["notes"].append(f"thr_mdl_fac: the fit runs to the end of the search grid ({F:g}): not identified")
        return
    delay, tau = (float(v) for v in arg[j])
    out["motor_delay_s"], out["motor_tau_s"] = delay, tau
    se = None
    h = grid[1] - grid[0]
    c = (prof[j + 1] - 2 * prof[j] + prof[j - 1]) / h**2  # d2 SSE / dF2 of the profile
    g = (prof[j + 1] - prof[j - 1]) / (2 * h)
    if c > 0:
        F = F - g / c
        # the residuals are autocorrelated: AR(1) variance inflation (1 + rho) / (1 - rho) of the lag-1
        # correlation at the optimum, times the calibrated factor (module docstring)
        x = (1 - grid[j]) * _lag(_delayed(lin0, delay), tau)[sel] + grid[j] * _lag(_delayed(sq0, delay), tau)[sel]
        res = y - (x @ y) / (x @ x) * x
        rho = float(np.clip(np.corrcoef(res[1:], res[:-1])[0, 1], 0.0, 0.99))
        sigma2 = prof[j] / (y.size - 4) * (1 + rho) / (1 - rho)
        se = FAC_SE_INFLATION * float(np.sqrt(2 * sigma2 / c))
    out["thr_mdl_fac"] = float(F)
    out["thr_mdl_fac_se"] = se


def _battery_resistance(flog: FlightLog, out: dict) -> None:
    from px4mix.errors import InsufficientDataError

    if not (flog.has(S.BATTERY_VOLTAGE) and flog.has(S.BATTERY_CURRENT)):
        raise InsufficientDataError("no battery voltage and current")
    sv, si = flog[S.BATTERY_VOLTAGE], flog[S.BATTERY_CURRENT]
    t = sv.t_s
    i_a = np.interp(t, si.t_s, si.values[:, 0]) if si.t_s.size > 1 else np.full(t.size, np.nan)
    v = sv.values[:, 0]
    armed = flog.segments.armed
    sel = np.isfinite(v) & np.isfinite(i_a)
    if armed:
        m = np.zeros(t.size, dtype=bool)
        for a, b in armed:
            m |= (t >= a) & (t <= b)
        sel &= m
    if sel.sum() < 30:
        raise InsufficientDataError(f"{int(sel.sum())} armed battery samples, need 30")
    t, v, i_a = t[sel], v[sel], i_a[sel]
    if np.ptp(i_a) < 1.0:
        raise InsufficientDataError(f"current varies by only {np.ptp(i_a):.2f} A: resistance not identifiable")
    q = np.concatenate([[0.0], np.cumsum(0.5 * (i_a[1:] + i_a[:-1]) * np.diff(t))])
    qs = q / max(q[-1], 1e-9)
    X = np.column_stack([np.ones_like(qs), qs, qs * qs, -i_a])
    beta, *_ = np.linalg.lstsq(X, v, rcond=None)
    resid = v - X @ beta
    # SE: OLS sandwich with residuals summed per block (blocks of BATTERY_BLOCK_S), for autocorrelation
    XtX_inv = np.linalg.inv(X.T @ X)
    blk = np.floor((t - t[0]) / BATTERY_BLOCK_S).astype(int)
    meat = np.zeros((4, 4))
    for b in np.unique(blk):
        g = X[blk == b].T @ resid[blk == b]
        meat += np.outer(g, g)
    cov = XtX_inv @ meat @ XtX_inv
    out["r_int_ohm"] = float(beta[3])
    out["r_int_se"] = R_INT_SE_INFLATION * float(np.sqrt(max(cov[3, 3], 0.0)))
