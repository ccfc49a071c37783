"""Session-3 fitting changes: the capped mini-batch and validation subsample of training, phi's standard deviation
without forming phi, and the RotorPy aerodynamic wrench the fit validation subtracts (checked against RotorPy)."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.models.artifact import feature_map
from px4mix.models.torch_models import default_spec
from px4mix.models.train import TrainConfig, default_train_config, phi_std, train_ensemble


@pytest.mark.parametrize("kind", ["linear", "quadratic"])
def test_phi_std_matches_formed_phi(kind):
    rng = np.random.default_rng(3)
    x = rng.standard_normal((20_000, 6)) * [1, 3, 0.2, 1, 5, 1] + [0, 2, -1, 4, 0, 0.5]
    x[:, 3] = x[:, 0] * 0.9 + 0.1 * x[:, 3]  # correlated columns: the Gram-matrix form must still be exact
    want = feature_map(x, kind).std(axis=0)
    got = phi_std(x, kind)
    assert got.shape == want.shape == ((6,) if kind == "linear" else (6 + 21,))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_nn_defaults_cap_batch_and_validation():
    cfg = default_train_config("nn")
    assert cfg.max_batch_size == 512 and cfg.max_val_samples == 100_000
    assert default_train_config("baseline").max_batch_size is None  # SGD baselines keep data-sized batches


def _mixer_and_data(n_train, n_val, seed=0):
    import torch

    from px4mix.models.torch_models import EnsembleMixer
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    spec = default_spec("nn", features=("z_m", "battery_v"))
    P = veh.allocation_matrix()
    rng = np.random.default_rng(seed)
    init = {"m": np.full((2, 4), 0.1), "g": np.ones((2, 4)), "b": np.zeros((2, 4))}
    model = EnsembleMixer(spec, 2, P, init, 0.4, 0.1, seed=seed)

    def data(n):
        u = torch.as_tensor(rng.standard_normal((n, 4)), dtype=torch.float32)
        x = torch.as_tensor(rng.standard_normal((n, 2)), dtype=torch.float32)
        y = 0.4 + 0.05 * torch.tanh(u @ torch.as_tensor(P.T, dtype=torch.float32)) + 0.01 * x[:, :1]
        return u, x, y

    return model, data(n_train), data(n_val)


def test_capped_batch_runs_max_steps_of_capped_batches():
    model, train, val = _mixer_and_data(40_000, 9_000)
    cfg = TrainConfig(optimiser="adam", epochs=2, lr=1e-2, ensemble=2, max_steps_per_epoch=20, max_batch_size=64,
                      max_val_samples=2_000)
    hist = train_ensemble(model, train, val, cfg, y_scale=0.05, progress=False)
    ep = [h for h in hist if "steps" in h]
    assert [h["steps"] for h in ep] == [20, 20]  # 20 steps of 64, not the 40000 / 20 = 2000-sample batches
    assert all(h["batch"] == 64 for h in ep)
    assert all(h["n_val"] == 1_800 for h in ep)  # every 5th of 9000 rows (ceil(9000 / 2000) = 5)
    assert hist[-1]["best_val"][0] < hist[0]["val"][0]  # it trained


def test_uncapped_batch_covers_the_data_once_per_epoch():
    model, train, val = _mixer_and_data(4_000, 500)
    cfg = TrainConfig(optimiser="adam", epochs=1, lr=1e-2, ensemble=2, max_steps_per_epoch=10, batch_size=16)
    ep = [h for h in train_ensemble(model, train, val, cfg, y_scale=0.05, progress=False) if "steps" in h]
    assert ep[0]["batch"] == 400 and ep[0]["steps"] == 10 and ep[0]["n_val"] == 500


def test_rotorpy_aero_wrench_matches_rotorpy():
    """tools/validate_fit_rotorpy_effects.rotorpy_aero_frd against RotorPy's own compute_body_wrench (aero on
    minus aero off: rotor drag, frame drag, translational lift), random airspeeds, rates and rotor speeds, in RotorPy's FLU frame and converted to FRD."""
    pytest.importorskip("rotorpy")
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params

    from tools.rotorpy_gen.vehicle import flu_to_frd
    from tools.validate_fit_rotorpy_effects import rotorpy_aero_frd

    k_d, k_z, c_d, k_h = 1.1e-4, 0.6e-4, 0.03, 3e-3
    qp = dict(quad_params, k_d=k_d, k_z=k_z, c_Dx=c_d, c_Dy=c_d, c_Dz=c_d, k_h=k_h, k_flap=0.0)
    on = Multirotor(qp, aero=True)
    off = Multirotor(dict(qp, k_d=0.0, k_z=0.0, c_Dx=0.0, c_Dy=0.0, c_Dz=0.0, k_h=0.0), aero=False)
    rng = np.random.default_rng(1)
    m = 25
    v = rng.normal(0, 4, (m, 3))
    w = rng.normal(0, 2, (m, 3))
    speeds = rng.uniform(300, 1000, (m, 4))
    want_F, want_M = [], []
    for k in range(m):
        F1, M1 = on.compute_body_wrench(w[k], speeds[k], v[k])
        F0, M0 = off.compute_body_wrench(w[k], speeds[k], v[k])
        want_F.append(F1 - F0)
        want_M.append(M1 - M0)
    want_F, want_M = np.array(want_F), np.array(want_M)
    pos_flu = np.asarray(on.rotor_geometry, dtype=float)
    F, M = rotorpy_aero_frd(v, w, speeds, pos_flu, k_d, k_z, c_d, k_h, frame="flu")
    np.testing.assert_allclose(F, want_F, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(M, want_M, rtol=1e-10, atol=1e-12)
    assert np.abs(want_F).max() > 0.05 and np.abs(want_M).max() > 1e-3  # the terms are not negligible here
    # the same in FRD (how the validation uses it on logged, PX4-frame states)
    Ff, Mf = rotorpy_aero_frd(flu_to_frd(v), flu_to_frd(w), speeds, flu_to_frd(pos_flu), k_d, k_z, c_d, k_h)
    np.testing.assert_allclose(Ff, flu_to_frd(want_F), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Mf, flu_to_frd(want_M), rtol=1e-10, atol=1e-12)


def test_thrust_factor_oracle_ground_and_battery():
    """The oracle's true thrust factor: Cheeseman-Bennett at the rotor plane (CoM height + 0.1 m gear, R 0.1 m)
    for a ground-effect flight, logged voltage / 16.2 V (4 cells x 4.05 V) for a battery flight, 1 otherwise."""
    from tools.validate_fit_rotorpy_effects import thrust_factor

    class DS:
        feature_names = ("z_m", "battery_v")
        x = np.array([[0.1, 16.2], [0.3, 16.0], [0.1, 14.58], [2.0, 15.0], [0.1, 15.0]])
        flight = np.array([0, 0, 1, 1, 2])

        def __len__(self):
            return 5

    truths = [{"config": {"vehicle": {}}, "effects": [{"name": "ground_effect", "params": {"z_min_over_r": 0.5}}]},
              {"config": {"vehicle": {}}, "effects": [{"name": "battery_sag", "params": {}}]},
              {"config": {"vehicle": {}}, "effects": []}]
    k = thrust_factor(DS(), truths)
    # rotor plane 0.2 m: 1 / (1 - (0.1 / 0.8)^2) = 1.015873; 0.4 m: 1 / (1 - (1/16)^2) = 1.003922
    np.testing.assert_allclose(k, [1.0158730, 1.0039216, 0.9, 15.0 / 16.2, 1.0], rtol=1e-6)
