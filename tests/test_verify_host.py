"""Host verification: bit-exact C vs the integer reference (portable and DSP-emulated), sanitizers, accuracy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from px4mix.errors import LogFormatError
from px4mix.export import export_model, load_export
from px4mix.export.build import KernelLib, shared_library
from px4mix.export.examples import paper_nn_artifact, sample_inputs
from px4mix.export.intref import int_forward
from px4mix.export.verify import VerifyOptions, corner_vectors, verify, verify_accuracy, verify_host
from px4mix.models.artifact import save_artifact


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("vh")
    save_artifact(d / "m", paper_nn_artifact())
    return export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1), onnx=False).directory


def test_host_bit_exact_small(export_dir):
    r = verify_host(load_export(export_dir), VerifyOptions(n_vectors=20000, sanitizer_vectors=5000))
    assert r["bit_exact"] and r["sanitizers_clean"] and r["strict_compile"]
    assert r["n_motor_sweep"] == 6 * 65536
    assert all(v == 0 for m in r["mismatches"].values() for v in m.values())


@pytest.mark.slow
def test_million_vectors_real_check(export_dir):
    """The CLI default: >= 1,000,000 random vectors through the ctypes .so, bit-exact vs numpy int64."""
    r = verify_host(load_export(export_dir), VerifyOptions(n_vectors=1_000_000, sanitizer_vectors=20000))
    assert r["n_vectors"] == 1_000_000 and r["bit_exact"]


def test_corner_cases_cover_limits(export_dir):
    plan = load_export(export_dir).plan
    c = corner_vectors(plan)
    lo = np.array([s.q_lo for s in plan.inputs_u + plan.inputs_x])
    assert (c == 0).all(axis=1).any() and (c == lo).all(axis=1).any() and (c == -32768).all(axis=1).any()


def test_wrong_kernel_is_caught(export_dir, tmp_path):
    """A one-LSB change in one weight must make verification fail (the check can fail)."""
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(export_dir, bad)
    src = (bad / "px4mix_mixer.c").read_text()
    head, tail = src.split("px4mix_mixer_l2_w[1][10] = {", 1)
    first = tail.split(",", 1)
    num = int(first[0].strip().strip("{").strip())
    tail = first[0].replace(str(num), str(num + 1), 1) + "," + first[1]
    (bad / "px4mix_mixer.c").write_text(head + "px4mix_mixer_l2_w[1][10] = {" + tail)
    with pytest.raises(LogFormatError, match="hash mismatch"):
        load_export(bad)
    meta = json.loads((bad / "export.json").read_text())
    import hashlib
    meta["files"]["px4mix_mixer.c"] = hashlib.sha256((bad / "px4mix_mixer.c").read_bytes()).hexdigest()
    (bad / "export.json").write_text(json.dumps(meta))
    r = verify(bad, VerifyOptions(n_vectors=5000, sanitizer_vectors=1000, targets=()))
    assert not r["host"]["bit_exact"] and not r["ok"]
    assert r["host"]["mismatches"]["portable"]["random"] > 0


def test_ctypes_library_matches_reference_on_realistic_inputs(export_dir):
    exp = load_export(export_dir)
    lib = KernelLib(shared_library(exp), exp)
    from px4mix.export.intref import quantize_inputs

    u_q, x_q = quantize_inputs(exp.plan, *sample_inputs(3000, 5))
    assert np.array_equal(lib.mix(u_q, x_q), int_forward(exp.plan, u_q, x_q))


def test_accuracy_report_and_budget(export_dir):
    exp = load_export(export_dir)
    a = verify_accuracy(exp, 0.001)
    assert a["ok"] and 0 < a["max_err"] <= 0.0005 and a["rms_err"] <= a["max_err"] and a["budget"] == 0.001
    assert not verify_accuracy(exp, 1e-7)["ok"]  # an impossible budget fails


@pytest.mark.parametrize("features,hidden", [((), 7), (("z_m", "v_axial_mps", "v_trans_mps"), 9)])
def test_odd_shapes_bit_exact_both_paths(tmp_path, features, hidden):
    """No features / an odd feature count (SMLABB tail) / odd hidden width (unpaired last unit)."""
    art = paper_nn_artifact(n_samples=4000, hidden=hidden, features=features)
    save_artifact(tmp_path / "m", art)
    exp = load_export(export_model(tmp_path / "m", tmp_path / "e", calibration=sample_inputs(4000, 1, features),
                                   onnx=False).directory)
    r = verify_host(exp, VerifyOptions(n_vectors=5000, sanitizer_vectors=2000))
    assert r["bit_exact"] and r["sanitizers_clean"], r
    from px4mix.export.target import toolchain_available, verify_target
    if toolchain_available()[0]:
        assert verify_target(exp, "cortex-m4", VerifyOptions(target_vectors=60))["bit_exact"]


def test_quadratic_feature_baseline_bit_exact(tmp_path):
    from px4mix.export.examples import feature_baseline

    art, u, x = feature_baseline("quadratic", ["z_m", "v_axial_mps", "v_trans_mps"])
    save_artifact(tmp_path / "m", art)
    exp = load_export(export_model(tmp_path / "m", tmp_path / "e", calibration=(u, x)).directory)
    r = verify_host(exp, VerifyOptions(n_vectors=20000, sanitizer_vectors=5000))
    assert r["bit_exact"] and r["sanitizers_clean"], r
    assert exp.meta["onnx"]["check"]["max_rel_err"] <= 1e-5


def test_odd_motor_count_bit_exact(tmp_path):
    """A tricopter-sized net (3 motors): the DSP path's last unpaired motor goes through the single-motor code."""
    from px4mix.models.artifact import MixerArtifact

    art = paper_nn_artifact(n_samples=3000)
    rng = np.random.default_rng(3)
    tri = MixerArtifact(dict(art.meta, n_motors=3), dict(art.weights, A=rng.normal(0, 0.5, (3, 4)),
                                                         b=rng.normal(0, 0.1, 3)))
    save_artifact(tmp_path / "m", tri)
    exp = load_export(export_model(tmp_path / "m", tmp_path / "e", calibration=sample_inputs(3000, 1),
                                   onnx=False).directory)
    assert verify_host(exp, VerifyOptions(n_vectors=5000, sanitizer_vectors=2000))["bit_exact"]
    from px4mix.export.target import toolchain_available, verify_target
    if toolchain_available()[0]:
        assert verify_target(exp, "cortex-m4", VerifyOptions(target_vectors=60))["bit_exact"]
