"""Fitting from logs: dataset alignment and refusals, splits, thrust-curve parameters, pipeline, CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from px4mix.cli import main
from px4mix.errors import InsufficientDataError
from px4mix.flightlog import FlightLog, FlightSegments, Signal, SignalName as S
from px4mix.models.dataset import DatasetConfig, build_dataset, split_indices
from px4mix.models.pipeline import FitConfig, evaluate_model, fit_logs
from px4mix.models.px4_params import fit_thrust_curve, write_params_snippet
from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
from px4mix.vehicle import preset, read_qgc_params, standard_geometry, vehicle_from_params

VEH = preset("sih_quadx")
T_MAX = (5.0, 5.2, 4.9, 5.1)


def _logs(n, **kw):
    kw.setdefault("duration_s", 20)
    return [synthetic_flight(VEH, seed=s, **kw) for s in range(n)]


def test_noise_free_thrust_curve_is_recovered_exactly_although_the_log_says_0():
    fl = _logs(2, thr_mdl_fac=0.4, t_max_n=T_MAX, logged_thr_mdl_fac=0.0)
    ds = build_dataset([f.log for f in fl], VEH)
    fit = fit_thrust_curve(ds, VEH)
    assert fit.thr_mdl_fac.value == pytest.approx(0.4, abs=5e-3)
    np.testing.assert_allclose([e.value for e in fit.t_max_n], T_MAX, rtol=2e-3)
    lo, hi = fit.thr_mdl_fac.ci95
    assert lo <= fit.thr_mdl_fac.value <= hi and hi - lo < 0.04  # noise-free: the width is the +-20 % lag assumption
    assert fit.identified
    # MPC_THR_HOVER = m g / sum T_max (thrust-linear collective at hover)
    assert fit.hover_thrust.value == pytest.approx(VEH.mass_kg * 9.80665 / sum(T_MAX), rel=2e-3)


def test_with_exact_accelerations_recovery_is_exact():
    fl = _logs(1, thr_mdl_fac=0.25, t_max_n=T_MAX)
    ds = build_dataset([f.log for f in fl], VEH)
    t = fl[0].extra["t_s"]
    exact = (fl[0].extra["thrust_cmd_n"] @ VEH.wrench_matrix().T)[np.searchsorted(t, ds.t_s)]  # commanded wrench
    ds.wrenches["kinematic_lagged"] = exact  # what the rotors would produce without lag
    ds.y_smoothed = None
    fit = fit_thrust_curve(ds, VEH, n_boot=0, tau_s=0.0, use_priors=False)
    assert fit.thr_mdl_fac.value == pytest.approx(0.25, abs=1e-9)
    np.testing.assert_allclose([e.value for e in fit.t_max_n], T_MAX, rtol=1e-9)


def test_noisy_data_confidence_interval_covers_the_truth():
    fl = _logs(3, thr_mdl_fac=0.35, effects=SyntheticEffects(noise_std=0.01))
    ds = build_dataset([f.log for f in fl], VEH)
    fit = fit_thrust_curve(ds, VEH, seed=1)
    lo, hi = fit.thr_mdl_fac.ci95
    assert lo - 0.01 <= 0.35 <= hi + 0.01
    assert abs(fit.thr_mdl_fac.value - 0.35) < 0.03


def test_thrust_linear_target_gives_a_linear_curve():
    """actuator_motors is thrust-linear: fitting it finds f ~ 0 (it only echoes the allocation)."""
    fl = _logs(1, thr_mdl_fac=0.5)
    ds = build_dataset([f.log for f in fl], VEH, DatasetConfig(target="motor_demand"))
    assert abs(fit_thrust_curve(ds, VEH, n_boot=0).thr_mdl_fac.value) < 5e-3


def test_hexacopter_any_rotor_count():
    hexa = vehicle_from_params({**{k: v for k, v in VEH.params.items() if not k.startswith("CA_ROTOR")}, "MAV_TYPE": 13,
                                "SIH_MASS": 1.5})
    assert hexa.rotor_count == 6
    fl = [synthetic_flight(hexa, duration_s=20, seed=s, thr_mdl_fac=0.3) for s in range(2)]
    ds = build_dataset([f.log for f in fl], hexa)
    fit = fit_thrust_curve(ds, hexa, n_boot=0)
    assert fit.thr_mdl_fac.value == pytest.approx(0.3, abs=5e-3)
    assert len(fit.t_max_n) == 6


def test_refusals_name_what_is_missing():
    fl = _logs(1, duration_s=10)[0].log
    no_out = FlightLog({k: v for k, v in fl.signals.items() if k is not S.MOTOR_OUTPUT}, fl.meta, fl.segments)
    with pytest.raises(InsufficientDataError, match="no motor_output.*has motor_demand"):
        build_dataset([no_out], VEH)
    sparse = dict(fl.signals)
    mo = fl[S.MOTOR_OUTPUT]
    sparse[S.MOTOR_OUTPUT] = Signal.make(S.MOTOR_OUTPUT, mo.t_s[::50], mo.values[::50], "x")
    with pytest.raises(InsufficientDataError, match=r"motor_output logged at 2.0 Hz, too sparse"):
        build_dataset([FlightLog(sparse, fl.meta, fl.segments)], VEH)
    grounded = FlightLog(fl.signals, fl.meta, FlightSegments())
    with pytest.raises(InsufficientDataError, match="no in-air interval"):
        build_dataset([grounded], VEH)
    short = FlightLog(fl.signals, fl.meta, FlightSegments(in_air=[(1.0, 2.6)]))
    with pytest.raises(InsufficientDataError, match=r"only \d+ usable in-air samples"):
        build_dataset([short], VEH)


def test_only_in_air_samples_and_saturated_motors_are_flagged():
    fl = _logs(1, duration_s=10, thr_mdl_fac=0.4)[0].log
    seg = FlightSegments(in_air=[(2.0, 8.0)])
    mo = fl[S.MOTOR_OUTPUT]
    v = mo.values.copy()
    v[400:450, 2] = 1.0  # saturated
    sig = dict(fl.signals)
    sig[S.MOTOR_OUTPUT] = Signal.make(S.MOTOR_OUTPUT, mo.t_s, v, "x")
    ds = build_dataset([FlightLog(sig, fl.meta, seg)], VEH)
    assert ds.t_s.min() >= 2.5 and ds.t_s.max() <= 7.5  # settle margin 0.5 s
    assert ds.info["n_saturated"] == 50 and not ds.saturated.any() and len(ds) == ds.info["n_in_air"] - 50


def test_alignment_uses_the_targets_own_timestamps_at_a_lower_rate():
    fl = _logs(1, duration_s=20, output_rate_hz=20)[0]
    ds = build_dataset([fl.log], VEH)
    assert np.allclose(np.diff(ds.t_s), 0.05)
    t = fl.extra["t_s"]
    i = np.searchsorted(t, ds.t_s)
    np.testing.assert_allclose(ds.y, fl.extra["command"][i], atol=1e-12)
    # the motor lag (SIH_T_TAU) is undone: the wrench the command asked for
    np.testing.assert_allclose(ds.u[:, 0], (fl.extra["thrust_cmd_n"] @ VEH.wrench_matrix().T)[i, 0], rtol=2e-3)


def test_splits_random_and_blocked():
    ds = build_dataset([f.log for f in _logs(5, duration_s=10)], VEH)
    idx, meta = split_indices(ds, "random", seed=0)
    assert sorted(np.concatenate(list(idx.values())).tolist()) == list(range(len(ds)))
    assert abs(len(idx["train"]) / len(ds) - 0.6) < 0.01
    idx, meta = split_indices(ds, "flight", seed=0)
    assert meta["unit"] == "flight"
    sets = [set(np.unique(ds.flight[i])) for i in idx.values()]
    assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
    one = ds.subset(np.flatnonzero(ds.flight == 0))
    idx, meta = split_indices(one, "flight", seed=0, guard_s=0.5)
    assert meta["unit"] == "segment"
    lab = np.full(len(one), -1)
    for j, i in enumerate(idx.values()):
        lab[i] = j
    kept = lab >= 0
    # no sample of one split within the guard of a sample of another split
    t, lk = one.t_s[kept], lab[kept]
    change = np.flatnonzero(np.diff(lk) != 0)
    assert np.all(t[change + 1] - t[change] >= 1.0 - 1e-9)


def test_pipeline_ordering_with_unmodelled_effects_and_outputs(tmp_path):
    eff = SyntheticEffects(ground_effect=True, battery_sag=True, axial_inflow_per_mps=0.05)
    logs = [f.log for f in _logs(5, duration_s=30, thr_mdl_fac=0.4, effects=eff, height_range_m=(0.15, 3))]
    summary = fit_logs(logs, FitConfig(split="flight", epochs=None, progress=False), vehicle=VEH, out_dir=tmp_path)
    mse = {n: m["mse"]["test"] for n, m in summary["models"].items()}
    assert mse["nn"] < mse["baseline_features"] <= mse["baseline"]
    assert mse["nn"] < 0.6 * mse["baseline"]
    assert summary["split"] == "flight" and summary["split_info"]["unit"] == "flight"
    for m in summary["models"].values():
        assert set(m["mse"]) >= {"train", "val", "test"} and len(m["per_motor"]) == 4 and "fit_percent" in m
    assert {"THR_MDL_FAC", "MPC_THR_HOVER"} <= set(summary["px4_params"])
    assert summary["n_samples"]["test"] > 0
    for f in ("fit.json", "report.html", "mse_table.png", "error_histograms.png", "px4_params.params",
              "models/nn/model.json", "models/baseline/weights.npz"):
        assert (tmp_path / f).is_file(), f
    params = read_qgc_params(tmp_path / "px4_params.params")
    assert params["THR_MDL_FAC"] == pytest.approx(summary["px4_params"]["THR_MDL_FAC"])
    ev = evaluate_model(tmp_path / "models" / "nn", logs[:1], vehicle=VEH)
    assert ev["mse"]["test"] < 10 * mse["nn"] + 1e-6


def test_params_snippet_carries_the_interval(tmp_path):
    ds = build_dataset([f.log for f in _logs(1, thr_mdl_fac=0.4)], VEH)
    fit = fit_thrust_curve(ds, VEH)
    vals = write_params_snippet(tmp_path / "p.params", fit, "ardupilot")
    text = (tmp_path / "p.params").read_text()
    assert "MOT_THST_EXPO" in text and "95% CI" in text
    assert vals["MOT_THST_EXPO"] == pytest.approx(0.4, abs=5e-3)


def test_cli_fit_and_evaluate(tmp_path, capsys, monkeypatch):
    import px4mix.models.pipeline as pl

    logs = [f.log for f in _logs(3, duration_s=15, thr_mdl_fac=0.4)]
    monkeypatch.setattr(pl, "load_logs", lambda inputs, mapping=None: logs)
    rc = main(["fit", "a.ulg", "b.ulg", "--model", "baseline", "--split", "random", "--out", str(tmp_path / "o"),
               "--json", "--vehicle", "sih_quadx", "--epochs", "3", "--ensemble", "2", "--compare-splits"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "random" and list(out["models"]) == ["baseline"]
    assert set(out["split_comparison"]["baseline"]) == {"random", "flight"}
    assert out["px4_params"]["THR_MDL_FAC"] == pytest.approx(0.4, abs=5e-3)
    rc = main(["evaluate", str(tmp_path / "o" / "models" / "baseline"), "a.ulg", "--vehicle", "sih_quadx", "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["kind"] == "baseline"


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    rc = main(["fit", str(tmp_path / "missing.ulg"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "missing.ulg: no such file" in err[0]
