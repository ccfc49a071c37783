"""Per-motor inputs (issue 12, artifact format 2) through every exporter: the folded first layer against the
float reference, the fixed-point plan, the generated C on the host (gcc, portable and DSP-emulated, sanitizers)
and on Cortex-M4 under unicorn, and ONNX. The same checks as the format-1 network, each of which fails if one
motor's state rows were swapped or shared."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.export import export_model, load_export
from px4mix.export.examples import PER_MOTOR_FEATURES, per_motor_nn_artifact, sample_inputs
from px4mix.export.intref import fixed_point_forward, int_forward, quantize_inputs
from px4mix.export.quantize import QuantPlan, build_plan
from px4mix.export.target import toolchain_available, verify_target
from px4mix.export.verify import VerifyOptions, verify_host
from px4mix.models.artifact import first_layer_per_motor, forward, load_artifact, normalise_inputs, save_artifact


@pytest.fixture(scope="module")
def art():
    return per_motor_nn_artifact()


@pytest.fixture(scope="module")
def exported(art, tmp_path_factory):
    d = tmp_path_factory.mktemp("pm")
    save_artifact(d / "m", art)
    res = export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1, PER_MOTOR_FEATURES),
                       onnx=True)
    return load_export(res.directory), d


def test_folded_first_layer_equals_the_reference_and_differs_per_motor(art):
    u, x = sample_inputs(3000, 7, PER_MOTOR_FEATURES)
    W1o, Wx, b = first_layer_per_motor(art)
    u_n, x_n = normalise_inputs(art, u, x)
    o = u_n @ art.weights["A"].T + art.weights["b"]
    h = np.maximum(o[:, :, None] * W1o + np.einsum("bj,ihj->bih", x_n, Wx) + b[None], 0)
    out = art.meta["output"]
    cmd = out["offset"] + out["scale"] * (h @ art.weights["W2"][0] + art.weights["b2"][0])
    np.testing.assert_allclose(cmd, forward(art, u, x), atol=1e-12)
    # the motors' state weights really differ (rotor positions enter through the body-rate columns)
    assert np.abs(Wx[0] - Wx[1]).max() > 0.05
    # and the float model needs them: with motor 0's state rows for every motor the commands move by > 1e-3
    h0 = np.maximum(o[:, :, None] * W1o + (x_n @ Wx[0].T + b[0])[:, None, :], 0)
    assert np.abs(out["offset"] + out["scale"] * (h0 @ art.weights["W2"][0] + art.weights["b2"][0]) - cmd).max() > 1e-3


def test_plan_has_per_motor_state_rows_and_roundtrips(exported, art):
    exp, _ = exported
    plan = exp.plan
    assert plan.per_motor_state and len(plan.layer1_motors) == 4 and plan.n_state == 40
    assert all(np.array_equal(l.W[:, -1], plan.layer1_motors[0].W[:, -1]) for l in plan.layer1_motors)
    assert not np.array_equal(plan.layer1_motors[0].W, plan.layer1_motors[1].W)
    again = QuantPlan.from_json(plan.to_json())
    u, x = sample_inputs(2000, 3, PER_MOTOR_FEATURES)
    np.testing.assert_array_equal(int_forward(again, *quantize_inputs(again, u, x)), int_forward(plan, *quantize_inputs(plan, u, x)))
    # the fixed-point model tracks the float model to a small fraction of the command range
    assert np.abs(fixed_point_forward(plan, u, x) - forward(art, u, x, clip=True)).max() < 5e-4


def test_c_bit_exact_on_host(exported):
    exp, _ = exported
    r = verify_host(exp, VerifyOptions(n_vectors=20000, sanitizer_vectors=3000))
    assert r["strict_compile"] and r["sanitizers_clean"] and r["bit_exact"]
    assert all(v == 0 for m in r["mismatches"].values() for v in m.values())
    assert r["n_motor_sweep"] == 6 * 4 * 65536  # every motor's own network swept


def test_onnx_matches_the_reference(exported):
    exp, d = exported
    chk = exp.meta["onnx"]["check"]
    assert chk["max_rel_err"] < 1e-5 and chk["n"] > 100
    from px4mix.export.onnx_export import run_onnx

    art = load_artifact(d / "m")
    u, x = sample_inputs(500, 11, PER_MOTOR_FEATURES)
    got = run_onnx((exp.directory / "mixer.onnx").read_bytes(), u, x)
    np.testing.assert_allclose(got, forward(art, u, x, clip=True), atol=2e-6)


ok, why = toolchain_available()


@pytest.mark.skipif(not ok, reason=why)
def test_cortex_m4_bit_exact_within_budget(exported):
    exp, _ = exported
    r = verify_target(exp, "cortex-m4", VerifyOptions(target_vectors=120, rate_hz=1000, cpu_mhz=168))
    assert r["bit_exact"] and r["mismatches"] == 0
    assert r["instructions_per_cycle"] <= 1000  # issue 5's per-cycle budget (4 motors)
