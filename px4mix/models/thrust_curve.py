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

Where each part lives: the terms, their variants and the design in px4mix.models.thrust_terms; the lag filter,
solve, conditioning and lag profile in px4mix.models.thrust_regress; priors, draws, intervals and null reasons in
px4mix.models.thrust_intervals. This module runs the fit; the public names stay importable from here.
"""

from __future__ import annotations

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.models.dataset import MixerDataset
from px4mix.models.thrust_intervals import (  # noqa: F401  (re-exported: callers import them from here)
    IDENTIFIED_CI_WIDTH, MIN_PHYSICAL, N_DRAWS, NULL, PRIOR_SD_MASS, PRIOR_SD_TMAX, PX4_DEFAULT_CT, SWEEP, Estimate,
    PointFit, ThrustCurveFit, summarise, t_max_prior)
from px4mix.models.thrust_regress import cond_curve, lag, profile_tau, resid_rms, solve_masked, time_blocks  # noqa: F401
from px4mix.models.thrust_terms import (  # noqa: F401
    AERO_SLOTS, AERO_TERMS, MAX_ROWS, NOMINAL_AERO, PROFILE_ROWS, VARIANT_AERO, Variant, all_terms,
    assumption_variants, design, fit_data, lagged_columns, normal_equations, use_mask)
from px4mix.vehicle import VehicleDescription

TAU_SPREAD = 0.2  # relative 1-sigma of a stated SIH_T_TAU (combined with the lag the data show)
PER_ROTOR_MAX_COND = 1e4  # column-normalised condition number up to which per-rotor curves are fitted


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
    d = fit_data(ds, vehicle, motor_tau(vehicle, ds.config))
    drag_free = not d.drag_stated and d.v_axial is not None
    aero = {t: t in aero_terms for t in AERO_TERMS}
    variant = lambda tau: Variant(float(tau), drag_free, d.dv is not None, **aero)  # noqa: E731
    groups = time_blocks(d.t_s, d.flight, block_s)
    nb = int(groups.max()) + 1
    rows = np.arange(len(ds))[:: max(1, -(-len(ds) // MAX_ROWS))]
    cache: dict = {}

    def point(v: Variant, per_rotor: bool, keep: bool = False):
        """Normal equations of all terms at this lag (cached: the variants that only switch terms share them),
        solved for ``v``'s slots; ``keep`` also returns the design chunks (for the residuals)."""
        key = (float(v.tau_s), per_rotor)
        chunks = None
        if keep or key not in cache:
            G, h, _, chunks = normal_equations(d, all_terms(v.tau_s), per_rotor, rows, groups, nb)
            cache[key] = (G, h)
            chunks = chunks if keep else None
        G, h = cache[key]
        use = use_mask(d, v, 2 * n if per_rotor else 2)
        return G, h, use, chunks, solve_masked(G.sum(0), h.sum(0), use)

    tau_guess = float(vehicle.motor_tau_s) if vehicle.stated("SIH_T_TAU") else 0.04
    per_rotor, cond_shared, cond_rotor = _per_rotor(d, variant(tau_guess), rows, n)
    tau_s, tau_sd, tau_src, tau_alt = _motor_lag(d, vehicle, variant, per_rotor, groups, tau_s)
    nominal = variant(tau_s)
    G, h, use, chunks, theta = point(nominal, per_rotor, keep=True)
    rr = tuple(float(v) for v in resid_rms(d, chunks, theta))
    del chunks
    rng = np.random.default_rng(seed)
    cov_boot, n_done = _bootstrap_cov(G, h, use, nb, n_boot, rng)  # 1. noise
    cov_units, J = _unit_cov(d, groups, G, h, use)  # 2. spread across flights (or quarters of a single flight)
    # 3. spread across model assumptions
    alts = assumption_variants(nominal, d, theta, cov_boot + cov_units, use, tau_sd, tau_alt, aero_variants)
    dev = np.array([point(v, per_rotor)[4] - theta for v in alts])
    p = theta.size
    cov_assump = dev.T @ dev / len(dev) if len(dev) else np.zeros((p, p))
    pf = PointFit(theta, cov_boot, cov_units, cov_assump, use, per_rotor, nominal, alts, dev, J, n_done, nb, rr,
                  tau_sd, tau_src, cond_shared, cond_rotor)
    return summarise(ds, vehicle, d, pf, rng, use_priors=use_priors, prior_sd_mass=prior_sd_mass,
                     prior_sd_tmax=prior_sd_tmax, block_s=block_s)


