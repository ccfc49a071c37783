"""The nn's inputs held to its training range (artifact ``input_range``): float64 reference, ONNX and the
fixed-point C saturate the state features at the same place, so a flight far outside the range is predicted as
at the bound on every path; artifacts without the range behave as before."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from px4mix.errors import LogFormatError
from px4mix.export import export_model, load_export
from px4mix.export.examples import PER_MOTOR_FEATURES, paper_nn_artifact, per_motor_nn_artifact, sample_inputs
from px4mix.export.intref import fixed_point_forward
from px4mix.export.quantize import build_plan
from px4mix.export.verify import VerifyOptions, verify_accuracy, verify_host
from px4mix.models.artifact import (feature_bounds, forward, load_artifact, save_artifact, training_input_range)


def _held(art, x_train, margin=0.05, free=()):
    """A copy of ``art`` with the input range of the middle 60 % of x_train (narrower than the calibration data)."""
    a = copy.deepcopy(art)
    q = np.quantile(x_train, [0.2, 0.8], axis=0)
    a.meta["input_range"] = training_input_range(q[0], q[1], a.meta["normalisation"]["feature_std"], margin,
                                                 free=free)
    return a


@pytest.fixture(scope="module")
def arts():
    base = per_motor_nn_artifact()
    _, x = sample_inputs(4000, 5, PER_MOTOR_FEATURES)
    return base, _held(base, x)


def _far(art, n=400, seed=11, bounds=None):
    """Samples with every feature pushed 0.5 .. 50 spans beyond a random bound, and the bound they hold at."""
    u, x = sample_inputs(n, seed, PER_MOTOR_FEATURES)
    lo, hi = feature_bounds(art) if bounds is None else bounds
    rng = np.random.default_rng(seed)
    span = hi - lo
    far = np.where(rng.random(x.shape) < 0.5, lo - span * rng.uniform(0.5, 50, x.shape),
                   hi + span * rng.uniform(0.5, 50, x.shape))
    keep = rng.random(x.shape) < 0.3  # some features stay where they were (inside or not)
    x_far = np.where(keep, x, far)
    return u, x_far, np.clip(x_far, lo, hi)


def test_python_far_outside_is_predicted_as_at_the_bound(arts):
    base, held = arts
    u, x_far, x_bound = _far(held)
    got = forward(held, u, x_far)
    np.testing.assert_array_equal(got, forward(held, u, x_bound))
    # the per-motor inputs follow from the held shared inputs: the same as the range-less model fed the bound
    np.testing.assert_array_equal(got, forward(base, u, x_bound))
    # and the hold matters: unheld, the ReLU net extrapolates far from it
    assert np.abs(forward(held, u, x_far, hold=False) - got).max() > 0.1
    # inside the range nothing changes
    lo, hi = feature_bounds(held)
    u_in, x_in = sample_inputs(500, 3, PER_MOTOR_FEATURES)
    x_in = np.clip(x_in, lo, hi)
    np.testing.assert_array_equal(forward(held, u_in, x_in), forward(base, u_in, x_in))


def test_bounds_are_min_max_widened_by_the_margin(arts):
    _, held = arts
    r = held.meta["input_range"]
    lo, hi = feature_bounds(held)
    span = np.asarray(r["feature_max"]) - np.asarray(r["feature_min"])
    np.testing.assert_allclose(lo, np.asarray(r["feature_min"]) - 0.05 * span, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hi, np.asarray(r["feature_max"]) + 0.05 * span, rtol=0, atol=1e-12)


def test_artifact_without_range_loads_and_behaves_as_before(tmp_path, arts):
    base, _ = arts
    for name, art in (("fmt1", paper_nn_artifact(n_samples=4000)), ("fmt2", base)):
        save_artifact(tmp_path / name, copy.deepcopy(art))
        meta = json.loads((tmp_path / name / "model.json").read_text())
        assert "input_range" not in meta and meta["format_version"] == (2 if art.motor_inputs else 1)
        back = load_artifact(tmp_path / name)
        assert feature_bounds(back) is None
        feats = list(art.features)
        u, x = sample_inputs(300, 2, feats)
        x = x * 40.0  # far outside anything: still extrapolated exactly as before the hold existed
        np.testing.assert_array_equal(forward(back, u, x), forward(back, u, x, hold=False))
        np.testing.assert_array_equal(forward(back, u, x), forward(art, u, x))


def test_range_roundtrips_and_damage_is_refused(tmp_path, arts):
    _, held = arts
    save_artifact(tmp_path / "m", copy.deepcopy(held))
    back = load_artifact(tmp_path / "m")
    assert back.meta["format_version"] == 2  # no bump: the range is an optional key
    np.testing.assert_array_equal(np.array(feature_bounds(back)), np.array(feature_bounds(held)))
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    for damage in ({"feature_min": [0.0]}, {"margin": -1}, {"feature_max": ["x"] * len(held.features)},
                   {"feature_min": [1e9] * len(held.features)}, {"free": ["no_such_feature"]}):
        bad = json.loads(json.dumps(meta))
        bad["input_range"].update(damage)
        (tmp_path / "m" / "model.json").write_text(json.dumps(bad))
        with pytest.raises(LogFormatError, match="input_range"):
            load_artifact(tmp_path / "m")


def test_onnx_holds_the_features(arts):
    pytest.importorskip("onnxruntime")
    from px4mix.export.onnx_export import build_onnx, run_onnx

    _, held = arts
    u, x_far, x_bound = _far(held)
    data = build_onnx(held).SerializeToString()
    got = run_onnx(data, u, x_far).astype(np.float64)
    ref = forward(held, u, x_far, clip=True)
    assert np.abs(got - ref).max() < 2e-5
    np.testing.assert_allclose(got, run_onnx(data, u, x_bound), atol=2e-6)
    assert np.abs(forward(held, u, x_far, clip=True, hold=False) - ref).max() > 0.1  # the check can fail


@pytest.fixture(scope="module")
def exported(arts, tmp_path_factory):
    _, held = arts
    d = tmp_path_factory.mktemp("held")
    save_artifact(d / "m", copy.deepcopy(held))
    cal = sample_inputs(6000, 1, PER_MOTOR_FEATURES)  # wider than the range: the range must win
    res = export_model(d / "m", d / "e", calibration=cal, onnx=True)
    return load_export(res.directory), cal


def test_c_saturates_the_features_at_the_artifacts_range(exported, arts):
    exp, cal = exported
    base, held = arts
    lo, hi = feature_bounds(held)
    assert [s.lo for s in exp.plan.inputs_x] == lo.tolist() and [s.hi for s in exp.plan.inputs_x] == hi.tolist()
    u, x_far, x_bound = _far(held)
    fp = fixed_point_forward(exp.plan, u, x_far)
    np.testing.assert_array_equal(fp, fixed_point_forward(exp.plan, u, x_bound))
    assert np.abs(fp - forward(held, u, x_far, clip=True)).max() < 1e-3  # verify's budget: 0.1 % of the range
    # the export of the range-less model saturates at calibration + 25 % instead: far from the held float model
    old = build_plan(base, *cal)
    assert np.abs(fixed_point_forward(old, u, x_far) - forward(held, u, x_far, clip=True)).max() > 0.05


def test_verify_proves_far_outside_points_bit_exact_and_at_the_bound(exported):
    exp, _ = exported
    host = verify_host(exp, VerifyOptions(n_vectors=20_000, sanitizer_vectors=2_000))
    assert host["bit_exact"] and host["sanitizers_clean"] and host["n_far_outside"] > 500
    for m in host["mismatches"].values():
        assert m["far_outside"] == 0 and m["far_outside_quantize"] == 0
    acc = verify_accuracy(exp)
    assert acc["ok"] and acc["far_outside"]["same_as_at_bound"] and acc["far_outside"]["float_held"]
    assert acc["far_outside"]["max_err_vs_float"] < 1e-3


def test_verify_fails_when_c_and_float_saturate_apart(exported, tmp_path):
    """An export whose C saturates at calibration + 25 % while the float model holds at the range: caught."""
    import shutil

    exp, _ = exported
    d = tmp_path / "e"
    shutil.copytree(exp.directory, d)
    meta = json.loads((d / "model" / "model.json").read_text())
    meta["input_range"]["margin"] = 0.0  # the float model now holds inside the C's saturation
    (d / "model" / "model.json").write_text(json.dumps(meta))
    acc = verify_accuracy(load_export(d))
    assert acc["far_outside"]["same_as_at_bound"] and acc["far_outside"]["max_err_vs_float"] > 1e-3
    assert not acc["far_outside"]["ok"] and not acc["ok"]


def test_a_free_feature_is_recorded_not_held_on_every_path(arts, tmp_path):
    """battery_v (artifact.NOT_HELD_FEATURES) extrapolates in the float model; the C keeps its calibrated range."""
    base, held = arts
    _, x = sample_inputs(4000, 5, PER_MOTOR_FEATURES)
    free = _held(base, x, free=("battery_v",))
    j = PER_MOTOR_FEATURES.index("battery_v")
    lo, hi = feature_bounds(free)
    assert lo[j] == -np.inf and hi[j] == np.inf and np.isfinite(np.delete(lo, j)).all()
    u, x_far, _ = _far(held)
    x_bat = np.clip(x_far, *feature_bounds(held))
    x_bat[:, j] = x_far[:, j]  # only the battery far out
    x_bat_bound = x_bat.copy()
    x_bat_bound[:, j] = np.clip(x_far[:, j], feature_bounds(held)[0][j], feature_bounds(held)[1][j])
    assert np.abs(forward(free, u, x_bat) - forward(free, u, x_bat_bound)).max() > 1e-3  # extrapolated
    np.testing.assert_array_equal(forward(free, u, x_bat), forward(base, u, x_bat))
    pytest.importorskip("onnxruntime")
    from px4mix.export.onnx_export import build_onnx, run_onnx

    got = run_onnx(build_onnx(free).SerializeToString(), u, x_bat).astype(np.float64)
    assert np.abs(got - forward(free, u, x_bat, clip=True)).max() < 2e-5
    save_artifact(tmp_path / "m", copy.deepcopy(free))
    cal = sample_inputs(6000, 1, PER_MOTOR_FEATURES)
    exp = load_export(export_model(tmp_path / "m", tmp_path / "e", calibration=cal, onnx=True).directory)
    spec = exp.plan.inputs_x[j]
    assert spec.lo < cal[1][:, j].min() and spec.hi > cal[1][:, j].max()  # calibration + 25 %, not the range
    assert exp.plan.inputs_x[0].lo == lo[0]
    acc = verify_accuracy(exp)
    assert acc["ok"] and acc["far_outside"]["float_held"] and acc["far_outside"]["same_as_at_bound"]


def test_narrow_calibration_still_covers_the_held_box_and_the_training_wrench(arts):
    """Calibrated on one calm stretch (the export's data need not reach the training range): the hidden formats
    still cover every state the C can saturate to (the held box's corners), and the wrench saturates no tighter
    than the training wrench range + margin."""
    _, held = arts
    held = copy.deepcopy(held)
    u, x = sample_inputs(6000, 1, PER_MOTOR_FEATURES)
    v = np.hstack([u, x])
    dist = np.abs((v - np.median(v, axis=0)) / v.std(axis=0)).max(axis=1)
    calm = np.argsort(dist)[:300]  # the 300 samples nearest the median: a calm stretch
    assert np.all(x[calm].max(axis=0) - x[calm].min(axis=0) < 0.6 * (x.max(axis=0) - x.min(axis=0)))
    held.meta["input_range"]["wrench_min"] = u.min(axis=0).tolist()
    held.meta["input_range"]["wrench_max"] = u.max(axis=0).tolist()
    plan = build_plan(held, u[calm], x[calm])
    assert all(s.lo < a and s.hi > b for s, a, b in zip(plan.inputs_u, u.min(axis=0), u.max(axis=0)))
    uf, x_far, _ = _far(held)
    assert np.abs(fixed_point_forward(plan, uf, x_far) - forward(held, uf, x_far, clip=True)).max() < 1e-3
    assert np.abs(fixed_point_forward(plan, u, x) - forward(held, u, x, clip=True)).max() < 1e-3
