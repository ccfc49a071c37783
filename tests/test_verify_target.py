"""Cortex-M4/M7 under unicorn: bit-exactness, instruction counts (IT-block correction), size and CPU report."""

from __future__ import annotations


import numpy as np
import pytest

from px4mix.export import export_model, load_export
from px4mix.export.examples import baseline_artifact, paper_nn_artifact, sample_inputs
from px4mix.export.target import Emulator, build_arm, toolchain_available, verify_target
from px4mix.export.verify import VerifyOptions
from px4mix.models.artifact import save_artifact

ok, why = toolchain_available()
pytestmark = pytest.mark.skipif(not ok, reason=why)


@pytest.fixture(scope="module")
def nn_export(tmp_path_factory):
    d = tmp_path_factory.mktemp("vt")
    save_artifact(d / "m", paper_nn_artifact())
    return load_export(export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1), onnx=False).directory)


@pytest.mark.parametrize("cpu", ["cortex-m4", "cortex-m7"])
def test_paper_net_on_target(nn_export, cpu):
    r = verify_target(nn_export, cpu, VerifyOptions(target_vectors=150, rate_hz=1000, cpu_mhz=168))
    assert r["bit_exact"] and r["mismatches"] == 0
    assert 300 <= r["instructions_per_cycle"] <= 1000  # issue target (arithmetic floor ~300)
    lo, hi = r["cycles_est"]
    assert 0 < lo <= hi
    assert r["cpu_percent"] == pytest.approx(100 * hi / 168_000)
    assert 1000 < r["flash_bytes"] < 16384 and 0 < r["ram_bytes"] < 1024


def test_baseline_on_m4(tmp_path):
    save_artifact(tmp_path / "m", baseline_artifact())
    u, _ = sample_inputs(4000, 1, ())
    exp = load_export(export_model(tmp_path / "m", tmp_path / "e", calibration=(u, np.zeros((4000, 0))),
                                   onnx=False).directory)
    r = verify_target(exp, "cortex-m4", VerifyOptions(target_vectors=100))
    assert r["bit_exact"]
    assert 4 * 60 < r["instructions_per_cycle"] < 4 * 250  # four bit-by-bit square roots dominate


IT_ASM = """
    .syntax unified
    .thumb
    .text
    .global pick
    .type pick, %function
    .thumb_func
pick:
    cmp r0, #0
    ite eq
    moveq r0, #1
    movne r0, #2
    bx lr
"""


@pytest.mark.parametrize("arg,expect", [(0, 1), (5, 2)])
def test_it_block_skipped_instruction_counted(tmp_path, arg, expect):
    src = tmp_path / "pick.s"
    src.write_text(IT_ASM)
    b = build_arm([src], tmp_path, "cortex-m4", "pick", tmp_path)
    emu = Emulator(b, "cortex-m4")
    c = emu.counted_call("pick", [arg])
    from unicorn.arm_const import UC_ARM_REG_R0

    assert emu.uc.reg_read(UC_ARM_REG_R0) == expect
    assert c["executed"] + c["it_skipped"] == 5  # cmp, ite, moveq, movne, bx all issue
    assert c["executed"] in (4, 5)
    assert c["cycles_lo"] >= 5 and c["cycles_hi"] >= c["cycles_lo"]


def test_float32_comparison_kernel_runs_on_m4f(tmp_path):
    """The float32 baseline of the cost comparison computes the model (FPU enabled in unicorn), so its count is real."""
    from px4mix.export.cfloat import float_kernel_source
    from px4mix.export.target import BUF_OUT, BUF_U, BUF_X, FPU_FLAGS
    from px4mix.models.artifact import forward

    art = paper_nn_artifact()
    (tmp_path / "fk.c").write_text(float_kernel_source(art, "fk"))
    b = build_arm([tmp_path / "fk.c"], tmp_path, "cortex-m4", "fk_float_mix", tmp_path, FPU_FLAGS["cortex-m4"])
    emu = Emulator(b, "cortex-m4", fpu=True)
    u, x = sample_inputs(5, 3)
    for i in range(5):
        emu.uc.mem_write(BUF_U, u[i].astype("<f4").tobytes())
        emu.uc.mem_write(BUF_X, x[i].astype("<f4").tobytes())
        c = emu.counted_call("fk_float_mix", [BUF_U, BUF_X, BUF_OUT])
        got = np.frombuffer(bytes(emu.uc.mem_read(BUF_OUT, 16)), "<f4")
        np.testing.assert_allclose(got, forward(art, u[i:i + 1], x[i:i + 1], clip=True)[0], atol=2e-6)
        assert c["executed"] > 1000 and c["mix"]["vmul"] > 100 and c["mix"]["vadd"] > 100


@pytest.mark.parametrize("opt", ["-O0", "-Os"])
def test_other_optimisation_levels_bit_exact(nn_export, tmp_path, opt):
    """The inline-asm LDM path must hold at every optimisation level (r7 is the Thumb frame pointer at -O0)."""
    from px4mix.export.intref import int_forward
    from px4mix.export.target import run_kernel
    from px4mix.export.verify import corner_vectors, random_vectors

    plan = nn_export.plan
    v = np.concatenate([corner_vectors(plan, n_random=20)[:60], random_vectors(plan, 60, 5)])
    b = build_arm(nn_export.sources(), nn_export.directory, "cortex-m4", "px4mix_mixer_mix", tmp_path, [opt])
    got = run_kernel(Emulator(b, "cortex-m4"), nn_export.prefix, plan.n_x, plan.n_motors, v[:, :4], v[:, 4:])
    assert np.array_equal(got, int_forward(plan, v[:, :4], v[:, 4:]))
