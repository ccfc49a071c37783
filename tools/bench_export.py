"""Benchmark the fixed-point export of the paper's network (10 ReLU units, x2 = 24 features, 4 motors).

Cortex-M4/M7 instructions per control cycle (unicorn, IT-skipped instructions added back) and cycle estimates for
the fixed-point kernel (DSP path, and the portable path on the same core) against a float32 C version of the same
network (normalisation folded, state term shared: the fair float baseline) built for the FPU; host throughput of
the ctypes build vs the numpy int64 reference in the same process; accuracy vs the float model.

    python tools/bench_export.py [--json]
    python tools/bench_export.py --per-motor-only [--json]   # issue 12: the nn with per-motor inputs vs without
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from px4mix.export import export_model, load_export
from px4mix.export.build import KernelLib, shared_library
from px4mix.export.cfloat import float_kernel_source
from px4mix.export.examples import baseline_artifact, paper_nn_artifact, sample_inputs
from px4mix.export.intref import int_forward, quantize_inputs
from px4mix.export.onnx_export import build_onnx, compare
from px4mix.export.target import BUF_OUT, BUF_U, BUF_X, FPU_FLAGS, Emulator, build_arm, toolchain_available
from px4mix.export.verify import verify_accuracy
from px4mix.models.artifact import save_artifact


# the generated fixed-point kernel is straight-line code; give the float loops the same advantage
UNROLL = ["-funroll-all-loops", "--param", "max-completely-peel-times=64", "--param", "max-completely-peeled-insns=4000"]


def arm_cost(sources, include, cpu, entry, extra, rows_u, rows_x, dtype, fpu=False) -> dict:
    with tempfile.TemporaryDirectory() as d:
        b = build_arm(sources, include, cpu, entry, Path(d), extra)
        emu = Emulator(b, cpu, fpu=fpu)
        counts = []
        for u, x in zip(rows_u, rows_x):
            emu.uc.mem_write(BUF_U, np.asarray(u, dtype=dtype).tobytes())
            emu.uc.mem_write(BUF_X, np.asarray(x, dtype=dtype).tobytes())
            counts.append(emu.counted_call(entry, [BUF_U, BUF_X, BUF_OUT]))
    issued = [c["executed"] + c["it_skipped"] for c in counts]
    lo = min(c["cycles_lo"] for c in counts)
    return {"instructions": int(max(issued)), "it_skipped": int(max(c["it_skipped"] for c in counts)),
            "cycles_est": [int(np.ceil(lo / 2)) if cpu == "cortex-m7" else int(lo), int(max(c["cycles_hi"] for c in counts))],
            "flash_bytes": b.flash_bytes, "stack_bytes": b.stack_bytes}


def trained_models(work: Path) -> dict:
    """Every model kind from the real trainer on synthetic flights: accuracy, M4 instructions, flash."""
    from px4mix.export.verify import VerifyOptions, verify
    from px4mix.models.artifact import load_artifact
    from px4mix.models.dataset import build_dataset
    from px4mix.models.pipeline import COMPLEXITY, FitConfig, fit_logs
    from px4mix.models.synthetic import synthetic_flight
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    logs = [synthetic_flight(veh, seed=s, duration_s=20).log for s in range(3)]
    fit_logs(logs, FitConfig(models=COMPLEXITY, split="flight", ensemble=2, epochs=10, progress=False), vehicle=veh,
             out_dir=work / "fit")
    ds = build_dataset(logs, veh)
    out = {}
    for kind in COMPLEXITY:
        art = load_artifact(work / "fit" / "models" / kind)
        export_model(work / "fit" / "models" / kind, work / f"e_{kind}", calibration=(ds.u, ds.features(art.features)),
                     vehicle=veh)
        r = verify(work / f"e_{kind}", VerifyOptions(n_vectors=20000, targets=("cortex-m4",)))
        m4 = r["targets"]["cortex-m4"]
        out[kind] = {"features": len(art.features), "feature_map": art.meta.get("feature_map", "none"), "ok": r["ok"],
                     "max_err_percent_of_range": r["accuracy"]["max_err_percent_of_range"],
                     "m4_instructions": m4.get("instructions_per_cycle"), "m4_flash_bytes": m4.get("flash_bytes")}
    return out


def per_motor_cost(work: Path) -> dict:
    """Issue 12: the fit's default nn inputs (x1 + battery, 7 features, 10 hidden, 4 motors) with and without the
    per-motor inputs (rotor hub axial speed, spin-signed yaw rate): M4/M7 instructions per control cycle (DSP -O3,
    and the portable path), flash, accuracy and bit-exactness on host and target (px4mix verify)."""
    from px4mix.export.examples import PER_MOTOR_FEATURES, per_motor_nn_artifact
    from px4mix.export.verify import VerifyOptions, verify

    out = {}
    u_cal, x_cal = sample_inputs(25000, 1, PER_MOTOR_FEATURES)
    u_h, x_h = sample_inputs(20, 77, PER_MOTOR_FEATURES)
    for label, art in (("shared (format 1)", paper_nn_artifact(features=PER_MOTOR_FEATURES)),
                       ("per-motor inputs (format 2)", per_motor_nn_artifact())):
        tag = "pm" if "per" in label else "sh"
        save_artifact(work / f"m_{tag}", art)
        exp = load_export(export_model(work / f"m_{tag}", work / f"e_{tag}", calibration=(u_cal, x_cal)).directory)
        r = verify(exp.directory, VerifyOptions(n_vectors=100_000, targets=("cortex-m4", "cortex-m7")))
        q = np.concatenate(quantize_inputs(exp.plan, u_h, x_h), axis=1)
        P = exp.prefix.upper()
        row = {"verify_ok": r["ok"], "max_err_percent_of_range": r["accuracy"]["max_err_percent_of_range"]}
        for cpu in ("cortex-m4", "cortex-m7"):
            row[cpu] = {"dsp_O3": arm_cost(exp.sources(), exp.directory, cpu, f"{exp.prefix}_mix", [], q[:, :4], q[:, 4:], "<i2"),
                        "portable_O3": arm_cost(exp.sources(), exp.directory, cpu, f"{exp.prefix}_mix",
                                                [f"-D{P}_FORCE_PORTABLE"], q[:, :4], q[:, 4:], "<i2"),
                        "verify_instructions_per_cycle": r["targets"][cpu].get("instructions_per_cycle")}
        out[label] = row
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--vectors", type=int, default=1_000_000)
    ap.add_argument("--trained", action="store_true",
                    help="also fit every model kind on 3 synthetic flights (px4mix.models) and export + verify each")
    ap.add_argument("--per-motor-only", action="store_true",
                    help="only the issue-12 comparison: the nn with per-motor inputs vs the same net without")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-export-"))
    if args.per_motor_only:
        res = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "per_motor": per_motor_cost(work)}
        print(json.dumps(res, indent=2) if args.json else json.dumps(res["per_motor"], indent=1))
        return 0
    art = paper_nn_artifact()
    save_artifact(work / "m", art)
    u_cal, x_cal = sample_inputs(25000, 1)
    exp = load_export(export_model(work / "m", work / "e", calibration=(u_cal, x_cal)).directory)
    plan = exp.plan
    res = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, loaded (shared with other engineers)",
           "model": "paper nn: 10 ReLU hidden, 24 x2 features, 4 motors (px4mix.export.examples.paper_nn_artifact)"}
    # accuracy
    acc = verify_accuracy(exp)
    res["accuracy"] = {k: acc[k] for k in ("n_samples", "max_err", "rms_err", "max_err_percent_of_range")}
    u_h, x_h = sample_inputs(20000, 77)
    res["onnx"] = compare(art, build_onnx(art).SerializeToString(), u_h, x_h)
    # host throughput, same process
    rng = np.random.default_rng(0)
    v = rng.integers(-32768, 32768, size=(args.vectors, 4 + plan.n_x))
    lib = KernelLib(shared_library(exp), exp)
    t0 = time.perf_counter()
    ref = int_forward(plan, v[:, :4], v[:, 4:])
    t1 = time.perf_counter()
    got = lib.mix(v[:, :4], v[:, 4:])
    t2 = time.perf_counter()
    res["host"] = {"n_vectors": args.vectors, "bit_exact": bool(np.array_equal(ref, got)),
                   "intref_s": round(t1 - t0, 3), "ctypes_s": round(t2 - t1, 3),
                   "ctypes_speedup_vs_intref": round((t1 - t0) / (t2 - t1), 1)}
    # targets
    if toolchain_available()[0]:
        rows = np.concatenate([v[:10, :], np.concatenate(quantize_inputs(plan, u_h[:10], x_h[:10]), axis=1)])
        fsrc = work / "fk.c"
        fsrc.write_text(float_kernel_source(art, "fk"))
        src, P = exp.sources(), exp.prefix.upper()
        res["targets"] = {}
        for cpu in ("cortex-m4", "cortex-m7"):
            t = {
                "fixed_dsp_O3": arm_cost(src, exp.directory, cpu, f"{exp.prefix}_mix", [], rows[:, :4], rows[:, 4:], "<i2"),
                "fixed_dsp_O2": arm_cost(src, exp.directory, cpu, f"{exp.prefix}_mix", ["-O2"], rows[:, :4], rows[:, 4:], "<i2"),
                "fixed_portable_O3": arm_cost(src, exp.directory, cpu, f"{exp.prefix}_mix", [f"-D{P}_FORCE_PORTABLE"],
                                              rows[:, :4], rows[:, 4:], "<i2"),
                "float32_O3": arm_cost([fsrc], work, cpu, "fk_float_mix", FPU_FLAGS[cpu], u_h[:20], x_h[:20], "<f4", fpu=True),
                "float32_O3_unrolled": arm_cost([fsrc], work, cpu, "fk_float_mix", FPU_FLAGS[cpu] + UNROLL, u_h[:20],
                                                x_h[:20], "<f4", fpu=True),
            }
            t["ratio_float32_unrolled_over_fixed_dsp"] = round(
                t["float32_O3_unrolled"]["instructions"] / t["fixed_dsp_O3"]["instructions"], 2)
            t["ratio_float32_over_fixed_dsp"] = round(t["float32_O3"]["instructions"] / t["fixed_dsp_O3"]["instructions"], 2)
            t["cpu_percent_fixed_dsp_1khz_168mhz"] = [round(100 * c / 168000, 3) for c in t["fixed_dsp_O3"]["cycles_est"]]
            res["targets"][cpu] = t
        bart = baseline_artifact()
        save_artifact(work / "mb", bart)
        ub, _ = sample_inputs(20000, 2, ())
        bexp = load_export(export_model(work / "mb", work / "eb", calibration=(ub, np.zeros((len(ub), 0)))).directory)
        bq = np.concatenate(quantize_inputs(bexp.plan, ub[:20], None), axis=1)
        res["baseline_m4"] = arm_cost(bexp.sources(), bexp.directory, "cortex-m4", f"{bexp.prefix}_mix", [], bq[:, :4],
                                      bq[:, 4:], "<i2")
        bacc = verify_accuracy(bexp)
        res["baseline_accuracy"] = {k: bacc[k] for k in ("max_err", "rms_err", "max_err_percent_of_range")}
    if args.trained:
        res["trained"] = trained_models(work)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
