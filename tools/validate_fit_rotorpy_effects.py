#!/usr/bin/env python3
"""Which RotorPy effects change the wrench -> per-motor-command map, and what the four mixers gain on each.

One vehicle (THR_MDL_FAC 0.37, mass 1.2 kg, k_eta 6e-6, tau 34 ms; the log states mass, CT, SIH_T_TAU, SIH_KDV),
groups of ``--flights`` flights of one effect each (the same effect and magnitude in every flight of a group, so a
mixer fitted on some flights applies to the others), flight-blocked split, kinematic wrench:
  clean        no effect (the floor: wrench estimation noise, lag residue, logging noise)
  aero         RotorPy's rotor drag (k_d 1e-4, k_z 5e-5: H-force and induced inflow per rotor) + frame drag c_D 0.03
  ground       ground effect (Cheeseman-Bennett on each rotor's height) on missions that fly at 0.1-0.3 m
  battery      the wrapper's battery sag (800 mAh 4S, 25 mOhm per cell, start charge 35-90 %): thrust x V / V_ref
  weak         motor 2 at 80 % thrust (a worn motor): a per-rotor gain, which the baseline already has
  lift         RotorPy's translational lift k_h 3e-3 (T_i += k_h |v_air,i horizontal|^2 per rotor)

``oracle`` (aero group): the best a state-dependent map can do on the aerodynamic part. From the truth sidecar's
coefficients and the logged state, RotorPy's own formulas give the aerodynamic wrench along the thrust axis and
the moments (frame drag at the CoM; per-rotor H-force -omega k_d v_perp and inflow -omega k_z v_z at the rotor,
omega from the ESC command through the true curve and lag). The sqrt baseline fitted on (kinematic wrench minus
that aerodynamic wrench) is an exact-physics correction: if it is no better than the plain baseline, no mixer can
gain on aerodynamics there.

  python tools/validate_fit_rotorpy_effects.py [--flights 5] [--duration 30] [--out /tmp/px4mix_fiteff]
  python tools/validate_fit_rotorpy_effects.py --generate-only ...   (flights only, <= 2 processes)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tools.rotorpy_gen.fly import FlightConfig  # noqa: E402
from tools.rotorpy_gen.missions import random_mission  # noqa: E402

VEHICLE = {"thr_mdl_fac": 0.37, "overrides": {"mass": 1.2, "k_eta": 6e-6, "tau_m": 0.034}}
AERO = ({"name": "rotor_drag", "params": {"c": 1.0e-4, "c_z": 0.5e-4}},
        {"name": "frame_drag", "params": {"c": 0.03}})
LIFT = ({"name": "translational_lift", "params": {"k_h": 3e-3}},)
GROUPS = ("clean", "aero", "ground", "battery", "weak", "lift")


def low_mission(rng, duration_s: float) -> list[dict]:
    """Ground-effect mission: legs at 0.1-0.3 m CoM height (rotor plane 0.2-0.4 m, 1-2 rotor radii), climbs to
    1-2 m in between (out of ground effect), so the height-dependent thrust gain varies within the flight."""
    m = [{"type": "takeoff", "height_m": 0.2, "speed_mps": 0.5}, {"type": "hover", "duration_s": 1.0}]
    t = 0.0
    while t < duration_s - 8:
        h = round(float(rng.uniform(0.1, 0.3)), 2)
        pts = [[round(float(rng.uniform(-2, 2)), 1), round(float(rng.uniform(-2, 2)), 1), h] for _ in range(2)]
        m.append({"type": "waypoints", "points": pts, "speed_mps": round(float(rng.uniform(1.0, 2.0)), 1),
                  "pause_s": 0.5})
        up = round(float(rng.uniform(1.0, 2.0)), 1)
        m.append({"type": "climb", "dz_m": up, "speed_mps": 1.0})
        m.append({"type": "hover", "duration_s": 1.0})
        m.append({"type": "climb", "dz_m": -round(up + 0.0, 1), "speed_mps": 0.8})
        m.append({"type": "hover", "duration_s": 1.5})
        t += 18.0
    m.append({"type": "land", "speed_mps": 0.4})
    return m


def group_effects(group: str, k: int, rng) -> tuple:
    if group == "aero":
        return AERO
    if group == "ground":
        return ({"name": "ground_effect", "params": {"model": "cheeseman_bennett"}},)
    if group == "battery":
        return ({"name": "battery_sag", "params": {"soc0": (0.9, 0.75, 0.6, 0.45, 0.35)[k % 5],
                                                   "capacity_mah": 800.0, "r_cell_ohm": 0.025}},)
    if group == "weak":
        return ({"name": "motor_weak", "params": {"motor": 2, "eta": 0.8}},)
    if group == "lift":
        return LIFT
    return ()


def configs(n_flights: int, duration_s: float, groups=GROUPS) -> list[FlightConfig]:
    out = []
    for gi, group in enumerate(groups):
        for k in range(n_flights):
            rng = np.random.default_rng([k, 31, GROUPS.index(group)])
            mission = low_mission(rng, duration_s) if group == "ground" else random_mission(rng, duration_s)
            out.append(FlightConfig(f"e_{group}_{k}", seed=7000 + 100 * GROUPS.index(group) + k,
                                    mission=tuple(mission), effects=group_effects(group, k, rng), vehicle=VEHICLE))
    return out


def aero_wrench(ds, truths: list[dict], vehicle) -> np.ndarray:
    """(N, 4) [F_up N, M_x, M_y, M_z N m] (FRD, the dataset's wrench convention) of RotorPy's aerodynamic terms
    at every dataset row, from the sidecar coefficients of the row's flight and the logged state.

    RotorPy (multirotor.py) per rotor i: v_air_i = v_body + omega x r_i; H_i = -w_i diag(k_d, k_d, k_z) v_air_i
    at r_i (a diagonal matrix with equal x, y entries is the same in FLU and FRD); frame drag D = -|v| diag(c_D) v
    at the CoM. w_i = sqrt(T_max curve(x_i) / k_eta) from the logged ESC command x_i through the true curve (the
    dataset's kinematic wrench has the logged motor lag undone, so the unlagged command is the consistent one)."""
    from tools.rotorpy_gen.vehicle import NominalVehicle, thrust_curve

    names = list(ds.feature_names)
    col = lambda n: ds.x[:, names.index(n)]  # noqa: E731
    v_ned = np.stack([col("vel_n_mps"), col("vel_e_mps"), col("vel_d_mps")], axis=1)
    w_frd = np.stack([col("p_radps"), col("q_radps"), col("r_radps")], axis=1)
    r, p, y = col("roll_rad"), col("pitch_rad"), col("yaw_rad")
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((len(r), 3, 3))  # FRD -> NED, ZYX Euler
    R[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=1)
    R[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], axis=1)
    v_b = np.einsum("nji,nj->ni", R, v_ned)
    pos = np.asarray(vehicle.rotor_positions_frd_m, dtype=float)  # (n, 3)
    out = np.zeros((len(ds), 4))
    for fi, tr in enumerate(truths):
        rows = ds.flight == fi
        if not rows.any():
            continue
        c = {"k_d": 0.0, "k_z": 0.0, "c_D": 0.0, "k_h": 0.0}
        for e in tr["effects"]:
            if e["name"] == "rotor_drag":
                c["k_d"], c["k_z"] = e["params"]["c"], e["params"]["c_z"]
            elif e["name"] == "frame_drag":
                c["c_D"] = e["params"]["c"]
            elif e["name"] == "translational_lift":
                c["k_h"] = e["params"]["k_h"]
        nv = NominalVehicle(**tr["config"]["vehicle"])
        qp = nv.rotorpy_params()
        t_max, k_eta = nv.max_thrust_n(qp), float(qp["k_eta"])
        omega = np.sqrt(np.maximum(t_max * thrust_curve(ds.y[rows], nv.thr_mdl_fac), 0.0) / k_eta)  # (m, n)
        F, M = rotorpy_aero_frd(v_b[rows], w_frd[rows], omega, pos, c["k_d"], c["k_z"], c["c_D"], c["k_h"])
        out[rows, 0] = -F[:, 2]  # force along the thrust axis (up = -z FRD)
        out[rows, 1:] = M
    return out


def rotorpy_aero_frd(v_body: np.ndarray, omega_body: np.ndarray, rotor_speed: np.ndarray, rotor_pos: np.ndarray,
                     k_d: float, k_z: float, c_d: float, k_h: float = 0.0, frame: str = "frd") -> tuple[np.ndarray, np.ndarray]:
    """RotorPy's rotor drag + parasitic drag + translational lift (Multirotor.compute_body_wrench with k_flap = 0),
    vectorised: body airspeed (m, 3) and rates (m, 3), rotor speeds (m, n) rad/s, rotor positions (n, 3), all in
    ``frame`` ("frd" or RotorPy's "flu"; diag(k_d, k_d, k_z) is the same in both) -> (force (m, 3) N, moment (m, 3)
    N m) in that frame. Lift per rotor: k_h (v_air,x^2 + v_air,y^2) along the rotor axis (up: -z FRD, +z FLU)."""
    v_air = v_body[:, None, :] + np.cross(omega_body[:, None, :], rotor_pos[None, :, :])  # (m, n, 3)
    H = -rotor_speed[..., None] * v_air * np.array([k_d, k_d, k_z])
    if k_h:
        H[..., 2] += (-1.0 if frame == "frd" else 1.0) * k_h * (v_air[..., 0] ** 2 + v_air[..., 1] ** 2)
    D = -np.linalg.norm(v_body, axis=1, keepdims=True) * c_d * v_body
    return D + H.sum(axis=1), np.cross(rotor_pos[None, :, :], H).sum(axis=1)


def thrust_factor(ds, truths: list[dict]) -> np.ndarray:
    """(N,) the wrapper's true thrust factor per row, common to all rotors: ground effect (Cheeseman-Bennett at the
    rotor plane, CoM height + gear height; arm tilt ignored) x battery (logged voltage / the full-charge voltage)."""
    from tools.rotorpy_gen.plant import cheeseman_bennett_ratio
    from tools.rotorpy_gen.vehicle import NominalVehicle

    names = list(ds.feature_names)
    k = np.ones(len(ds))
    for fi, tr in enumerate(truths):
        rows = ds.flight == fi
        nv = NominalVehicle(**tr["config"]["vehicle"])
        for e in tr["effects"]:
            if e["name"] == "ground_effect":
                h = ds.x[rows, names.index("z_m")] + nv.gear_height_m
                k[rows] *= cheeseman_bennett_ratio(h, nv.rotor_radius_m, e["params"]["z_min_over_r"])
            elif e["name"] == "battery_sag":
                k[rows] *= ds.x[rows, names.index("battery_v")] / (nv.n_cells * nv.v_charged_cell_v)
    return k


def oracle_case(paths: list[str], kind: str = "aero") -> dict:
    """Plain sqrt baseline vs the same baseline fitted on the wrench the rotors' static curve had to make (same
    flights, split and training): kinematic minus the true aerodynamic wrench (``aero``), or divided by the true
    thrust factor (``factor``: ground effect, battery sag). The most any map could gain on that effect."""
    from dataclasses import replace

    from px4mix.models.dataset import DatasetConfig, build_dataset, split_indices
    from px4mix.models.metrics import evaluate, predict
    from px4mix.models.pipeline import load_logs, vehicle_for
    from px4mix.models.thrust_curve import fit_thrust_curve
    from px4mix.models.torch_models import default_spec
    from px4mix.models.train import default_train_config, fit_model

    logs = load_logs(paths)
    veh, _ = vehicle_for(logs, None)
    ds = build_dataset(logs, veh, DatasetConfig(wrench_source="kinematic"))
    truths = [json.loads(Path(p).with_suffix(".truth.json").read_text())["truth"] for p in paths]
    split, _ = split_indices(ds, "flight", seed=0)
    curve = fit_thrust_curve(ds.subset(split["train"]), veh, seed=0, n_boot=0)
    if kind == "aero":
        aero = aero_wrench(ds, truths, veh)
        res = {"aero_wrench_rms": dict(zip(("F_up_n", "M_x_nm", "M_y_nm", "M_z_nm"), np.sqrt((aero ** 2).mean(0)).tolist())),
               "kinematic_wrench_std": dict(zip(("F_up_n", "M_x_nm", "M_y_nm", "M_z_nm"), ds.u.std(0).tolist()))}
        u_static = ds.u - aero
    else:
        k = thrust_factor(ds, truths)
        res = {"thrust_factor_range": [float(k.min()), float(k.max())], "thrust_factor_std": float(k.std())}
        u_static = ds.u / k[:, None]
    arts = {}
    for name, d in (("baseline", ds), ("baseline_on_true_static_wrench", replace(ds, u=u_static))):
        fm = fit_model(d, split, default_spec("baseline"), veh, default_train_config("baseline", seed=0), curve,
                       progress=False)
        arts[name] = (fm.artifact, d)
        res[name] = evaluate(fm.artifact, d, split)["mse"]["test"]
    art = arts["baseline"][0]
    test = split["test"]
    shift = predict(art, ds, test) - predict(art, replace(ds, u=u_static), test)
    res["effect_command_shift_rms"] = float(np.sqrt(np.mean(shift ** 2)))  # what the effect moves the command
    res["baseline_residual_rms"] = float(np.sqrt(res["baseline"]))
    res["oracle_vs_baseline"] = res["baseline_on_true_static_wrench"] / res["baseline"]
    return res


def fold_splits(ds, n_folds: int | None = None) -> list[dict]:
    """Flight-wise rotation: fold k tests on flight k, validates (early stopping, member choice) on flight k + 1
    and trains on the others, so every flight is held out once and no number rests on one test flight."""
    flights = np.unique(ds.flight)
    n = len(flights) if n_folds is None else min(n_folds, len(flights))
    out = []
    for k in range(n):
        te, va = flights[k], flights[(k + 1) % len(flights)]
        out.append({"train": np.flatnonzero((ds.flight != te) & (ds.flight != va)),
                    "val": np.flatnonzero(ds.flight == va), "test": np.flatnonzero(ds.flight == te)})
    return out


NN_VARIANTS = {"x1 + battery (default)": None, "x2 + battery (paper)": "x2"}


def folds_case(inputs, kind: str | None = None, vehicle=None, n_folds: int | None = None, epochs: int | None = None,
               patience: int | None = None) -> dict:
    """The four models with the defaults, the nn also on the paper's x2 (+ battery), and (``kind`` "aero" / "factor",
    RotorPy flights with truth sidecars) the oracle, on every flight-wise fold: test MSE per fold and the pooled
    ratio sum(model) / sum(baseline) over the folds."""
    from dataclasses import replace

    from px4mix.features import FEATURE_SETS
    from px4mix.models.dataset import DatasetConfig, build_dataset
    from px4mix.models.metrics import evaluate
    from px4mix.models.pipeline import FitConfig, fit_models, load_logs, vehicle_for
    from px4mix.models.thrust_curve import fit_thrust_curve
    from px4mix.models.torch_models import default_spec
    from px4mix.models.train import default_train_config, fit_model

    logs = load_logs(inputs)
    veh, _ = vehicle_for(logs, vehicle)
    ds = build_dataset(logs, veh, DatasetConfig(wrench_source="kinematic"))
    u_static = None
    if kind is not None:
        truths = [json.loads(Path(p).with_suffix(".truth.json").read_text())["truth"] for p in inputs]
        u_static = ds.u - aero_wrench(ds, truths, veh) if kind == "aero" else ds.u / thrust_factor(ds, truths)[:, None]
    battery = "battery_v" in ds.feature_names
    rows = []
    for k, split in enumerate(fold_splits(ds, n_folds)):
        meta = {"kind": "flight", "unit": "flight", "fold": k}
        curve = fit_thrust_curve(ds.subset(split["train"]), veh, seed=0, n_boot=0)
        cfg = FitConfig(progress=False, epochs=epochs, patience=patience)
        res, fitted, _ = fit_models(ds, split, meta, cfg, veh, curve)
        test = {n: r["mse"]["test"] for n, r in res.items()}
        info = {n: {"epochs_run": r["epochs_run"], "best_epoch": r["best_epoch"]} for n, r in res.items()}
        for label, fs in NN_VARIANTS.items():
            if fs is None:
                continue
            feats = tuple(FEATURE_SETS[fs]) + (("battery_v",) if battery else ())
            r2, _, _ = fit_models(ds, split, meta, replace(cfg, models=("nn",), features=feats), veh, curve)
            test[f"nn {label}"] = r2["nn"]["mse"]["test"]
            info[f"nn {label}"] = {"epochs_run": r2["nn"]["epochs_run"], "best_epoch": r2["nn"]["best_epoch"]}
        if u_static is not None:
            d = replace(ds, u=u_static)
            fm = fit_model(d, split, default_spec("baseline"), veh, default_train_config("baseline", seed=0), curve,
                           progress=False)
            test["oracle"] = evaluate(fm.artifact, d, split)["mse"]["test"]
        rows.append({"fold": k, "test_flight": ds.flights[int(ds.flight[split["test"][0]])], "test_mse": test,
                     "training": info})
        print(f"  fold {k}: " + ", ".join(f"{n} {v / test['baseline']:.2f}" for n, v in test.items()),
              file=sys.stderr, flush=True)
    names = rows[0]["test_mse"].keys()
    pooled = {n: float(sum(r["test_mse"][n] for r in rows) / sum(r["test_mse"]["baseline"] for r in rows)) for n in names}
    per_fold = {n: [round(r["test_mse"][n] / r["test_mse"]["baseline"], 3) for r in rows] for n in names}
    return {"flights": [str(p) if not hasattr(p, "meta") else p.meta.path for p in inputs], "n_samples": len(ds),
            "vs_baseline_pooled": pooled, "vs_baseline_per_fold": per_fold, "folds": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=5)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--groups", default=",".join(GROUPS))
    ap.add_argument("--out", default="/tmp/px4mix_fiteff")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--generate-only", action="store_true")
    args = ap.parse_args()
    try:
        os.nice(10)
    except OSError:
        pass
    from tools.validate_fit_rotorpy import generate, models_case

    out = Path(args.out)
    groups = tuple(g for g in args.groups.split(",") if g)
    t0 = time.perf_counter()
    cfgs = configs(args.flights, args.duration, groups)
    for g in groups:
        generate([c for c in cfgs if c.name.startswith(f"e_{g}_")], out, args.workers)
        print(f"{time.perf_counter() - t0:.0f} s: generated {g}, load {os.getloadavg()}", file=sys.stderr, flush=True)
    if args.generate_only:
        return 0
    res = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "flights_per_group": args.flights,
           "duration_s": args.duration, "groups": {}}
    for g in groups:
        paths = [str(out / f"e_{g}_{k}.ulg") for k in range(args.flights)]
        res["groups"][g] = models_case(paths, "kinematic")
        if g in ("aero", "ground", "battery"):
            res["groups"][g]["oracle"] = oracle_case(paths, "aero" if g == "aero" else "factor")
        print(g, json.dumps(res["groups"][g], default=str), file=sys.stderr, flush=True)
    res["loadavg"], res["wall_s"] = os.getloadavg(), round(time.perf_counter() - t0, 1)
    out.mkdir(parents=True, exist_ok=True)
    (out / "effects.json").write_text(json.dumps(res, indent=2, default=str))
    print(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
