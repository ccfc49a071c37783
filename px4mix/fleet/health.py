"""Per-log health quantities that trend across one vehicle's flights. Each comes with a standard error; a
quantity a log cannot support is None with the reason in ``notes``.

motor_eff[i]   relative thrust efficiency of motor i, normalised so the median motor is 1. In steady hover the
               rotor moments balance: sum_i M[:, i] eta_i d_i = tau_0 (M the moment rows of the vehicle's wrench
               matrix from CA_ROTORn_*, d_i the thrust-linear demand, tau_0 a constant offset such as a CoM offset,
               which scales with the weight like the thrust and so only biases the estimate by a constant). With
               n = 4 rotors the null vector of [M diag(d)] fixes eta up to scale; it is solved per 1 s hover block,
               median-normalised, and averaged (SE across blocks). The median normalisation assumes fewer than half
               the motors change at once; a loss common to all motors is not visible here but in t2w.
t2w            thrust-to-weight with every motor at the median motor's efficiency, at the pack's full voltage:
               hover specific force -f_z = k (V / V_full) sum_i r_i d_i  ->  t2w = k n / g (thrust at a fixed
               command ~ V/V_full, REFERENCE.md section 6). A heavier frame lowers it; one worn motor does not.
r_int_ohm      pack internal resistance: V = OCV(q) - R I over the armed part of the flight, OCV a quadratic in
               the charge drawn q (A s); OLS with a block (2 s) sandwich SE times R_INT_SE_INFLATION: on a
               calibration fleet (px4mix.sim, 5 vehicles x 30 flights, truth R known) the sandwich SE alone gave
               75 % coverage of 95 % intervals (z spread 1.8); coverage on other fleets: BENCHMARKS.md "fleet".
thr_mdl_fac    THR_MDL_FAC identified from in-air data: -f_z = k (V / V_full) sum_i r_i ((1-F) u_i + F u_i^2),
               u_i the ESC command (motor_output, [0, 1]); F on a grid over [-0.5, 1.5] (PX4 allows [0, 1]; the wider
               grid keeps the estimate unbiased at the bounds), SE from the curvature of the fit.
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
HOVER_BLOCK_S = 1.0
MIN_HOVER_BLOCKS = 3
BATTERY_BLOCK_S = 2.0
R_INT_SE_INFLATION = 2.0  # see the module docstring: calibrated on one fleet, checked on others


def _nan_result(n: int | None = None) -> dict:
    return {"motor_eff": None, "motor_eff_se": None, "t2w": None, "t2w_se": None, "r_int_ohm": None,
            "r_int_se": None, "thr_mdl_fac": None, "thr_mdl_fac_se": None, "hover_s": 0.0, "notes": []}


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
    # thrust-to-weight with every motor at the median motor's efficiency
    fz = -f[:, 2]
    s_h = vs[steady] * (d[steady] @ r)
    kh = fz[steady] / s_h  # per-sample k
    kb = np.array([kh[block[steady] == b].mean() for b in np.unique(block[steady])])
    k = float(np.sum(fz[steady] * s_h) / np.sum(s_h * s_h))
    out["t2w"] = k * n / GRAVITY_MPS2
    out["t2w_se"] = float(kb.std(ddof=1) / np.sqrt(kb.size)) * n / GRAVITY_MPS2
    if have_u:
        _thr_mdl_fac(rs.data[S.MOTOR_OUTPUT], fz, vs, r, ok, out)


def _thr_mdl_fac(u: np.ndarray, fz: np.ndarray, vs: np.ndarray, r: np.ndarray, ok: np.ndarray, out: dict) -> None:
    sel = ok & np.all(np.isfinite(u), axis=1) & np.all((u > 0.02) & (u < 0.98), axis=1) & np.isfinite(vs)
    if sel.sum() < 200 or np.nanmax(u) > 1.5:
        out["notes"].append("thr_mdl_fac: motor outputs not normalised to [0, 1] or too few in-air samples")
        return
    u, y, vs = u[sel], fz[sel], vs[sel]
    lin, sq = vs * (u @ r), vs * ((u * u) @ r)
    grid = np.linspace(-0.5, 1.5, 201)  # beyond [0, 1] so a value at a bound still gets a curvature
    sse = np.empty(grid.size)
    for j, F in enumerate(grid):
        x = (1 - F) * lin + F * sq
        k = np.dot(x, y) / np.dot(x, x)
        sse[j] = np.sum((y - k * x) ** 2)
    j = int(np.argmin(sse))
    F = grid[j]
    se = None
    if 0 < j < grid.size - 1:
        h = grid[1] - grid[0]
        c = (sse[j + 1] - 2 * sse[j] + sse[j - 1]) / h**2  # d2 SSE / dF2
        a = (sse[j + 1] - sse[j - 1]) / (2 * h)
        if c > 0:
            F = F - a / c
            # residuals are correlated over ~0.5 s: inflate the iid variance by the samples per 0.5 s
            sigma2 = sse[j] / (y.size - 2) * (0.5 * GRID_HZ)
            se = float(np.sqrt(2 * sigma2 / c))
    if j in (0, grid.size - 1):
        out["notes"].append(f"thr_mdl_fac: the fit runs to the end of the search grid ({F:g}): not identified")
        return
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
