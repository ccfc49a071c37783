"""Session-4 fitting changes: early stopping on the validation split, the network's warm start (its MLP starts as
the thrust curve), and state-only default features that carry over to a held-out flight."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.features import FEATURE_SETS
from px4mix.models.torch_models import default_spec
from px4mix.models.train import TrainConfig, default_train_config, mlp_sqrt_init, train_ensemble


def _model_and_data(seed=0):
    import torch

    from px4mix.models.torch_models import EnsembleMixer
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    P = veh.allocation_matrix()
    rng = np.random.default_rng(seed)
    spec = default_spec("nn", features=("z_m", "battery_v"))
    init = {"m": np.full((2, 4), 0.1), "g": np.ones((2, 4)), "b": np.zeros((2, 4))}
    model = EnsembleMixer(spec, 2, P, init, 0.4, 0.1, seed=seed)

    def data(n, signal: bool):
        u = torch.as_tensor(rng.standard_normal((n, 4)), dtype=torch.float32)
        x = torch.as_tensor(rng.standard_normal((n, 2)), dtype=torch.float32)
        y = 0.4 + 0.01 * x[:, :1] + (0.05 * torch.tanh(u @ torch.as_tensor(P.T, dtype=torch.float32)) if signal else 0)
        return u, x, y

    # validation flight without the training flights' wrench dependence: the net's first epochs fit the common
    # mean (validation improves), then it learns the training flights' own map (validation worsens)
    return model, data(6_000, True), data(2_000, False)


def test_early_stopping_stops_patience_epochs_after_the_last_gain_and_keeps_the_best_weights():
    model, train, val = _model_and_data()
    cfg = TrainConfig(optimiser="adam", epochs=60, lr=1e-2, ensemble=2, max_steps_per_epoch=20, batch_size=64,
                      patience=4)
    hist = train_ensemble(model, train, val, cfg, y_scale=0.05, progress=False)
    last = hist[-1]
    epochs = [h for h in hist if "steps" in h]
    assert last["stopped_early_at"] is not None and last["epochs_run"] == len(epochs) < 60
    # the last epoch with a gain (> 0.1 % below the running best of some member), then `patience` epochs without
    best = np.array(hist[0]["val"])
    last_gain = 0
    for h in epochs:
        v = np.array(h["val"])
        if (v < best * (1 - cfg.min_rel_improvement)).any():
            last_gain = h["epoch"]
        best = np.minimum(best, v)
    assert last["epochs_run"] == last_gain + 4
    # every member holds its best-by-validation weights, not the last epoch's
    from px4mix.models.train import member_losses

    now = member_losses(model, *val, 0.05).numpy()
    np.testing.assert_allclose(now, last["best_val"], rtol=1e-5)
    assert (np.array(epochs[-1]["val"]) > now).all()


def test_without_patience_every_epoch_runs():
    model, train, val = _model_and_data()
    cfg = TrainConfig(optimiser="adam", epochs=12, lr=1e-2, ensemble=2, max_steps_per_epoch=20, batch_size=64)
    hist = train_ensemble(model, train, val, cfg, y_scale=0.05, progress=False)
    assert hist[-1]["epochs_run"] == 12 and hist[-1]["stopped_early_at"] is None


def test_defaults_stop_early_and_name_state_only_features():
    assert default_train_config("nn").patience == 10 and default_train_config("baseline").patience == 8
    assert default_spec("nn", battery=True).features == FEATURE_SETS["x1"] + ("battery_v",)
    assert default_spec("nn").features == FEATURE_SETS["x1"]
    assert "pos_n_m" not in default_spec("nn", battery=True).features  # absolute position: not by default
    assert default_spec("nn", features=FEATURE_SETS["x2"]).features == FEATURE_SETS["x2"]  # the paper's set by name
    with pytest.raises(Exception, match="patience"):
        TrainConfig(patience=0)


def test_mlp_warm_start_is_the_curve_it_was_given():
    """The ReLU spline of the network's warm start reproduces a sqrt curve over the data's range of o (its argument
    1.0-7.0: flying thrust) to < 1 % of the curve's span, and its state weights are zero (member 0) or tiny."""
    rng = np.random.default_rng(0)
    o = [rng.standard_normal((5_000, 4)) for _ in range(3)]
    curves = [lambda v, a=a: (np.sqrt(np.maximum(4.0 + 0.8 * v, 0.0)) - 2.0) * a for a in (1.0, 1.1, 0.9)]
    w = mlp_sqrt_init(o, curves, 10, 3, rng)
    for k in range(3):
        grid = np.linspace(o[k].min(), o[k].max(), 500)
        h = np.maximum(grid[:, None] * w["W1"][k, :, 0] + w["b1"][k], 0.0)
        out = h @ w["W2"][k, 0] + w["b2"][k, 0]
        want = curves[k](grid)
        assert np.abs(out - want).max() < 0.01 * np.ptp(want)
    assert np.all(w["W1"][0, :, 1:] == 0) and 0 < np.abs(w["W1"][1:, :, 1:]).max() < 0.01


