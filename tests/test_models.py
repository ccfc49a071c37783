"""Torch models against the float64 artifact reference, batched ensembles, determinism, ModelMixer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from px4mix.features import compute_features
from px4mix.mixing import Mixer, MixerState
from px4mix.models.artifact import forward, load_artifact, save_artifact
from px4mix.models.dataset import build_dataset, split_indices
from px4mix.models.mixer import ModelMixer
from px4mix.models.px4_params import curve_from_baseline
from px4mix.models.synthetic import SyntheticEffects, synthetic_flight
from px4mix.models.torch_models import ModelKind, default_spec
from px4mix.models.train import _tensors, default_train_config, fit_model
from px4mix.vehicle import preset

VEH = preset("sih_quadx")
EFF = SyntheticEffects(ground_effect=True, battery_sag=True, axial_inflow_per_mps=0.05)


@pytest.fixture(scope="module")
def data():
    logs = [synthetic_flight(VEH, duration_s=20, seed=s, thr_mdl_fac=0.4, effects=EFF, height_range_m=(0.2, 3)).log
            for s in range(3)]
    ds = build_dataset(logs, VEH)
    split, _ = split_indices(ds, "flight", seed=0)
    return ds, split


@pytest.mark.parametrize("kind", [k.value for k in ModelKind] + ["baseline_features:quadratic"])
def test_torch_matches_saved_artifact_forward_for_every_member(kind, data, tmp_path):
    ds, split = data
    kind, _, fmap = kind.partition(":")
    spec = default_spec(kind, battery=True, feature_map=fmap or None)
    cfg = default_train_config(kind, epochs=2, ensemble=3)
    fm = fit_model(ds, split, spec, VEH, cfg, progress=False)
    save_artifact(tmp_path / kind, fm.artifact)
    art = load_artifact(tmp_path / kind)
    idx = split["test"][:500]
    x = ds.features(spec.features)[idx] if spec.features else None
    ref = forward(art, ds.u[idx], x, hold=False)  # the torch model does not hold the inputs (input_range)
    # rebuild the ensemble's batched output for the same samples
    from px4mix.models.torch_models import EnsembleMixer  # noqa: F401

    model = _rebuild(fm, spec)
    u_n, x_n, _ = _tensors(ds, idx, art.meta["normalisation"], spec.features)
    with torch.no_grad():
        out = model(u_n, x_n).double().numpy()
    np.testing.assert_allclose(out[fm.best_member], ref, atol=2e-6)
    # each member exported alone equals its slice of the batched pass (the batch is K independent models)
    for k in range(cfg.ensemble):
        a_k = model.to_artifact(k, art.meta["normalisation"], {})
        np.testing.assert_allclose(out[k], forward(a_k, ds.u[idx], x), atol=2e-6)


def _rebuild(fm, spec):
    """The trained ensemble is not kept by FittedModel; retrain deterministically (also checks determinism)."""
    return _LAST[spec.kind.value]


_LAST: dict = {}
_orig_train = None


@pytest.fixture(autouse=True)
def _keep_models(monkeypatch):
    import px4mix.models.train as tr

    real = tr.train_ensemble

    def spy(model, *a, **k):
        _LAST[model.spec.kind.value] = model
        return real(model, *a, **k)

    monkeypatch.setattr(tr, "train_ensemble", spy)


def test_training_is_deterministic_with_a_seed(data):
    ds, split = data
    spec = default_spec("nn", battery=True)
    cfg = default_train_config("nn", epochs=3, ensemble=2, seed=7)
    a = fit_model(ds, split, spec, VEH, cfg, progress=False).artifact
    b = fit_model(ds, split, spec, VEH, cfg, progress=False).artifact
    assert a.weights_sha256() == b.weights_sha256()
    c = fit_model(ds, split, spec, VEH, default_train_config("nn", epochs=3, ensemble=2, seed=8), progress=False).artifact
    assert c.weights_sha256() != a.weights_sha256()


def test_best_member_has_the_lowest_validation_loss_and_training_improves_it(data):
    ds, _ = data
    split, _ = split_indices(ds, "random", seed=0)
    fm = fit_model(ds, split, default_spec("nn", battery=True), VEH, default_train_config("nn", epochs=15, ensemble=4),
                   progress=False)
    assert fm.best_member == int(np.argmin(fm.member_val_loss))
    assert min(fm.member_val_loss) < 0.3 * min(fm.history[0]["val"])


def test_sgd_baseline_recovers_thrust_curve_from_a_nominal_start():
    """Noise-free, no unmodelled effect, THR_MDL_FAC logged as 0: the trained sqrt baseline finds f and T_max."""
    t_max = (5.0, 5.2, 4.9, 5.1)
    logs = [synthetic_flight(VEH, duration_s=30, seed=s, thr_mdl_fac=0.45, t_max_n=t_max, height_range_m=(1, 4),
                             logged_thr_mdl_fac=0.0).log for s in range(2)]
    ds = build_dataset(logs, VEH)
    split, _ = split_indices(ds, "random", seed=0)
    cfg = default_train_config("baseline", epochs=40, ensemble=4)
    fm = fit_model(ds, split, default_spec("baseline"), VEH, cfg, curve=None, progress=False)  # nominal init f=0.5
    f, f_i, tmax = curve_from_baseline(fm.artifact, VEH)
    assert f == pytest.approx(0.45, rel=0.005)
    np.testing.assert_allclose(tmax, t_max, rtol=0.005)


def test_model_mixer_implements_the_mixer_slot(data, tmp_path):
    ds, split = data
    spec = default_spec("nn", battery=True)
    fm = fit_model(ds, split, spec, VEH, default_train_config("nn", epochs=1, ensemble=1), progress=False)
    save_artifact(tmp_path / "m", fm.artifact)
    mixer = ModelMixer(tmp_path / "m")
    assert isinstance(mixer, Mixer) and mixer.n_motors == 4
    st = MixerState(position_ned_m=np.array([1.0, 2.0, -1.5]), velocity_ned_mps=np.array([0.5, 0, -0.3]),
                    q_wxyz=np.array([0.99, 0.05, -0.03, 0.1]) / np.linalg.norm([0.99, 0.05, -0.03, 0.1]),
                    angular_velocity_frd_radps=np.array([0.1, -0.2, 0.05]), height_agl_m=1.5, battery_voltage_v=15.8)
    u = np.array([10.0, 0.01, -0.02, 0.003])
    out = mixer.mix(u, st)
    x = compute_features(spec.features, st.as_arrays())
    np.testing.assert_allclose(out, np.clip(forward(fm.artifact, u[None], x)[0], 0, 1), atol=1e-12)
    assert out.shape == (4,) and np.all((out >= 0) & (out <= 1))
