"""Thrust-curve identification (px4mix.models.thrust_curve): interval coverage over random vehicles, priors, the
motor lag, and null values with the reason where the data cannot separate T_max from the curvature."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.models.dataset import build_dataset
from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
from px4mix.models.thrust_curve import fit_thrust_curve, lag
from px4mix.vehicle import preset

VEH = preset("sih_quadx")


def random_vehicle(i: int):
    rng = np.random.default_rng([i, 3])
    f = float(rng.uniform(0.1, 0.6))
    t_max = float(rng.uniform(4.5, 7.0))
    veh = VEH.with_params(SIH_MASS=float(rng.uniform(0.8, 1.4)), SIH_T_TAU=float(rng.uniform(0.02, 0.06)),
                          SIH_T_MAX=t_max, **{f"CA_ROTOR{k}_CT": t_max for k in range(4)})
    spread = tuple(t_max * (1 + rng.uniform(-0.03, 0.03, 4)))
    return veh, f, spread


def test_95_percent_intervals_cover_the_truth_over_20_random_vehicles():
    """>= 90 % of the 95 % intervals hold the true THR_MDL_FAC; where the tool says identified, |error| <= 0.05."""
    covered, errors = [], []
    for i in range(20):
        veh, f, t_max = random_vehicle(i)
        fl = synthetic_flight(veh, duration_s=20, seed=100 + i, thr_mdl_fac=f, t_max_n=t_max,
                              effects=SyntheticEffects(noise_std=0.01), height_range_m=(0.8, 4.0))
        fit = fit_thrust_curve(build_dataset([fl.log], veh), veh, n_boot=100, seed=i)
        ci = fit.thr_mdl_fac.ci95 or fit.diagnostics["thr_mdl_fac_ci95_if_forced"]
        assert 0.0 <= ci[0] <= ci[1] <= 1.0
        covered.append(ci[0] <= f <= ci[1])
        if fit.identified:
            errors.append(abs(fit.thr_mdl_fac.value - f))
            assert all(e.value > 0 for e in fit.t_max_n)
    assert np.mean(covered) >= 0.9, covered
    assert len(errors) >= 10 and max(errors) <= 0.05, errors


def test_lag_filter_is_the_exact_discrete_first_order_lag():
    t = np.arange(200) * 0.01
    x = np.where(t >= 0.5, 1.0, 0.2)[:, None]
    y = lag(x, t, [(0, 200)], 0.05)
    a = np.exp(-0.01 / 0.05)
    ref = np.empty_like(x)
    ref[0] = x[0]
    for k in range(1, 200):
        ref[k] = a * ref[k - 1] + (1 - a) * x[k]
    np.testing.assert_allclose(y, ref, rtol=1e-12)
    assert lag(x, t, [(0, 200)], 0.0) is x


def test_the_logged_mass_and_ct_pin_a_narrow_hover_only_with_their_stated_uncertainty():
    """Hover-only commands (0.53-0.62): data alone leave THR_MDL_FAC wide open; CT and mass stated as priors narrow
    it, and the interval reflects the prior's +-5 % / +-2 % (it is not a free lunch)."""
    fl = synthetic_flight(VEH, duration_s=20, seed=7, thr_mdl_fac=0.37, height_range_m=(2.0, 2.1),
                          effects=SyntheticEffects(noise_std=0.2))
    ds = build_dataset([fl.log], VEH)
    free = fit_thrust_curve(ds, VEH, use_priors=False, n_boot=100)
    pinned = fit_thrust_curve(ds, VEH, n_boot=100)
    assert pinned.diagnostics["priors"]["t_max"]["source"] == "CA_ROTORn_CT"
    w_free = np.diff(free.thr_mdl_fac.ci95 or free.diagnostics["thr_mdl_fac_ci95_if_forced"])[0]
    w_pin = np.diff(pinned.thr_mdl_fac.ci95 or pinned.diagnostics["thr_mdl_fac_ci95_if_forced"])[0]
    assert w_pin < 0.8 * w_free
    lo, hi = pinned.thr_mdl_fac.ci95 or pinned.diagnostics["thr_mdl_fac_ci95_if_forced"]
    assert lo <= 0.37 <= hi


def test_without_mass_only_the_thrust_to_weight_ratio_is_reported():
    veh = VEH.with_params(SIH_MASS=1.0)  # overridden: stated
    from px4mix.vehicle import vehicle_from_params

    bare = vehicle_from_params({k: v for k, v in VEH.params.items() if k != "SIH_MASS"}, name="bare", origin="log x.ulg")
    assert not bare.stated("SIH_MASS") and veh.stated("SIH_MASS")
    fl = synthetic_flight(VEH, duration_s=20, seed=3, thr_mdl_fac=0.4, height_range_m=(0.8, 4.0))
    fit = fit_thrust_curve(build_dataset([fl.log], bare), bare, n_boot=50)
    assert fit.identified and fit.thr_mdl_fac.value == pytest.approx(0.4, abs=0.03)
    assert all(e.value is None and "SIH_MASS not stated" in e.reason for e in fit.t_max_n)
    # thrust-to-weight ratio: sum T_max / (m g) = 4 * 5 N / 9.807 N
    assert fit.thrust_to_weight.value == pytest.approx(20.0 / 9.80665, rel=0.03)


def test_axial_inflow_is_modelled_not_absorbed_by_the_curvature():
    """Thrust x (1 - 0.06 V_a) (a climb lowers it): the nominal model's inflow term identifies THR_MDL_FAC within
    0.03 with an interval holding the truth; the static curve alone leaves it unidentified (the curvature would
    have to absorb the speed dependence). On RotorPy's drag + translational-lift flights (BENCHMARKS.md, fitting
    session 5) the same terms took 20 random vehicles from 75-85 % to 100 % coverage."""
    ok, without = 0, 0
    for i in (0, 2, 3):
        veh, f, t_max = random_vehicle(i)
        fl = synthetic_flight(veh, duration_s=20, seed=100 + i, thr_mdl_fac=f, t_max_n=t_max,
                              effects=SyntheticEffects(noise_std=0.01, axial_inflow_per_mps=0.06),
                              height_range_m=(0.8, 4.0))
        ds = build_dataset([fl.log], veh)
        fit = fit_thrust_curve(ds, veh, n_boot=100, seed=i)
        assert fit.identified and abs(fit.thr_mdl_fac.value - f) <= 0.03, (i, f, fit.thr_mdl_fac)
        assert fit.thr_mdl_fac.ci95[0] <= f <= fit.thr_mdl_fac.ci95[1]
        inflow = fit.diagnostics["speed_terms"]["inflow"]
        assert inflow["value"] > 3 * inflow["sd"]  # found, with the physical sign (a climb lowers the thrust)
        # where the inflow acts (after the motor lag, as on a rotor; before it, as this simulator has it) is a
        # model-form variant of the interval
        assert any("inflow inside the lag" in k for k in fit.diagnostics["thr_mdl_fac_by_assumption"])
        ok += 1
        static = fit_thrust_curve(ds, veh, n_boot=100, seed=i, aero_terms=())
        without += static.identified
        ci_static = static.thr_mdl_fac.ci95 or static.diagnostics["thr_mdl_fac_ci95_if_forced"]
        assert np.diff(ci_static)[0] > 1.5 * np.diff(fit.thr_mdl_fac.ci95)[0]
    assert ok == 3 and without == 0