def _per_rotor(d, v_guess: Variant, rows: np.ndarray, n: int) -> tuple[bool, float, float]:
    """Per-rotor curves only where the data separate the rotors (the condition number barely depends on the lag):
    (per rotor, condition number shared, per rotor)."""
    lag_guess = lagged_columns(d, v_guess.tau_s)
    cond_shared = cond_curve([(None, design(d, v_guess, False, rows[:50_000], lag_guess)[0])], d.w,
                             use_mask(d, v_guess, 2), 2)
    cond_rotor = cond_curve([(None, design(d, v_guess, True, rows[:50_000], lag_guess)[0])], d.w,
                            use_mask(d, v_guess, 2 * n), 2 * n)
    return cond_rotor < PER_ROTOR_MAX_COND, cond_shared, cond_rotor


def _motor_lag(d, vehicle: VehicleDescription, variant, per_rotor: bool, groups: np.ndarray, tau_s: float | None):
    """The motor lag: profiled on the data (the wrench carries it; a wrong lag biases the curvature), combined with a
    stated SIH_T_TAU (+-TAU_SPREAD): (tau, its sd, where it comes from, a second lag the data or the description
    argue for (their disagreement is model-form error) or None)."""
    if tau_s is not None:
        return float(tau_s), TAU_SPREAD * tau_s, "given", None
    # the profile on at most PROFILE_ROWS contiguous samples (whole flights first): 22 fits of all of a
    # 1M-sample dataset cost more than the rest of the identification
    cut = int(min(d.Y.shape[0], PROFILE_ROWS))
    dp = d.head(cut)
    gp = groups[:cut]
    nbp = int(gp.max()) + 1
    rows_p = np.arange(cut)[:: max(1, -(-cut // MAX_ROWS))]

    def point_p(tau):
        Gp, hp, use_p, chunks_p = normal_equations(dp, variant(tau), per_rotor, rows_p, gp, nbp)
        return Gp, hp, use_p, chunks_p, solve_masked(Gp.sum(0), hp.sum(0), use_p)

    tau_p, sd_p = profile_tau(point_p, dp)
    if vehicle.stated("SIH_T_TAU") and vehicle.motor_tau_s > 0:
        tau = float(vehicle.motor_tau_s)
        return tau, TAU_SPREAD * tau, (f"SIH_T_TAU stated, +-{100 * TAU_SPREAD:.0f} %; the data's best lag "
                                       f"{tau_p * 1000:.0f} +- {sd_p * 1000:.0f} ms is a variant"), tau_p
    return tau_p, sd_p, f"profiled on the data: {tau_p * 1000:.0f} +- {sd_p * 1000:.0f} ms", None


def _bootstrap_cov(G: np.ndarray, h: np.ndarray, use: np.ndarray, nb: int, n_boot: int, rng) -> tuple[np.ndarray, int]:
    """Block bootstrap of the nominal model from the per-block normal equations: (covariance, bootstraps done)."""
    boot = []
    for _ in range(n_boot):
        c = rng.multinomial(nb, np.full(nb, 1.0 / nb)).astype(float)
        boot.append(solve_masked(np.tensordot(c, G, 1), c @ h, use))
    p = G.shape[1]
    return (np.cov(np.array(boot).T) if len(boot) >= 10 else np.zeros((p, p))), len(boot)


def _unit_cov(d, groups: np.ndarray, G: np.ndarray, h: np.ndarray, use: np.ndarray) -> tuple[np.ndarray, int]:
    """Covariance of the mean across flights (or the quarters of a single flight): (covariance, units used)."""
    if len(np.unique(d.flight)) >= 2:
        unit = d.flight
    else:
        unit = np.floor(4 * (d.t_s - d.t_s.min()) / max(np.ptp(d.t_s), 1e-9)).clip(0, 3).astype(int)
    per_unit = []
    for u_ in np.unique(unit):
        gsel = np.unique(groups[unit == u_])
        if (unit == u_).sum() >= 50:
            per_unit.append(solve_masked(G[gsel].sum(0), h[gsel].sum(0), use))
    J, p = len(per_unit), G.shape[1]
    return (np.cov(np.array(per_unit).T) / J if J >= 2 else np.zeros((p, p))), J
