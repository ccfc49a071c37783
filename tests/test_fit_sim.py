"""Acceptance on simulated PX4 flights (px4mix.sim): known-parameter recovery and the effect ordering."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import px4mix.sim as sim  # noqa: E402  (the simulator is part of the product: never skipped)

from px4mix.models.dataset import DatasetConfig, build_dataset, split_indices  # noqa: E402
from px4mix.models.pipeline import FitConfig, fit_logs  # noqa: E402
from px4mix.models.artifact import forward  # noqa: E402
from px4mix.models.px4_params import curve_from_baseline, fit_thrust_curve  # noqa: E402
from px4mix.models.synthetic import invert_thrust_curve  # noqa: E402
from px4mix.models.torch_models import default_spec  # noqa: E402
from px4mix.models.train import default_train_config, fit_model  # noqa: E402
from px4mix.vehicle import preset  # noqa: E402


SWEEP = {"name": "sweep", "vehicle": "quad500", "seed": 3, "mission": [
    {"type": "takeoff", "height_m": 8.0, "duration_s": 6.0}, {"type": "hover", "height_m": 8.0, "duration_s": 2.0},
    {"type": "chirp", "axis": "thrust", "amplitude": 0.3, "f0_hz": 0.2, "f1_hz": 1.5, "duration_s": 16.0},
    {"type": "doublet", "axis": "thrust", "amplitude": 0.3, "period_s": 1.5, "repeats": 3},
    {"type": "hover", "height_m": 8.0, "duration_s": 2.0}]}


def test_baseline_recovers_the_simulators_thrust_curve_when_the_logged_value_is_wrong():
    """quad500: true THR_MDL_FAC 0.3, T_max 8.55 N, motor lag 33 ms; the mixer flies with THR_MDL_FAC = 0.

    Waypoint legs keep the commands within 0.58-0.70, yet with the stated lag they identify the curvature; a
    throttle sweep (thrust chirp and doublets, commands 0.23-0.97) identifies it to a few hundredths and T_max to
    2 %. (Null values with the reason for a narrow noisy hover: tests/test_fit_friction.py.)"""
    from px4mix.sim.scenario import scenario_from_dict

    v = preset("quad500")
    sc = dataclasses.replace(sim.load_scenario("waypoints"), vehicle=v)
    res = sim.simulate(sc, mixer=sim.Px4Mixer(v, thr_mdl_fac=0.0))
    # the kinematic wrench: the setpoint one (auto's pick for a PX4 log) is mapped to the commands by the very mixer
    # flying with the wrong THR_MDL_FAC, so a baseline fitted on it learns 0
    ds = build_dataset([res.flightlog], v, DatasetConfig(wrench_source="kinematic"))
    fit = fit_thrust_curve(ds, v)
    assert fit.identified  # the motor lag is stated (33 ms) and no spurious drag is added: the legs suffice
    assert fit.thr_mdl_fac.value == pytest.approx(0.3, abs=0.05)
    lo, hi = fit.thr_mdl_fac.ci95
    assert lo <= 0.3 <= hi and hi - lo <= 0.12
    sweep = sim.simulate(scenario_from_dict(SWEEP), mixer=sim.Px4Mixer(v, thr_mdl_fac=0.0))
    fit_sweep = fit_thrust_curve(build_dataset([sweep.flightlog], v), v)
    assert fit_sweep.identified
    assert fit_sweep.thr_mdl_fac.value == pytest.approx(0.3, abs=0.03)
    lo, hi = fit_sweep.thr_mdl_fac.ci95
    assert lo <= 0.3 <= hi and hi - lo < 0.12
    np.testing.assert_allclose([e.value for e in fit_sweep.t_max_n], v.max_thrust_n, rtol=0.02)
    # The sqrt baseline trained as the paper does (command from wrench, MSE on the command) sees the input noise
    # of the lag-inverted 250 Hz wrench (errors-in-variables), which biases its curvature (f ~ 0.36 here); the
    # forward fit above is the estimator the tool reports. The trained model still reproduces the command at
    # hover and across the range it flew.
    split, _ = split_indices(ds, "flight", seed=0)
    fm = fit_model(ds, split, default_spec("baseline"), v.with_params(THR_MDL_FAC=0.0), default_train_config("baseline"),
                   curve=None, progress=False)
    f, _, t_max = curve_from_baseline(fm.artifact, v)
    assert 0.25 < f < 0.45
    hover_truth = float(invert_thrust_curve(np.array([v.mass_kg * 9.80665 / (4 * v.max_thrust_n)]), 0.3)[0])
    hover_model = forward(fm.artifact, np.array([[v.mass_kg * 9.80665, 0.0, 0.0, 0.0]]))[0]
    np.testing.assert_allclose(hover_model, hover_truth, rtol=0.02)


@pytest.mark.slow
def test_effects_ordering_on_held_out_simulated_flights(tmp_path):
    """Ground effect + rotor/frame drag + battery sag: nn < baseline_features <= baseline on held-out flights."""
    sc = sim.load_scenario("fit_and_diagnose").with_duration(45.0)
    eff = sim.parse_effects("ground_effect,rotor_drag,frame_drag,battery_sag:capacity_mah=1500")
    res = sim.simulate_batch(sc, [eff] * 5, list(range(5)))
    from px4mix.sim.recorder import build_flightlog

    logs = [build_flightlog(res.vehicle(b), seed=b) for b in range(5)]
    cfg = FitConfig(split="flight", progress=False, dataset=DatasetConfig(wrench_source="kinematic"))
    s = fit_logs(logs, cfg, vehicle=sc.vehicle, out_dir=tmp_path)
    mse = {k: m["mse"]["test"] for k, m in s["models"].items()}
    assert s["split_info"]["unit"] == "flight"
    assert mse["nn"] < mse["baseline_features"] <= mse["baseline"]
    assert mse["nn"] <= 0.6 * mse["baseline"]
    assert s["recommended"] == "nn"
