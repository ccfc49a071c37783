#!/usr/bin/env python3
"""Benchmark: fit all four mixer models on ~1,000,000 samples (NN ensemble K=8); wall time and peak memory.

Data: synthetic flights (px4mix.models.synthetic, ground effect + battery sag + axial inflow, 100 Hz) through
the real dataset pipeline. Timed: thrust-curve fit + the four models (train, best-by-validation, float64
evaluation). Peak memory: ru_maxrss of this process (includes the data). Also runs the NN with a 1-thread and
an all-thread torch setting on a small slice in the same process so the thread ratio is measured, not guessed.

  python tools/bench_fit.py [--samples 1000000] [--epochs-baseline 3] [--epochs-nn 6] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from px4mix.models.dataset import build_dataset, split_indices  # noqa: E402
from px4mix.models.metrics import evaluate  # noqa: E402
from px4mix.models.px4_params import fit_thrust_curve  # noqa: E402
from px4mix.models.synthetic import SyntheticEffects, synthetic_flight  # noqa: E402
from px4mix.models.torch_models import default_spec  # noqa: E402
from px4mix.models.train import default_train_config, fit_model  # noqa: E402
from px4mix.vehicle import preset  # noqa: E402


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb() -> float:
    """Current resident set (Linux /proc), MB."""
    try:
        with open("/proc/self/status") as f:
            return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS")) / 1024.0
    except (OSError, StopIteration):
        return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--epochs-baseline", type=int, default=3)
    ap.add_argument("--epochs-nn", type=int, default=6)
    ap.add_argument("--ensemble-nn", type=int, default=8)
    ap.add_argument("--ensemble-baseline", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-thread-ratio", action="store_true", help="skip the 1- vs 2-thread NN slice")
    args = ap.parse_args()
    load0 = os.getloadavg()
    veh = preset("sih_quadx")
    eff = SyntheticEffects(ground_effect=True, battery_sag=True, axial_inflow_per_mps=0.05, noise_std=0.002)
    n_flights = 20
    dur = args.samples / n_flights / 100.0 + 1.0
    t0 = time.perf_counter()
    logs = [synthetic_flight(veh, duration_s=dur, seed=s, thr_mdl_fac=0.4, effects=eff, height_range_m=(0.15, 4)).log
            for s in range(n_flights)]
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = build_dataset(logs, veh)
    del logs
    t_ds = time.perf_counter() - t0
    split, _ = split_indices(ds, "flight", seed=0)
    torch.set_num_threads(args.threads)
    timings, cpu, mse, mem = {}, {}, {}, {"after_dataset": [round(rss_mb()), round(peak_mb())]}
    t_all, c_all = time.perf_counter(), time.process_time()
    t0, c0 = time.perf_counter(), time.process_time()
    curve = fit_thrust_curve(ds.subset(split["train"]), veh, n_boot=100)
    timings["thrust_curve"], cpu["thrust_curve"] = time.perf_counter() - t0, time.process_time() - c0
    mem["thrust_curve"] = [round(rss_mb()), round(peak_mb())]
    base, epochs_run = None, {}
    for kind in ("baseline", "baseline_subset", "baseline_features", "nn"):
        nn = kind == "nn"
        spec = default_spec(kind, battery=True, feature_map="quadratic" if kind == "baseline_features" else None)
        cfg = default_train_config(kind, epochs=args.epochs_nn if nn else args.epochs_baseline,
                                   ensemble=args.ensemble_nn if nn else args.ensemble_baseline,
                                   threads=args.threads)
        t0, c0 = time.perf_counter(), time.process_time()
        # as px4mix.models.pipeline.fit_models: the feature variants and the network start from the fitted baseline
        fm = fit_model(ds, split, spec, veh, cfg, curve, progress=False, start_from=base)
        if kind == "baseline":
            base = fm
        m = evaluate(fm.artifact, ds, split)
        timings[kind], cpu[kind] = time.perf_counter() - t0, time.process_time() - c0
        mse[kind] = m["mse"]
        epochs_run[kind] = fm.history[-1]["epochs_run"]
        mem[kind] = [round(rss_mb()), round(peak_mb())]
        del fm
    wall, cpu_all = time.perf_counter() - t_all, time.process_time() - c_all
    out = {
        "samples": len(ds), "train": len(split["train"]), "flights": n_flights, "threads": args.threads,
        "wall_s_fit_all": round(wall, 2), "timings_s": {k: round(v, 2) for k, v in timings.items()},
        "cpu_s_fit_all": round(cpu_all, 2), "cpu_s": {k: round(v, 2) for k, v in cpu.items()},
        "rss_mb_after_stage_[current,peak]": mem,
        "data_gen_s": round(t_gen, 2), "dataset_s": round(t_ds, 2), "peak_rss_mb": round(peak_mb(), 1),
        "test_mse": {k: v["test"] for k, v in mse.items()}, "epochs_run": epochs_run,
        "epochs": {"baselines": args.epochs_baseline, "nn": args.epochs_nn},
        "ensemble": {"baselines": args.ensemble_baseline, "nn": args.ensemble_nn},
        "thr_mdl_fac_true": 0.4, "thr_mdl_fac_lsq": round(curve.thr_mdl_fac.value, 4),
        "loadavg": os.getloadavg(), "loadavg_start": load0,
    }
    # thread ratio on a 100k slice, same process
    sl = {k: v[: min(len(v), 60_000 if k == "train" else 20_000)] for k, v in split.items()}
    ratio = {}
    for th in () if args.no_thread_ratio else (1, 2):
        cfg = default_train_config("nn", epochs=2, ensemble=args.ensemble_nn, threads=th)
        t0 = time.perf_counter()
        fit_model(ds, sl, default_spec("nn", battery=True), veh, cfg, curve, progress=False)
        ratio[th] = time.perf_counter() - t0
    out["nn_slice_s_by_threads"] = {str(k): round(v, 2) for k, v in ratio.items()}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
