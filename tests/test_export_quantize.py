"""Fixed-point plan: headroom proof, exponent lowering, input quantisation, integer sqrt, accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from px4mix.errors import ConfigError, ExportError
from px4mix.export.examples import baseline_artifact, feature_baseline, paper_nn_artifact, sample_inputs, true_command
from px4mix.export.intref import fixed_point_forward, int_forward, isqrt_u32, quantize_inputs
from px4mix.export.quantize import INT32_MAX, QuantPlan, build_plan, quantize_row
from px4mix.models.artifact import MixerArtifact, forward


@pytest.fixture(scope="module")
def nn():
    art = paper_nn_artifact()
    return art, build_plan(art, *sample_inputs(20000, 1))


def _row_bound(layer, box):
    return np.abs(layer.b) + (np.abs(layer.W) * box).sum(axis=1)


def test_headroom_proven_for_every_row(nn):
    _, plan = nn
    assert np.all(_row_bound(plan.alloc, 1 << 15) <= INT32_MAX)
    assert np.all(_row_bound(plan.layers[0], 1 << 15) <= INT32_MAX)
    assert np.all(_row_bound(plan.layers[1], 32767) <= INT32_MAX)
    # the proof is tight-ish: the accumulator exponent is as large as headroom and int16 weights allow
    for layer, box in ((plan.alloc, 1 << 15), (plan.layers[0], 1 << 15)):
        assert np.all(2 * _row_bound(layer, box) > INT32_MAX / 4)


def test_box_corners_never_overflow(nn):
    _, plan = nn
    k = 4 + plan.n_x
    rng = np.random.default_rng(0)
    v = np.where(rng.random((4000, k)) < 0.5, -32768, 32767)
    int_forward(plan, v[:, :4], v[:, 4:])  # raises AssertionError on any int32 overflow


def test_exponent_lowered_until_headroom_fits():
    w = np.full(30, 0.99)  # 30 near-equal weights: each alone allows frac 15, together 30 * 2^15 * 2^15 overflows
    wq, bq, fa, fo = quantize_row(w, np.zeros(30, dtype=np.int64), np.full(30, 1 << 15), 0.0, 0, "test row")
    assert fa < 15
    assert abs(bq) + int(np.abs(wq).sum()) * (1 << 15) <= INT32_MAX
    assert np.abs(wq).sum() * 2 * (1 << 15) > INT32_MAX  # one more bit would not fit: the lowest lowering
    assert np.allclose(wq * 2.0**-fa, w, atol=2.0**-fa)


def test_unprovable_headroom_is_export_error():
    with pytest.raises(ExportError, match="row 0: cannot prove int32 headroom"):
        quantize_row(np.array([1.0, 1e-12]), np.array([0, 0]), np.array([1 << 15, 1 << 15]), 1e12, 0, "layer1 row 0")


def test_input_quantisation_round_half_up_and_saturation(nn):
    _, plan = nn
    s = plan.inputs_u[0]
    lsb = 2.0**-s.frac
    u = np.array([[s.offset + 2.5 * lsb, 0, 0, 0], [s.offset - 2.5 * lsb, 0, 0, 0], [s.hi + 100, 0, 0, 0],
                  [s.lo - 100, 0, 0, 0], [np.nan, 0, 0, 0]])
    u[:, 1:] = [p.offset for p in plan.inputs_u[1:]]
    q, _ = quantize_inputs(plan, u, np.tile([p.offset for p in plan.inputs_x], (5, 1)))
    assert list(q[:, 0]) == [3, -2, s.q_hi, s.q_lo, 0]
    assert s.q_lo <= math.ceil((s.lo - s.offset) * 2**s.frac) and s.q_hi >= 16000  # range fills int16


def test_isqrt_exact():
    v = np.concatenate([np.arange(0, 70000), np.random.default_rng(0).integers(0, 2**32, 200000), [2**32 - 1]])
    r = isqrt_u32(v)
    assert np.all(r == np.array([math.isqrt(int(a)) for a in v]))


def test_nn_accuracy_within_paper_target(nn):
    art, plan = nn
    u, x = sample_inputs(20000, 9)
    err = fixed_point_forward(plan, u, x) - forward(art, u, x, clip=True)
    assert np.abs(err).max() <= 0.0005  # 0.05 % of the [0, 1] command range
    assert np.abs(err).max() > 0  # it really is fixed point


def test_baseline_recovers_known_physics():
    art = baseline_artifact()
    u, _ = sample_inputs(20000, 4, ())
    plan = build_plan(art, *sample_inputs(20000, 1, ()))
    truth = np.clip(true_command(u, np.zeros((len(u), 0)), ()), 0, 1)  # w = sqrt(T / T_max), exact physics
    assert np.abs(fixed_point_forward(plan, u, None) - truth).max() <= 2e-4
    assert plan.out_frac == 14 and plan.out_q_hi == 16384


def test_plan_json_roundtrip(nn):
    _, plan = nn
    back = QuantPlan.from_json(plan.to_json())
    u_q, x_q = quantize_inputs(plan, *sample_inputs(500, 2))
    assert np.array_equal(int_forward(back, u_q, x_q), int_forward(plan, u_q, x_q))


def test_unsupported_models_rejected(nn):
    art, _ = nn
    bad = MixerArtifact(dict(art.meta, activation="tanh"), art.weights)
    with pytest.raises(ExportError, match="activation 'tanh' is not supported"):
        build_plan(bad, *sample_inputs(100, 1))
    other = MixerArtifact(dict(art.meta, kind="gru"), art.weights)
    with pytest.raises(ExportError, match="model kind 'gru' is not exportable"):
        build_plan(other, *sample_inputs(100, 1))
    with pytest.raises(ConfigError, match="calibration features have 3 columns"):
        build_plan(art, np.zeros((10, 4)), np.zeros((10, 3)))


def test_deeper_network_any_widths():
    rng = np.random.default_rng(3)
    art = paper_nn_artifact(hidden=7)
    W1, b1, W2, b2 = (art.weights[k] for k in ("W1", "b1", "W2", "b2"))
    weights = dict(art.weights, W2=rng.normal(0, 0.4, (5, 7)), b2=rng.normal(0, 0.1, 5), W3=rng.normal(0, 0.3, (1, 5)),
                   b3=np.array([0.1]))
    deep = MixerArtifact(dict(art.meta, hidden=[7, 5]), weights)
    plan = build_plan(deep, *sample_inputs(5000, 1))
    assert len(plan.layers) == 3
    u, x = sample_inputs(5000, 8)
    err = fixed_point_forward(plan, u, x) - forward(deep, u, x, clip=True)
    assert np.abs(err).max() <= 0.001


from hypothesis import HealthCheck, given, settings, strategies as st


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hidden=st.integers(1, 12), nx=st.integers(0, 6), w_exp=st.floats(-3, 2), in_exp=st.floats(-3, 3),
       seed=st.integers(0, 2**16))
def test_random_nets_are_proven_or_refused(hidden, nx, w_exp, in_exp, seed):
    """Any scale: the plan's headroom bound holds and the int64 reference never leaves int32 on the box corners,
    or the exporter refuses with ExportError."""
    rng = np.random.default_rng(seed)
    feats = ["z_m", "pos_n_m", "pos_e_m", "vel_n_mps", "p_radps", "q_radps"][:nx]
    ws = 10.0**w_exp
    u = rng.normal(0, 1, (300, 4)) * 10.0**in_exp + rng.normal(0, 10.0**in_exp, 4)
    x = rng.normal(0, 1, (300, nx)) * 10.0**in_exp
    meta = {"kind": "nn", "n_motors": 4, "features": feats, "activation": "relu",
            "normalisation": {"wrench_mean": u.mean(0).tolist(), "wrench_std": (u.std(0) + 1e-9).tolist(),
                              "feature_mean": x.mean(0).tolist(), "feature_std": (x.std(0) + 1e-9).tolist()},
            "output": {"scale": float(rng.uniform(0.05, 2)), "offset": 0.5, "range": [0.0, 1.0]}}
    weights = {"A": rng.normal(0, ws, (4, 4)), "b": rng.normal(0, ws, 4), "W1": rng.normal(0, ws, (hidden, 1 + nx)),
               "b1": rng.normal(0, ws, hidden), "W2": rng.normal(0, ws, (1, hidden)), "b2": rng.normal(0, ws, 1)}
    art = MixerArtifact(meta, weights)
    try:
        plan = build_plan(art, u, x)
    except ExportError as e:
        assert "headroom" in str(e) or "accumulator too small" in str(e)
        return
    assert np.all(_row_bound(plan.alloc, 1 << 15) <= INT32_MAX)
    assert np.all(_row_bound(plan.layers[0], 1 << 15) <= INT32_MAX)
    assert np.all(_row_bound(plan.layers[1], 32767) <= INT32_MAX)
    corners = np.where(rng.random((200, 4 + nx)) < 0.5, -32768, 32767)
    cmd = int_forward(plan, corners[:, :4], corners[:, 4:])
    assert cmd.min() >= plan.out_q_lo and cmd.max() <= plan.out_q_hi
    err = fixed_point_forward(plan, u, x) - forward(art, u, x, clip=True)
    assert np.all(np.isfinite(err))


@pytest.mark.parametrize("fm,limit", [("linear", 0.0002), ("quadratic", 0.0005)])
def test_feature_baselines(fm, limit):
    """baseline + feature subset (eq. 12, quadratic x1) and linear feature terms: within 0.05 % of the range."""
    feats = ["z_m", "v_axial_mps", "v_trans_mps", "p_radps", "q_radps", "r_radps"]
    art, u, x = feature_baseline(fm, feats)
    plan = build_plan(art, u, x)
    assert plan.feature_map == fm and (plan.norm is not None) == (fm == "quadratic")
    assert plan.alloc.W.shape[1] == 4 + len(feats) + (21 if fm == "quadratic" else 0)
    u2, _ = sample_inputs(5000, 9, ())
    _, x2 = sample_inputs(5000, 9, feats)
    err = fixed_point_forward(plan, u2, x2) - forward(art, u2, x2, clip=True)
    assert 0 < np.abs(err).max() <= limit
    assert np.array_equal(int_forward(QuantPlan.from_json(plan.to_json()), *quantize_inputs(plan, u2, x2)),
                          int_forward(plan, *quantize_inputs(plan, u2, x2)))
