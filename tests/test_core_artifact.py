import json

import numpy as np
import pytest

from px4mix.errors import LogFormatError
from px4mix.models.artifact import MixerArtifact, forward, load_artifact, quadratic_features, save_artifact


def _meta(kind, n=4, features=(), feature_map="none"):
    nx = len(features)
    return {
        "kind": kind, "n_motors": n, "features": list(features), "feature_map": feature_map,
        "normalisation": {"wrench_mean": [10.0, 0, 0, 0], "wrench_std": [2.0, 0.1, 0.1, 0.05],
                          "feature_mean": [0.0] * nx, "feature_std": [1.0] * nx},
        "output": {"range": [0.0, 1.0], "scale": 1.0, "offset": 0.0},
    }


def test_baseline_forward_matches_formula_and_roundtrips(tmp_path):
    rng = np.random.default_rng(0)
    w = {"A": rng.normal(size=(4, 4)) * 0.05, "k0": np.full(4, -0.1), "k1": np.full(4, 0.36)}
    art = MixerArtifact(_meta("baseline"), w)
    u = np.array([[10.0, 0.0, 0.0, 0.0], [12.0, 0.1, -0.1, 0.02]])
    out = forward(art, u)
    u_n = (u - [10.0, 0, 0, 0]) / [2.0, 0.1, 0.1, 0.05]
    assert np.allclose(out, -0.1 + np.sqrt(np.maximum(0.36 + u_n @ w["A"].T, 0)))
    assert out[0] == pytest.approx([0.5] * 4)
    save_artifact(tmp_path / "m", art)
    back = load_artifact(tmp_path / "m")
    assert np.array_equal(forward(back, u), out)


def test_nn_forward_is_a_shared_per_motor_net():
    rng = np.random.default_rng(1)
    nx, H = 3, 5
    w = {"A": rng.normal(size=(4, 4)), "b": rng.normal(size=4), "W1": rng.normal(size=(H, 1 + nx)),
         "b1": rng.normal(size=H), "W2": rng.normal(size=(1, H)), "b2": rng.normal(size=1)}
    art = MixerArtifact(_meta("nn", features=("a", "b", "c")), w)
    u, x = rng.normal(size=(6, 4)), rng.normal(size=(6, nx))
    out = forward(art, u, x)
    u_n = (u - [10.0, 0, 0, 0]) / [2.0, 0.1, 0.1, 0.05]
    o = u_n @ w["A"].T + w["b"]
    for i in range(4):
        z = np.column_stack([o[:, i], x])
        h = np.maximum(z @ w["W1"].T + w["b1"], 0)
        assert np.allclose(out[:, i], (h @ w["W2"].T + w["b2"])[:, 0])


def test_quadratic_features_count_and_values():
    x = np.array([[1.0, 2.0, 3.0]])
    phi = quadratic_features(x)
    assert phi.shape == (1, 3 + 6)
    assert phi[0].tolist() == [1, 2, 3, 1, 2, 3, 4, 6, 9]


def test_load_rejects_tampered_and_malformed_artifacts(tmp_path):
    w = {"A": np.zeros((4, 4)), "k0": np.zeros(4), "k1": np.ones(4)}
    d = save_artifact(tmp_path / "m", MixerArtifact(_meta("baseline"), w))
    meta = json.loads((d / "model.json").read_text())
    meta["weights_sha256"] = "0" * 64
    (d / "model.json").write_text(json.dumps(meta))
    with pytest.raises(LogFormatError, match="does not match the hash"):
        load_artifact(d)
    with pytest.raises(LogFormatError, match="weight 'A' has shape"):
        save_artifact(tmp_path / "bad", MixerArtifact(_meta("baseline"), {**w, "A": np.zeros((4, 3))}))
    assert not (tmp_path / "bad").exists()
    newer = _meta("baseline") | {"format": "px4mix-mixer", "format_version": 99}
    with pytest.raises(LogFormatError, match="newer than this px4mix"):
        save_artifact(tmp_path / "new", MixerArtifact(newer, w))
