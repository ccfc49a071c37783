"""ONNX export of the whole mixer, checked with onnxruntime against the float64 reference."""

from __future__ import annotations

import numpy as np
import onnx
import pytest

from px4mix.errors import ExportError
from px4mix.export.examples import baseline_artifact, paper_nn_artifact, sample_inputs
from px4mix.export.onnx_export import MAX_REL_ERR, build_onnx, compare, export_onnx, run_onnx
from px4mix.models.artifact import MixerArtifact, forward


def test_nn_matches_reference_on_heldout(tmp_path):
    art = paper_nn_artifact()
    u, x = sample_inputs(20000, 42)  # not the data the output layer was fitted on
    info = export_onnx(art, tmp_path / "m.onnx", check_inputs=(u, x))
    assert info["check"]["max_rel_err"] <= MAX_REL_ERR
    got = run_onnx((tmp_path / "m.onnx").read_bytes(), u[:5], x[:5])
    assert got.shape == (5, 4)
    np.testing.assert_allclose(got, forward(art, u[:5], x[:5], clip=True), rtol=1e-5, atol=1e-6)
    m = onnx.load(tmp_path / "m.onnx")
    assert {p.key: p.value for p in m.metadata_props}["model_weights_sha256"] == art.weights_sha256()
    assert [i.name for i in m.graph.input] == ["u", "x"]


def test_baseline_and_feature_baseline(tmp_path):
    art = baseline_artifact()
    u, _ = sample_inputs(5000, 3, ())
    assert compare(art, build_onnx(art).SerializeToString(), u, None)["max_rel_err"] <= MAX_REL_ERR
    rng = np.random.default_rng(0)
    feats = ["z_m", "v_axial_mps", "v_trans_mps"]
    meta = dict(art.meta, kind="baseline_subset", feature_map="quadratic", features=feats,
                normalisation=dict(art.meta["normalisation"], feature_mean=[2.0, 0.0, 1.0], feature_std=[1.0, 0.5, 1.0]))
    fb = MixerArtifact(meta, dict(art.weights, Wf=rng.normal(0, 0.01, (4, 9))))
    _, x = sample_inputs(5000, 3, feats)
    r = compare(fb, build_onnx(fb).SerializeToString(), u, x)
    assert r["max_rel_err"] <= MAX_REL_ERR and r["n"] == 5000


def test_wrong_graph_would_be_caught():
    art = paper_nn_artifact()
    other = MixerArtifact(art.meta, dict(art.weights, b2=art.weights["b2"] + 0.01))
    u, x = sample_inputs(2000, 1)
    assert compare(art, build_onnx(other).SerializeToString(), u, x)["max_rel_err"] > 1e-3


def test_unsupported_activation():
    art = paper_nn_artifact()
    with pytest.raises(ExportError, match="activation"):
        build_onnx(MixerArtifact(dict(art.meta, activation="tanh"), art.weights))
