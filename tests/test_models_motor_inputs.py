"""The nn's per-motor inputs (issue 12): geometry, the torch model against the float64 artifact reference, the
format-2 artifact (and format 1 unchanged without them), and that they let the shared MLP make a per-motor,
rate-dependent correction the paper's shared inputs cannot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from px4mix.errors import ConfigError, LogFormatError
from px4mix.features import motor_input_coefficients
from px4mix.models.artifact import MixerArtifact, forward, load_artifact, save_artifact, validate
from px4mix.models.dataset import build_dataset, split_indices
from px4mix.models.metrics import evaluate
from px4mix.models.synthetic import synthetic_flight
from px4mix.models.torch_models import ModelSpec, default_spec
from px4mix.models.train import _tensors, default_train_config, fit_model
from px4mix.vehicle import preset

VEH = preset("sih_quadx")
PM = ("rotor_v_axial_mps", "rotor_yaw_rate_radps")


def test_coefficients_are_the_rotor_hub_velocity():
    """C . x equals (v_body + omega x r_i) . a_i computed directly, for random states on the quad-X geometry."""
    feats = ("z_m", "v_axial_mps", "v_trans_mps", "p_radps", "q_radps", "r_radps")
    r, a, km = VEH.rotor_positions_frd_m, VEH.rotor_axes_frd, VEH.km_m
    C = motor_input_coefficients(PM, feats, r, a, km)
    rng = np.random.default_rng(0)
    v_body = rng.normal(0, 2, (50, 3))
    w = rng.normal(0, 1.5, (50, 3))
    x = np.column_stack([np.ones(50), -v_body[:, 2], np.hypot(v_body[:, 0], v_body[:, 1]), w])
    d = np.einsum("bj,imj->bim", x, C)
    hub = v_body[:, None, :] + np.cross(w[:, None, :], r[None, :, :])
    np.testing.assert_allclose(d[:, :, 0], np.einsum("bik,ik->bi", hub, a), atol=1e-12)
    np.testing.assert_allclose(d[:, :, 1], w[:, 2:3] * np.sign(km)[None, :], atol=1e-12)
    assert len(set(np.sign(km))) == 2  # both spin directions present: the yaw input differs between motors


def test_bad_specs_fail_with_a_reason():
    with pytest.raises(ConfigError, match="needs the features"):
        motor_input_coefficients(PM, ("z_m", "battery_v"), VEH.rotor_positions_frd_m, VEH.rotor_axes_frd, VEH.km_m)
    with pytest.raises(ConfigError, match="unknown per-motor inputs"):
        motor_input_coefficients(("rotor_nope",), (), VEH.rotor_positions_frd_m, VEH.rotor_axes_frd, VEH.km_m)
    with pytest.raises(ConfigError, match="for the nn"):
        ModelSpec("baseline_features", ("z_m",), "linear", motor_inputs=PM)


@pytest.fixture(scope="module")
def data():
    logs = [synthetic_flight(VEH, duration_s=20, seed=s, thr_mdl_fac=0.4, height_range_m=(0.5, 3)).log
            for s in range(4)]
    ds = build_dataset(logs, VEH)
    split, _ = split_indices(ds, "flight", seed=0)
    return ds, split


def test_torch_matches_the_saved_format2_artifact_for_every_member(data, tmp_path, monkeypatch):
    import torch

    import px4mix.models.train as tr

    kept = {}
    real = tr.train_ensemble
    monkeypatch.setattr(tr, "train_ensemble", lambda model, *a, **k: (kept.setdefault("m", model), real(model, *a, **k))[1])
    ds, split = data
    spec = default_spec("nn", battery=True, motor_inputs=PM)
    fm = fit_model(ds, split, spec, VEH, default_train_config("nn", epochs=2, ensemble=3), progress=False)
    save_artifact(tmp_path / "m", fm.artifact)
    art = load_artifact(tmp_path / "m")
    assert art.meta["format_version"] == 2 and art.motor_inputs == list(PM) and art.weights["Cm"].shape == (4, 2, 7)
    assert art.weights["W1"].shape == (10, 1 + 7 + 2)
    idx = split["test"][:2000]
    u, x = ds.u[idx], ds.features(art.features)[idx]
    u_n, x_n, _ = _tensors(ds, idx, art.meta["normalisation"], spec.features)
    model = kept["m"]
    with torch.no_grad():
        out = model(u_n, x_n).double().numpy()
    np.testing.assert_allclose(out[fm.best_member], forward(art, u, x, hold=False), atol=2e-6)  # torch: inputs not held
    for k in range(3):  # each member alone equals its slice of the batched pass
        a_k = model.to_artifact(k, art.meta["normalisation"], {})
        np.testing.assert_allclose(out[k], forward(a_k, u, x), atol=2e-6)
    # the per-motor columns are trained, not left at their zero start
    assert np.abs(art.weights["W1"][:, 8:]).max() > 1e-3


def test_format1_unchanged_and_format_checks(data, tmp_path):
    ds, split = data
    fm = fit_model(ds, split, default_spec("nn", battery=True, motor_inputs=()), VEH,
                   default_train_config("nn", epochs=1, ensemble=1), progress=False)
    save_artifact(tmp_path / "v1", fm.artifact)
    assert load_artifact(tmp_path / "v1").meta["format_version"] == 1 and "Cm" not in fm.artifact.weights
    fm2 = fit_model(ds, split, default_spec("nn", battery=True, motor_inputs=PM), VEH,
                    default_train_config("nn", epochs=1, ensemble=1), progress=False)
    bad = MixerArtifact(dict(fm2.artifact.meta, format="px4mix-mixer", format_version=1), dict(fm2.artifact.weights))
    with pytest.raises(LogFormatError, match="need format_version 2"):
        validate(bad)
    bad = MixerArtifact(dict(fm2.artifact.meta, format="px4mix-mixer"), dict(fm2.artifact.weights, Cm=np.zeros((4, 1, 7))))
    with pytest.raises(LogFormatError, match="'Cm' has shape"):
        validate(bad)


def test_per_motor_inputs_make_a_per_motor_rate_correction_the_shared_inputs_cannot(data):
    """Commands with a rotor-drag-like term that differs per motor (the hub's axial speed from the body rates, and
    the yaw rate through each rotor's spin): held-out flights, the nn with per-motor inputs vs the paper's shared
    inputs. The shared network gives every motor the same state correction, so it cannot remove the term."""
    ds, split = data
    x = ds.features(("v_axial_mps", "p_radps", "q_radps", "r_radps"))
    C = motor_input_coefficients(PM, ("v_axial_mps", "p_radps", "q_radps", "r_radps"), VEH.rotor_positions_frd_m,
                                 VEH.rotor_axes_frd, VEH.km_m)
    d = np.einsum("bj,imj->bim", x, C)
    rate_part = d[:, :, 0] - x[:, :1]  # q x_i - p y_i: the per-motor part of the hub speed
    term = rate_part / rate_part.std() + d[:, :, 1] / d[:, :, 1].std()
    ds2 = dataclasses.replace(ds, y=ds.y + 0.02 * term)
    cfg = default_train_config("nn", epochs=12, ensemble=2, patience=None)
    base = fit_model(ds2, split, default_spec("baseline"), VEH, default_train_config("baseline", epochs=8, ensemble=2),
                     progress=False)
    mse = {}
    for label, mi in (("shared", ()), ("per_motor", PM)):
        fm = fit_model(ds2, split, default_spec("nn", battery=True, motor_inputs=mi), VEH, cfg, progress=False,
                       start_from=base)
        mse[label] = evaluate(fm.artifact, ds2, split)["mse"]["test"]
    term_mse = float(np.mean((0.02 * term[split["test"]]) ** 2))
    assert mse["per_motor"] < 0.4 * mse["shared"], (mse, term_mse)
    assert mse["shared"] > 0.3 * term_mse, (mse, term_mse)  # the shared inputs leave most of the per-motor term in the error


def test_auto_mode_lets_the_validation_flights_choose(data, tmp_path):
    """Default nn spec: half the members have the per-motor inputs. With a spin-signed yaw-rate term in the
    commands the chosen member is one of them (format 2 artifact); without it, a shared-input member wins on
    these flights and the artifact is format 1 with no per-motor columns left over."""
    ds, split = data
    spec = default_spec("nn", battery=True)
    assert spec.motor_inputs == PM and spec.motor_inputs_auto
    r = ds.features(("r_radps",))[:, 0]
    withterm = dataclasses.replace(ds, y=ds.y + 0.02 * np.sign(VEH.km_m)[None, :] * (r / r.std())[:, None])
    base = fit_model(ds, split, default_spec("baseline"), VEH, default_train_config("baseline", epochs=6), progress=False)
    cfg = default_train_config("nn", epochs=8, ensemble=4, patience=None)
    for d, want in ((withterm, True), (ds, False)):
        fm = fit_model(d, split, spec, VEH, cfg, progress=False, start_from=base)
        save_artifact(tmp_path / str(want), fm.artifact)
        art = load_artifact(tmp_path / str(want))
        auto = art.meta["motor_inputs_auto"]
        assert auto["members_with"] == [1, 3] and auto["chosen"] is want, (auto, fm.member_val_loss)
        assert (fm.best_member % 2 == 1) is want
        assert art.meta["format_version"] == (2 if want else 1)
        assert art.weights["W1"].shape[1] == 1 + 7 + (2 if want else 0)
        assert art.motor_inputs == (list(PM) if want else [])


def test_auto_choice_needs_a_clear_validation_gain():
    """A per-motor member is taken only when its validation loss beats the best shared member's by
    MOTOR_INPUTS_MIN_GAIN; otherwise the simpler shared network is kept (ties and noise go to it)."""
    from px4mix.models.torch_models import EnsembleMixer
    from px4mix.models.train import MOTOR_INPUTS_MIN_GAIN, pick_member

    spec = default_spec("nn", battery=True)
    nx = len(spec.features)
    m = EnsembleMixer(spec, 4, np.ones((4, 4)), {}, motor_E=np.zeros((4, 2, nx)), motor_f=np.zeros((4, 2)))
    assert [m.member_has_motor_inputs(k) for k in range(4)] == [False, True, False, True]
    g = MOTOR_INPUTS_MIN_GAIN
    assert pick_member([1.0, 1.0 - 0.5 * g, 1.2, 1.3], m) == 0
    assert pick_member([1.2, 1.3, 1.0, 1.0 - 2 * g], m) == 3
    assert pick_member([1.0, np.nan, 0.9, 1.1], m) == 2
    on = EnsembleMixer(dataclasses.replace(spec, motor_inputs_auto=False), 4, np.ones((4, 4)), {},
                       motor_E=np.zeros((4, 2, nx)), motor_f=np.zeros((4, 2)))
    assert pick_member([1.0, 1.0 - 0.5 * g, 1.2, 1.3], on) == 1  # all members have them: plain argmin