def test_nn_epoch0_equals_the_baselines_physics_curve_on_real_data():
    """fit_model: the network's validation loss before its first step is the sqrt baseline's (same physics
    initialisation of the curve, member 0) up to the spline's error; a random MLP starts far worse."""
    from px4mix.models.dataset import build_dataset, split_indices
    from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
    from px4mix.models.thrust_curve import fit_thrust_curve
    from px4mix.models.train import fit_model
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    logs = [synthetic_flight(veh, duration_s=15, seed=s, thr_mdl_fac=0.4, effects=SyntheticEffects(ground_effect=True),
                             height_range_m=(0.2, 3)).log for s in range(3)]
    ds = build_dataset(logs, veh)
    split, _ = split_indices(ds, "flight", seed=0)
    curve = fit_thrust_curve(ds.subset(split["train"]), veh, seed=0, n_boot=0)
    val0 = {}
    for kind in ("baseline", "nn"):
        fm = fit_model(ds, split, default_spec(kind, battery=True), veh, default_train_config(kind, epochs=1), curve,
                       progress=False)
        val0[kind] = fm.history[0]["val"][0]
    import px4mix.models.train as train

    mp = pytest.MonkeyPatch()
    mp.setattr(train, "mlp_sqrt_init", lambda *a, **k: {})  # the network's MLP as torch initialises it
    try:
        cold = fit_model(ds, split, default_spec("nn", battery=True), veh, default_train_config("nn", epochs=1), curve,
                         progress=False).history[0]["val"][0]
    finally:
        mp.undo()
    assert val0["baseline"] < 1e-4  # the physics curve alone explains these noise-free flights
    assert val0["nn"] < 2 * val0["baseline"]
    assert cold > 1000 * val0["nn"]


def test_nn_warm_start_from_the_trained_baseline():
    """Given the trained sqrt baseline (as fit_logs passes it), the network starts where the baseline ended: its
    validation loss before the first step is the baseline's best within 10 %, below the prior curve's start
    (THR_MDL_FAC 0 stated, the flights' is 0.4; the prior's scale is calibrated to the mean command)."""
    from px4mix.models.dataset import build_dataset, split_indices
    from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
    from px4mix.models.train import fit_model
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    logs = [synthetic_flight(veh, duration_s=15, seed=s, thr_mdl_fac=0.4, height_range_m=(0.5, 3),
                             effects=SyntheticEffects(battery_sag=True, noise_std=0.002)).log for s in range(3)]
    ds = build_dataset(logs, veh.with_params(THR_MDL_FAC=0.0))
    split, _ = split_indices(ds, "flight", seed=0)
    # no thrust-curve fit: the prior curve is the vehicle's (THR_MDL_FAC 0, far from the true 0.4)
    b = fit_model(ds, split, default_spec("baseline"), veh.with_params(THR_MDL_FAC=0.0), default_train_config("baseline"),
                  None, progress=False)
    spec, cfg = default_spec("nn", battery=True), default_train_config("nn", epochs=1)
    prior = fit_model(ds, split, spec, veh.with_params(THR_MDL_FAC=0.0), cfg, None, progress=False)
    warm = fit_model(ds, split, spec, veh.with_params(THR_MDL_FAC=0.0), cfg, None, progress=False, start_from=b)
    best_b = b.history[-1]["best_val"][b.best_member]
    assert warm.history[0]["val"][0] == pytest.approx(best_b, rel=0.1)
    assert warm.history[0]["val"][0] < 0.9 * prior.history[0]["val"][0]


def _ground_effect_flight(k: int):
    """px4mix's simulator: low hovers (CoM 0.15-0.3 m) at a different place, heading and height on every flight,
    with climbs out of ground effect in between; ground effect on. Absolute position and yaw say which flight a
    sample is from, not how much ground effect it has."""
    import px4mix.sim as sim
    from px4mix.sim.scenario import ground_effect_hops, scenario_from_dict

    sc = scenario_from_dict(ground_effect_hops(k))
    return sim.simulate(sc).flightlog, sc.vehicle


@pytest.mark.slow
def test_state_only_default_beats_the_papers_x2_on_a_held_out_ground_effect_flight():
    """Held-out flight of px4mix's simulator with ground effect: the network on the default state-only inputs is
    well below the baseline and below the same network on the paper's x2 (+ battery), which also sees absolute
    position, yaw and accelerations."""
    from dataclasses import replace

    from px4mix.models.dataset import DatasetConfig, build_dataset, split_indices
    from px4mix.models.pipeline import FitConfig, fit_models
    from px4mix.models.thrust_curve import fit_thrust_curve

    flights = [_ground_effect_flight(k) for k in range(4)]
    veh = flights[0][1]
    ds = build_dataset([f for f, _ in flights], veh, DatasetConfig(wrench_source="kinematic"))
    ds = ds.subset(np.arange(0, len(ds), 3))  # every 3rd row of the 250 Hz log: the test's time, same result
    split, meta = split_indices(ds, "flight", seed=0)
    assert meta["unit"] == "flight"
    curve = fit_thrust_curve(ds.subset(split["train"]), veh, seed=0, n_boot=0)
    cfg = FitConfig(models=("baseline", "nn"), progress=False)
    res, _, _ = fit_models(ds, split, meta, cfg, veh, curve)
    assert res["nn"]["features"] == list(FEATURE_SETS["x1"] + ("battery_v",))
    paper, _, _ = fit_models(ds, split, meta, replace(cfg, models=("nn",), features=FEATURE_SETS["x2"] + ("battery_v",)),
                             veh, curve)
    base, nn, nn_x2 = res["baseline"]["mse"]["test"], res["nn"]["mse"]["test"], paper["nn"]["mse"]["test"]
    assert nn < 0.5 * base
    assert nn < 0.8 * nn_x2
