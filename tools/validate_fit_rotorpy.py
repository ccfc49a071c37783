#!/usr/bin/env python3
"""Validate `px4mix fit` on RotorPy flights (tools/rotorpy_gen: a simulator px4mix did not write) with known thrust
curves: THR_MDL_FAC / T_max recovery, 95 % interval coverage, and the four models' held-out-flight MSE.

Vehicles: ``--vehicles`` random RotorPy px4_sihsim quads, each with its own THR_MDL_FAC U(0.1, 0.6), mass
U(0.7, 1.5) kg, k_eta (T_max) x U(0.8, 1.3) and motor time constant U(20, 60) ms; the log states mass, CT, SIH_T_TAU
and SIH_KDV truthfully (SYS_HITL = 2). Flights per vehicle: a random mission (waypoints, circle, figure-8, climbs)
and a throttle sweep (fast climbs and descents); each without and with RotorPy's aerodynamics (rotor drag + frame
drag + translational lift). Identification cases per vehicle: random mission alone; random + sweep; random + sweep with aerodynamics;
random + sweep with the logged mass and CT perturbed at the stated prior uncertainty (a user's imperfect numbers).
Models: ``--model-flights`` flights of one vehicle, without and with aerodynamics, flight-blocked split.

  python tools/validate_fit_rotorpy.py [--vehicles 20] [--duration 40] [--out /tmp/fitval] [--json]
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
from tools.rotorpy_gen.suites import DEFAULT_CACHE, code_version, generate_flight  # noqa: E402
from tools.rotorpy_gen.vehicle import NominalVehicle  # noqa: E402

AERO = ({"name": "rotor_drag", "params": {"c": 1.0e-4, "c_z": 0.5e-4}},
        {"name": "frame_drag", "params": {"c": 0.03}})
# The coverage run's aerodynamic variant: every RotorPy aerodynamic force term on (drag and translational lift)
AERO_COVERAGE = AERO + ({"name": "translational_lift", "params": {"k_h": 3e-3}},)


def sweep_mission(rng) -> list[dict]:
    """Throttle sweep: repeated fast climbs and descents (the thrust swings with each acceleration)."""
    m = [{"type": "takeoff", "height_m": 1.5, "speed_mps": 1.0}, {"type": "hover", "duration_s": 1.0}]
    for _ in range(3):
        m.append({"type": "climb", "dz_m": round(float(rng.uniform(3.0, 5.0)), 1), "speed_mps": round(float(rng.uniform(3, 4.5)), 1)})
        m.append({"type": "hover", "duration_s": 0.5})
        m.append({"type": "climb", "dz_m": -round(float(rng.uniform(3.0, 4.0)), 1), "speed_mps": round(float(rng.uniform(2.5, 3.5)), 1)})
    m += [{"type": "hover", "duration_s": 2.0}, {"type": "land", "speed_mps": 0.7}]
    return m


def vehicle_draw(i: int) -> dict:
    rng = np.random.default_rng([i, 12])
    return {"thr_mdl_fac": round(float(rng.uniform(0.1, 0.6)), 3),
            "overrides": {"mass": round(float(rng.uniform(0.7, 1.5)), 3),
                          "k_eta": float(5e-6 * rng.uniform(0.8, 1.3)),
                          "tau_m": round(float(rng.uniform(0.02, 0.06)), 4)}}


def configs(n_vehicles: int, duration_s: float) -> list[FlightConfig]:
    out = []
    for i in range(n_vehicles):
        veh = vehicle_draw(i)
        rng = np.random.default_rng([i, 99])
        m_rand = tuple(random_mission(rng, duration_s))
        m_sweep = tuple(sweep_mission(rng))
        for aero in (False, True):
            tag = "aero" if aero else "clean"
            eff = AERO_COVERAGE if aero else ()
            out.append(FlightConfig(f"v{i:02d}_random_{tag}", seed=1000 + 10 * i + aero, mission=m_rand, effects=eff,
                                    vehicle=veh))
            out.append(FlightConfig(f"v{i:02d}_sweep_{tag}", seed=2000 + 10 * i + aero, mission=m_sweep, effects=eff,
                                    vehicle=veh))
    return out


def model_configs(n_flights: int, duration_s: float) -> list[FlightConfig]:
    veh = {"thr_mdl_fac": 0.37, "overrides": {"mass": 1.2, "k_eta": 6e-6, "tau_m": 0.034}}
    out = []
    for aero in (False, True):
        for k in range(n_flights):
            rng = np.random.default_rng([k, 7, aero])
            out.append(FlightConfig(f"m_{'aero' if aero else 'clean'}_{k}", seed=5000 + k + 100 * aero,
                                    mission=tuple(random_mission(rng, duration_s)), effects=AERO if aero else (),
                                    vehicle=veh))
    return out


def _gen(args):
    cfg, path, version = args
    return generate_flight(FlightConfig.from_dict(cfg), path, DEFAULT_CACHE, version)


def generate(cfgs: list[FlightConfig], out: Path, workers: int) -> None:
    """Generate (or take from the generator's cache) in <= 2 processes at this process's priority: the suite runner
    renices its workers by +10 again, which under a loaded machine starves them."""
    from concurrent.futures import ProcessPoolExecutor

    version = code_version()
    jobs = [(c.to_dict(), str(out / f"{c.name}.ulg"), version) for c in cfgs]
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=min(workers, 2, len(jobs))) as ex:
        list(ex.map(_gen, jobs))


def truth_of(vdict: dict) -> dict:
    nv = NominalVehicle(**vdict)
    p = nv.rotorpy_params()
    return {"thr_mdl_fac": nv.thr_mdl_fac, "t_max_n": nv.max_thrust_n(p), "mass_kg": float(p["mass"]),
            "tau_s": float(p["tau_m"])}


def ident_case(paths, truth, perturb_rng=None) -> dict:
    from px4mix.models.dataset import DatasetConfig, build_dataset
    from px4mix.models.pipeline import load_logs, vehicle_for
    from px4mix.models.thrust_curve import PRIOR_SD_MASS, PRIOR_SD_TMAX, fit_thrust_curve

    logs = load_logs(paths)
    veh, _ = vehicle_for(logs, None)
    if perturb_rng is not None:  # the user's mass and CT, off by the stated prior uncertainty
        ct = veh.rotors[0].ct * float(np.exp(PRIOR_SD_TMAX * perturb_rng.standard_normal()))
        veh = veh.with_params(SIH_MASS=veh.mass_kg * float(np.exp(PRIOR_SD_MASS * perturb_rng.standard_normal())),
                              **{f"CA_ROTOR{i}_CT": ct for i in range(veh.rotor_count)})
    ds = build_dataset(logs, veh, DatasetConfig(wrench_source="kinematic"))
    fit = fit_thrust_curve(ds, veh)
    f = fit.thr_mdl_fac
    ci = f.ci95 if f.ci95 is not None else tuple(fit.diagnostics.get("thr_mdl_fac_ci95_if_forced", (np.nan, np.nan)))
    tm = [e.value for e in fit.t_max_n]
    tm_ci = [e.ci95 for e in fit.t_max_n]
    out = {"identified": fit.identified, "f": f.value, "f_ci95": list(ci), "f_true": truth["thr_mdl_fac"],
           "f_covered": bool(ci[0] <= truth["thr_mdl_fac"] <= ci[1]) if np.all(np.isfinite(ci)) else None,
           "t_max": tm[0], "t_max_true": truth["t_max_n"],
           "t_max_covered": (bool(tm_ci[0][0] <= truth["t_max_n"] <= tm_ci[0][1]) if tm_ci[0] is not None else None),
           "span": fit.diagnostics["command_span"], "tau_s": fit.diagnostics["tau_s"], "reason": fit.reason,
           "n_samples": len(ds)}
    if f.value is not None:
        out["f_error"] = f.value - truth["thr_mdl_fac"]
    if tm[0] is not None:
        out["t_max_rel_error"] = tm[0] / truth["t_max_n"] - 1
    return out


def summarise(rows: list[dict]) -> dict:
    cov = [r["f_covered"] for r in rows if r["f_covered"] is not None]
    ident = [r for r in rows if r["identified"]]
    err = np.array([abs(r["f_error"]) for r in ident]) if ident else np.array([])
    terr = np.array([abs(r["t_max_rel_error"]) for r in ident if "t_max_rel_error" in r])
    tcov = [r["t_max_covered"] for r in ident if r["t_max_covered"] is not None]
    return {"n": len(rows), "identified": len(ident), "coverage_95": float(np.mean(cov)) if cov else None,
            "coverage_95_identified": float(np.mean([r["f_covered"] for r in ident])) if ident else None,
            "abs_f_error_max_identified": float(err.max()) if err.size else None,
            "abs_f_error_median_identified": float(np.median(err)) if err.size else None,
            "identified_within_0.05": int((err <= 0.05).sum()),
            "t_max_rel_error_median": float(np.median(terr)) if terr.size else None,
            "t_max_rel_error_max": float(terr.max()) if terr.size else None,
            "t_max_coverage_95": float(np.mean(tcov)) if tcov else None}


def models_case(paths: list[str], wrench: str) -> dict:
    from px4mix.models.dataset import DatasetConfig
    from px4mix.models.pipeline import FitConfig, fit_logs

    s = fit_logs(paths, FitConfig(split="flight", progress=False, dataset=DatasetConfig(wrench_source=wrench)))
    mse = {k: m["mse"]["test"] for k, m in s["models"].items()}
    return {"test_mse": mse, "nn_vs_baseline": mse["nn"] / mse["baseline"], "recommended": s["recommended"],
            "test_flights": s["split_info"]["flights"]["test"], "thr_mdl_fac": s["px4_params"]["fit"]["thr_mdl_fac"]}


def existing_suite(directory: Path) -> dict:
    """Identification on every flight of an existing generator suite (one nominal vehicle, one effect each): the
    truth is the sidecar's (THR_MDL_FAC; T_max scaled by a thrust_scale effect)."""
    rows: dict[str, list] = {}
    for ulg in sorted(directory.glob("*.ulg")):
        side = ulg.with_suffix(".truth.json")
        if not side.exists():
            continue
        tr = json.loads(side.read_text())["truth"]
        names = [e["name"] for e in tr["effects"]] or ["none"]
        veh = tr["vehicle"]
        t_max = veh["max_thrust_n"]
        for e in tr["effects"]:
            if e["name"] == "thrust_scale":
                t_max *= 1 + e["params"]["eps"]
        truth = {"thr_mdl_fac": veh["thr_mdl_fac"], "t_max_n": t_max}
        try:
            r = ident_case([str(ulg)], truth)
        except Exception as exc:  # noqa: BLE001  (a refusal is a result too)
            r = {"error": str(exc), "identified": False, "f_covered": None}
        r["flight"] = ulg.name
        if set(names) & {"motor_weak", "payload_drop", "battery_sag"}:
            r["t_max_covered"] = None  # the mean T_max is not one number under these effects
            r.pop("t_max_rel_error", None)
        rows.setdefault("+".join(names), []).append(r)
        print(f"{ulg.name}: f {r.get('f')} ci {r.get('f_ci95')} identified {r['identified']}", file=sys.stderr)
    allrows = sum(rows.values(), [])
    return {"by_effect": {k: summarise(v) for k, v in rows.items()}, "all": summarise(allrows), "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--first-vehicle", type=int, default=0, help="start at this vehicle index (resume a run)")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--model-flights", type=int, default=5)
    ap.add_argument("--model-duration", type=float, default=60.0)
    ap.add_argument("--out", default="/tmp/px4mix_fitval")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-models", action="store_true")
    ap.add_argument("--no-generate", action="store_true",
                    help="use the flights already in --out (vehicles whose flights are missing are skipped)")
    ap.add_argument("--existing", default=None, help="evaluate an existing generator suite directory instead")
    ap.add_argument("--model-sets", default=None,
                    help="with --existing: name=glob;name=glob of flights for the four models' held-out MSE")
    args = ap.parse_args()
    try:
        os.nice(10)  # a long validation run on a shared machine (its flight workers inherit this)
    except OSError:
        pass
    out = Path(args.out)
    if args.existing:
        t0 = time.perf_counter()
        res = {"date": time.strftime("%Y-%m-%d"), "suite": args.existing, "identification": existing_suite(Path(args.existing))}
        for spec in (args.model_sets or "").split(";"):
            if "=" in spec:
                name, pattern = spec.split("=", 1)
                paths = sorted(str(p) for p in Path(args.existing).glob(pattern)) if not pattern.startswith("/") \
                    else sorted(str(p) for p in Path("/").glob(pattern[1:]))
                res.setdefault("models", {})[name] = {"flights": paths, **models_case(paths, "kinematic")}
        res["loadavg"], res["wall_s"] = os.getloadavg(), round(time.perf_counter() - t0, 1)
        out.mkdir(parents=True, exist_ok=True)
        (out / "validation_existing.json").write_text(json.dumps(res, indent=2, default=str))
        print(json.dumps({k: v for k, v in res.items() if k != "identification"} |
                         {"identification": {k: v for k, v in res["identification"].items() if k != "rows"}},
                         indent=2, default=str))
        return 0
    t0 = time.perf_counter()
    cfgs = configs(args.vehicles, args.duration)
    t_gen = 0.0
    cases: dict[str, list] = {"random mission": [], "random + sweep": [], "random + sweep, aerodynamics": [],
                              "random + sweep, mass/CT off by the stated prior sd": []}
    for i in range(args.first_vehicle, args.vehicles):
        tg = time.perf_counter()
        if not args.no_generate:
            generate(cfgs[4 * i:4 * i + 4], out, args.workers)
        t_gen += time.perf_counter() - tg
        truth = truth_of(vehicle_draw(i))
        p = lambda name: str(out / f"v{i:02d}_{name}.ulg")  # noqa: E731
        have = lambda *names: all(Path(p(n)).exists() for n in names)  # noqa: E731
        if have("random_clean"):
            cases["random mission"].append(ident_case([p("random_clean")], truth) | {"vehicle": i})
        if have("random_clean", "sweep_clean"):
            cases["random + sweep"].append(ident_case([p("random_clean"), p("sweep_clean")], truth) | {"vehicle": i})
            cases["random + sweep, mass/CT off by the stated prior sd"].append(
                ident_case([p("random_clean"), p("sweep_clean")], truth, np.random.default_rng([i, 5])) | {"vehicle": i})
        if have("random_aero", "sweep_aero"):
            cases["random + sweep, aerodynamics"].append(
                ident_case([p("random_aero"), p("sweep_aero")], truth) | {"vehicle": i})
        (out / f"validation_partial{args.first_vehicle:02d}.json").write_text(json.dumps(cases, indent=1, default=str))
        print(f"vehicle {i}: " + "; ".join(f"{k}: f {r['f'] if r['f'] is None else round(r['f'], 3)} "
                                          f"[{r['f_ci95'][0]:.2f}, {r['f_ci95'][1]:.2f}] true {r['f_true']}"
                                          for k, r in ((k, v[-1]) for k, v in cases.items() if v and v[-1]["vehicle"] == i)),
              file=sys.stderr, flush=True)
    result = {"date": time.strftime("%Y-%m-%d"), "loadavg": os.getloadavg(), "generate_s": round(t_gen, 1),
              "vehicles": args.vehicles, "duration_s": args.duration,
              "identification": {k: summarise(v) for k, v in cases.items() if v}, "rows": cases}
    if not args.skip_models:
        tg = time.perf_counter()
        generate(model_configs(args.model_flights, args.model_duration), out, args.workers)
        result["generate_s"] = round(t_gen + time.perf_counter() - tg, 1)
        mp = lambda tag: [str(out / f"m_{tag}_{k}.ulg") for k in range(args.model_flights)]  # noqa: E731
        result["models"] = {"clean, kinematic": models_case(mp("clean"), "kinematic"),
                            "aerodynamics, kinematic": models_case(mp("aero"), "kinematic"),
                            "aerodynamics, auto (setpoint)": models_case(mp("aero"), "auto")}
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    (out / f"validation{'_from%02d' % args.first_vehicle if args.first_vehicle else ''}.json").write_text(
        json.dumps(result, indent=2, default=str))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
