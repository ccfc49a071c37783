"""The thrust-curve fit's result: priors, posterior draws truncated to the physical range, the reported intervals
and, where the data do not identify the curve, the null values with the reason and the manoeuvre that would
(px4mix.models.thrust_curve computes the point fit and its covariances; see its docstring).

Derived values come from draws of the posterior truncated to the physical range (0 <= f <= 1, T_max > 0, hover
thrust < 1): no value outside it is ever reported. When the 95 % interval of THR_MDL_FAC is wider than
IDENTIFIED_CI_WIDTH the values are null with the reason (command span, condition number, the dominant source of
spread)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from px4mix.frames import GRAVITY_MPS2
from px4mix.models.dataset import MixerDataset
from px4mix.models.thrust_terms import FitData, Variant, slot, variant_name
from px4mix.vehicle import VehicleDescription

IDENTIFIED_CI_WIDTH = 0.12  # widest 95 % interval of THR_MDL_FAC still reported as a value
PRIOR_SD_MASS = 0.02  # relative 1-sigma of a stated SIH_MASS (a weighed vehicle; payload and battery vary)
PRIOR_SD_TMAX = 0.05  # relative 1-sigma of a stated CA_ROTORn_CT / SIH_T_MAX (a thrust-stand or datasheet value)
PX4_DEFAULT_CT = 6.5
MIN_PHYSICAL = 0.2  # below this fraction of physical posterior draws the static curve does not explain the data
N_DRAWS = 4000
SWEEP = ("fly a throttle sweep (climbs and descents across the throttle range, or PX4's system-identification "
         "flight) so the commands span >= 0.3")
SPEED_TERMS = (("lift", "lift", "N per (m/s)^2 of transverse speed"),
               ("inflow", "inflow", "N per m/s of axial speed per unit summed command"),
               ("damping_roll", "damp_p", "N m per rad/s per unit summed command"),
               ("damping_pitch", "damp_q", "N m per rad/s per unit summed command"),
               ("quadratic_drag", "quad", "N per (m/s)^2"))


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
class PointFit:
    """What the fit hands over: the nominal model's coefficients, their covariance by source, the assumption
    variants and their deviations, and the conditioning and lag diagnostics."""

    theta: np.ndarray
    cov_boot: np.ndarray  # noise (block bootstrap)
    cov_units: np.ndarray  # across flights (or quarters of one flight)
    cov_assump: np.ndarray  # across the assumption variants
    use: np.ndarray  # the slots the nominal model uses
    per_rotor: bool
    nominal: Variant
    alts: list
    dev: np.ndarray  # (len(alts), p) each variant's coefficients minus theta
    n_units: int
    n_boot: int
    n_blocks: int
    residual_rms: tuple[float, ...]
    tau_sd: float
    tau_source: str
    cond_shared: float
    cond_rotor: float

    @property
    def cov_data(self) -> np.ndarray:
        return self.cov_boot + self.cov_units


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


def _posterior(pf: PointFit, cov: np.ndarray, vehicle: VehicleDescription, n_curve: int, use_priors: bool,
               prior_sd_mass: float, prior_sd_tmax: float):
    """The Gaussian update of the mean T_max with its prior (in the data's newtons, computed with the stated mass):
    (theta, cov, the priors as reported, the prior)."""
    n, p = vehicle.rotor_count, pf.theta.size
    prior = t_max_prior(vehicle) if use_priors else None
    mass_stated = vehicle.stated("SIH_MASS")
    priors = {"mass": {"value": vehicle.mass_kg, "sd_rel": prior_sd_mass, "source": "SIH_MASS"} if mass_stated else None,
              "t_max": None}
    theta_post, cov_post = pf.theta.copy(), cov.copy()
    if prior is not None and mass_stated:
        a = np.zeros(p)
        a[:n_curve] = 1.0 / n if pf.per_rotor else 1.0
        sd = prior[0] * np.hypot(prior_sd_tmax, prior_sd_mass)
        s = float(a @ cov @ a) + sd**2
        k = cov @ a / s
        theta_post = pf.theta + k * (prior[0] - a @ pf.theta)
        cov_post = cov - np.outer(k, a @ cov)
        priors["t_max"] = {"value": prior[0], "sd_rel": prior_sd_tmax, "source": prior[1]}
    return theta_post, 0.5 * (cov_post + cov_post.T), priors, prior


def _derived_fn(vehicle: VehicleDescription, per_rotor: bool):
    """theta draws (k, p) -> (THR_MDL_FAC, per-rotor T_max, hover thrust, per-rotor f) per draw."""
    n = vehicle.rotor_count
    up = -vehicle.rotor_axes_frd[:, 2]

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

    return derived


def _estimate(samples: np.ndarray, phys: np.ndarray, value: float, lo_hi=None) -> Estimate:
    s = samples[phys]
    lo, hi = np.percentile(s, [2.5, 97.5])
    if lo_hi is not None:
        value = float(np.clip(value, *lo_hi))
    # the interval always holds the point estimate (at a physical bound the truncated draws may not)
    return Estimate(float(value), (float(min(lo, value)), float(max(hi, value))))


# --- the result ----------------------------------------------------------------------------------------------------

def summarise(ds: MixerDataset, vehicle: VehicleDescription, d: FitData, pf: PointFit, rng: np.random.Generator, *,
              use_priors: bool, prior_sd_mass: float, prior_sd_tmax: float, block_s: float) -> ThrustCurveFit:
    """Priors, posterior draws, intervals and null reasons from the point fit (module docstring)."""
    n, theta, p, nominal = vehicle.rotor_count, pf.theta, pf.theta.size, pf.nominal
    per_rotor, use, J, nb, rr = pf.per_rotor, pf.use, pf.n_units, pf.n_blocks, pf.residual_rms
    n_curve = 2 * n if per_rotor else 2
    cov = pf.cov_boot + pf.cov_units + pf.cov_assump
    theta_post, cov_post, priors, prior = _posterior(pf, cov, vehicle, n_curve, use_priors, prior_sd_mass,
                                                     prior_sd_tmax)
    mass_stated = priors["mass"] is not None
    # derived values from draws of the posterior, truncated to the physical range
    draws = rng.multivariate_normal(theta_post, cov_post + 1e-18 * np.eye(p), size=N_DRAWS, method="eigh")
    derived = _derived_fn(vehicle, per_rotor)
    f_d, tm_d, hov_d, fi_d = derived(draws)
    phys = (f_d >= 0) & (f_d <= 1) & np.all(tm_d > 0, axis=1) & (hov_d > 0) & (hov_d < 1)
    frac_phys = float(phys.mean())
    f_pt, tm_pt, hov_pt, fi_pt = (v[0] for v in derived(theta_post))
    sd_f = {}
    for name, cv in (("noise (block bootstrap)", pf.cov_boot), ("across flights", pf.cov_units),
                     ("across lag/drag/battery assumptions", pf.cov_assump)):
        dd = rng.multivariate_normal(theta, 0.5 * (cv + cv.T) + 1e-18 * np.eye(p), size=500, method="eigh")
        sd_f[name] = float(np.nanstd(derived(dd)[0]))
    cmd = ds.y.mean(axis=1)
    span = [float(np.percentile(cmd, 1)), float(np.percentile(cmd, 99))]
    cov_data = pf.cov_data
    diag = {"command_span": span, "condition_number": pf.cond_shared, "condition_number_per_rotor": pf.cond_rotor,
            "per_rotor": per_rotor, "tau_s": nominal.tau_s, "tau_sd_s": pf.tau_sd, "tau_source": pf.tau_source,
            "drag": ({"fitted_n_per_mps": float(theta[slot(p, "drag")])} if nominal.drag else
                     {"stated_n_per_mps": vehicle.drag_linear_n_per_mps} if d.drag_stated else None),
            "speed_terms": {  # fitted coefficients (sd: noise + across flights), None where the term is off
                name: ({"value": float(theta[slot(p, s)]), "sd": float(np.sqrt(max(cov_data[slot(p, s), slot(p, s)], 0))),
                        "unit": unit} if use[slot(p, s)] else None)
                for name, s, unit in SPEED_TERMS},
            "battery_kappa": (float((theta[slot(p, "bat_sq")] + theta[slot(p, "bat_lin")])
                                    / max(theta[:n_curve].sum() / (n if per_rotor else 1), 1e-9))
                              if nominal.battery else None),
            "priors": priors, "physical_fraction": frac_phys, "thr_mdl_fac_sd_by_source": sd_f,
            "n_flights_or_parts": J, "unconstrained_thr_mdl_fac": float(f_pt),
            "thr_mdl_fac_by_assumption": {variant_name(v): float(derived(theta + dv_)[0][0])
                                          for v, dv_ in zip([nominal] + pf.alts, [np.zeros(p)] + list(pf.dev))}}
    method = (("per-rotor" if per_rotor else "shared") + f" curve, lag {nominal.tau_s * 1000:.0f} +- {pf.tau_sd * 1000:.0f} ms ({pf.tau_source})"
              + (", drag fitted" if nominal.drag else ", stated drag" if d.drag_stated else "")
              + (", battery term" if nominal.battery else "")
              + (f", prior on T_max from {prior[1]} +-{100 * prior_sd_tmax:.0f} % and SIH_MASS +-{100 * prior_sd_mass:.0f} %"
                 if priors["t_max"] else "")
              + f"; {pf.n_boot} block bootstraps ({block_s:g} s), spread over {J} flights/parts and {len(pf.alts)} "
              "assumption variants")
    if frac_phys < MIN_PHYSICAL:
        why = (f"a static thrust curve does not explain these data: only {100 * frac_phys:.0f} % of the posterior is "
               f"physical (unconstrained THR_MDL_FAC {f_pt:.3g}); unmodelled effects (ground effect, inflow, battery) "
               f"or wrong mass/inertia dominate")
        return null_fit(why, diag, rr, len(ds), nb, method, n)
    f_est = _estimate(f_d, phys, f_pt, (0.0, 1.0))
    hover = _estimate(hov_d, phys, hov_pt)
    twr = _estimate(1.0 / hov_d, phys, 1.0 / hov_pt)
    if f_est.ci95[1] - f_est.ci95[0] > IDENTIFIED_CI_WIDTH:
        why = _wide_reason(f_est, sd_f, span, J, pf.cond_shared, priors["t_max"] is not None)
        out = null_fit(why, diag, rr, len(ds), nb, method, n)
        return ThrustCurveFit(out.thr_mdl_fac, out.t_max_n, hover, NULL, twr, out.per_rotor_fac, rr, len(ds), nb,
                              method, why, {**diag, "thr_mdl_fac_ci95_if_forced": list(f_est.ci95)})
    mass_draw = np.exp(prior_sd_mass * rng.standard_normal(N_DRAWS)) if mass_stated else np.ones(N_DRAWS)
    t_max = []
    for i in range(n):
        if not mass_stated:
            t_max.append(Estimate(None, None, "SIH_MASS not stated: the data give thrust per unit mass; "
                                              f"thrust-to-weight ratio {twr.value:.3f} instead"))
        else:
            t_max.append(_estimate(tm_d[:, i] * mass_draw, phys, tm_pt[i]))
    from px4mix.models.synthetic import invert_thrust_curve

    xh = np.array([invert_thrust_curve(np.array([hh]), ff)[0] for hh, ff in zip(hov_d[phys][:1000], f_d[phys][:1000])])
    xh_pt = float(invert_thrust_curve(np.array([hover.value]), f_est.value)[0])
    lo, hi = np.percentile(xh, [2.5, 97.5])
    h_cmd = Estimate(xh_pt, (float(min(lo, xh_pt)), float(max(hi, xh_pt))))
    per_fac = tuple(float(np.clip(v, 0, 1)) if np.isfinite(v) and -0.05 <= v <= 1.05 else None for v in fi_pt) \
        if per_rotor else (f_est.value,) * n
    return ThrustCurveFit(f_est, tuple(t_max), hover, h_cmd, twr, per_fac, rr, len(ds), nb, method, None, diag)


def _wide_reason(f_est: Estimate, sd_f: dict, span: list, J: int, cond_shared: float, t_max_prior: bool) -> str:
    """Why THR_MDL_FAC's interval is too wide to report, by its dominant source, and what would narrow it."""
    main = max(sd_f, key=sd_f.get)
    head = (f"THR_MDL_FAC not identified: 95 % interval {f_est.ci95[0]:.2f}-{f_est.ci95[1]:.2f} is wider than "
            f"{IDENTIFIED_CI_WIDTH:g}")
    wide_span = span[1] - span[0] >= 0.3
    if main.startswith("across lag") and wide_span:
        return (f"{head}, mostly from the model assumptions (sd {sd_f[main]:.3f} {main}): effects the curve "
                "does not model (ground effect, wind, battery) shift it; fly away from the ground at steady "
                "battery, or fit a mixer with features instead")
    if main == "across flights" and wide_span:
        return (f"{head}, mostly because the flights disagree (sd {sd_f[main]:.3f} across {J} flights/parts; "
                f"commands span {span[0]:.2f}-{span[1]:.2f}, condition number {cond_shared:.0f}): with this few "
                "flights the spread between them is itself uncertain. To pin it down fly more flights of the same "
                "vehicle, each with a throttle sweep (climbs and descents), in calm air")
    return (f"{head}. The commands span {span[0]:.2f}-{span[1]:.2f} (1st-99th percentile), where x^2 and x "
            f"are nearly collinear (condition number {cond_shared:.0f}): the data trade T_max against the "
            f"curvature. To separate them {SWEEP}"
            + ("" if t_max_prior else "; or state CA_ROTORn_CT and SIH_MASS (used as priors)"))


def null_fit(why: str, diag: dict, rr, n_samples: int, nb: int, method: str, n: int) -> ThrustCurveFit:
    """Every value null with ``why`` (the diagnostics kept)."""
    e = Estimate(None, None, why)
    return ThrustCurveFit(e, (Estimate(None, None, "thrust curve not identified"),) * n, NULL, NULL, NULL,
                          (None,) * n, rr, n_samples, nb, method, why, diag)
