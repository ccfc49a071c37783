"""Fitting stores the nn's training range and scores validation with the inputs held; `fit` / `evaluate`
report how much of an evaluated flight lies outside it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from px4mix.cli import main
from px4mix.models.artifact import INPUT_RANGE_MARGIN, forward
from px4mix.models.dataset import build_dataset
from px4mix.models.nn_range import WARN_FRACTION, outside_range
from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
from px4mix.models.torch_models import default_spec
from px4mix.models.train import default_train_config, fit_model
from px4mix.vehicle import preset

VEH = preset("sih_quadx")


@pytest.fixture(scope="module")
def fitted():
    eff = SyntheticEffects(ground_effect=True, axial_inflow_per_mps=0.05)
    logs = [synthetic_flight(VEH, seed=s, duration_s=15, thr_mdl_fac=0.4, effects=eff, height_range_m=(0.2, 3)).log
            for s in range(4)]
    ds = build_dataset(logs, VEH)
    F = ds.flight
    split = {"train": np.flatnonzero(F >= 2), "val": np.flatnonzero(F == 0), "test": np.flatnonzero(F == 1)}
    spec = default_spec("nn", battery=True)
    fm = fit_model(ds, split, spec, VEH, default_train_config("nn", epochs=4, ensemble=2), progress=False)
    return ds, split, fm, logs


def test_range_is_the_training_rows_min_max(fitted):
    ds, split, fm, _ = fitted
    r = fm.artifact.meta["input_range"]
    x = ds.features_at(fm.artifact.features, split["train"])
    np.testing.assert_array_equal(r["feature_min"], x.min(axis=0))
    np.testing.assert_array_equal(r["feature_max"], x.max(axis=0))
    np.testing.assert_array_equal(r["wrench_min"], ds.u[split["train"]].min(axis=0))
    assert r["margin"] == INPUT_RANGE_MARGIN
    assert r["free"] == ["battery_v"] and "battery_v" in fm.artifact.features  # recorded, not held
    # the training rows are inside by construction; the other flights are not all inside
    assert outside_range(fm.artifact, x)["fraction"] == 0.0
    xv = ds.features_at(fm.artifact.features, split["val"])
    assert outside_range(fm.artifact, xv)["fraction"] > 0.05


def test_validation_loss_is_that_of_the_held_model(fitted):
    """The member chosen on validation is scored as it will run (held inputs), not as an extrapolating net."""
    ds, split, fm, _ = fitted
    art, v = fm.artifact, split["val"]
    y_scale = float(ds.y[split["train"]].std())
    x = ds.features_at(art.features, v)
    held = float(np.mean(((forward(art, ds.u[v], x) - ds.y[v]) / y_scale) ** 2))
    free = float(np.mean(((forward(art, ds.u[v], x, hold=False) - ds.y[v]) / y_scale) ** 2))
    best = fm.member_val_loss[fm.best_member]
    assert held == pytest.approx(best, rel=2e-3)
    assert abs(free - best) > 10 * abs(held - best)  # unheld it would have been a different number


def test_evaluate_reports_and_warns_when_a_flight_lies_outside(fitted, tmp_path, capsys, monkeypatch):
    import px4mix.models.pipeline as pl

    ds, split, fm, logs = fitted
    monkeypatch.setattr(pl, "load_logs", lambda inputs, mapping=None: logs)
    rc = main(["fit", "a.ulg", "--model", "nn", "--out", str(tmp_path / "o"), "--json", "--vehicle", "sih_quadx",
               "--epochs", "2", "--ensemble", "2", "--motor-inputs", "none"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rng = out["models"]["nn"]["outside_training_range"]
    assert set(rng) == {"train", "val", "test"} and rng["train"]["fraction"] == 0.0
    warned = [n for n in out["notes"] if "outside the nn's training range" in n]
    assert bool(warned) == (rng["test"]["fraction"] > WARN_FRACTION)
    # evaluate on a flight at other heights and rates than the training flights: the fraction and a warning
    far = synthetic_flight(VEH, seed=9, duration_s=10, thr_mdl_fac=0.4, height_range_m=(6, 9)).log
    monkeypatch.setattr(pl, "load_logs", lambda inputs, mapping=None: [far])
    rc = main(["evaluate", str(tmp_path / "o" / "models" / "nn"), "b.ulg", "--vehicle", "sih_quadx"])
    cap = capsys.readouterr()
    assert rc == 0 and "outside the nn's training range: 100.0 % of the samples" in cap.out
    assert "note: 100.0 % of the evaluated samples lie outside the nn's training range (z_m 100 %" in cap.out
    assert "extrapolating" in cap.err  # and the logged warning
