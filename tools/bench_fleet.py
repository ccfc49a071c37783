"""Fleet benchmark (BENCHMARKS.md "fleet"): scan and gap throughput on 1 and 2 workers, process pool vs Ray, peak
memory of a scan against fleet size, and the alert check on a >= 20 x 50 generated fleet.

    PYTHONPATH=$PWD python tools/bench_fleet.py generate --out /tmp/fleetbench/fleet      # 20 x 50 (px4mix.sim)
    PYTHONPATH=$PWD python tools/bench_fleet.py throughput --fleet /tmp/fleetbench/fleet --work /tmp/fleetbench/w
    PYTHONPATH=$PWD python tools/bench_fleet.py memory --fleet /tmp/fleetbench/fleet --work /tmp/fleetbench/w
    PYTHONPATH=$PWD python tools/bench_fleet.py alerts --fleet /tmp/fleetbench/fleet --work /tmp/fleetbench/w

Each prints one JSON line per measurement (with the load average beside it) and appends it to WORK/results.jsonl.
Peak memory is the maximum RSS of the scanning process and of its largest worker (getrusage), measured in a fresh
process per fleet size.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def _emit(work: Path, rec: dict) -> None:
    rec = {**rec, "load_1min": round(os.getloadavg()[0], 2), "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    line = json.dumps(rec)
    print(line, flush=True)
    work.mkdir(parents=True, exist_ok=True)
    with open(work / "results.jsonl", "a") as f:
        f.write(line + "\n")


def _subset_manifest(fleet: Path, out: Path, n: int, per_vehicle: int | None = None) -> Path:
    rows = list(csv.DictReader((fleet / "manifest.csv").read_text().splitlines()))
    if per_vehicle is not None:
        seen: dict[str, int] = {}
        keep = []
        for r in rows:
            if seen.get(r["vehicle_id"], 0) < per_vehicle:
                keep.append(r)
                seen[r["vehicle_id"]] = seen.get(r["vehicle_id"], 0) + 1
        rows = keep
    rows = rows[:n]
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["path", "vehicle_id", "start_utc"])
        w.writeheader()
        for r in rows:
            w.writerow({**r, "path": str((fleet / r["path"]).resolve())})
    return out


def cmd_generate(a) -> None:
    from px4mix.fleet.execute import ExecConfig
    from px4mix.fleet.synthetic import default_fleet, generate_fleet

    t = time.perf_counter()
    truth = generate_fleet(default_fleet(a.vehicles, a.flights, a.seed), a.out, exec_cfg=ExecConfig(workers=2), chunk=50)
    _emit(Path(a.out).parent / "w", {"what": "generate", "vehicles": a.vehicles, "flights": a.flights,
                                     "wall_s": time.perf_counter() - t, "expected_alerts": truth["expected_alerts"]})


# RotorPy vehicles (an independent simulator, tools/rotorpy_gen): ~22 s flights with a hover, a climb and a descent
# (current steps for the battery), on RotorPy's PX4 SIH quad X; manufacturing spread and wear as in the px4mix fleet
RP_MISSION = ({"type": "takeoff", "height_m": 2.0, "speed_mps": 1.0}, {"type": "hover", "duration_s": 4.5},
              {"type": "climb", "dz_m": 1.5, "speed_mps": 1.5}, {"type": "climb", "dz_m": -1.5, "speed_mps": 1.5},
              {"type": "hover", "duration_s": 4.5}, {"type": "land", "speed_mps": 0.8})
RP_VEHICLES = (("rp-healthy", None, None, 0.0), ("rp-motor", 2, 5, 0.02))  # id, worn PX4 Motor N, onset, rate


def _rp_flight(arg) -> str:
    from tools.rotorpy_gen.fly import FlightConfig
    from tools.rotorpy_gen.suites import generate_flight

    path, seed, effects, start_ts = arg
    generate_flight(FlightConfig(Path(path).stem, seed=seed, mission=RP_MISSION, effects=tuple(effects)), path,
                    cache_dir=None)
    os.utime(path, (start_ts, start_ts))
    return path


def cmd_rotorpy(a) -> None:
    """Add the RotorPy vehicles to a generated fleet: FLEET/rp-*/..., manifest_rotorpy.csv, manifest_all.csv and
    fleet_truth_all.json (their sys_uuid is the generator's constant, so the manifest names the vehicle)."""
    import numpy as np

    from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks

    fleet = Path(a.fleet)
    epoch = 1772438400.0  # 2026-03-02T08:00:00Z
    tasks, rows, expected = [], [], []
    for vi, (vid, motor, onset, rate) in enumerate(RP_VEHICLES):
        rng = np.random.default_rng([a.seed, 77, vi])
        base = [{"name": "motor_weak", "params": {"motor": m, "eta": float(rng.uniform(0.97, 1.0))}} for m in range(1, 5)]
        t = epoch + 3600 * (100 + 3 * vi)
        for k in range(a.flights):
            fr = np.random.default_rng([a.seed, 77, vi, k])
            t += 3600 * float(fr.uniform(6, 42))
            effs = [dict(e) for e in base]
            effs.append({"name": "battery_sag", "params": {"soc0": float(fr.uniform(0.85, 1.0)), "r_cell_ohm": 0.012,
                                                           "capacity_mah": 5000.0}})
            if motor is not None and k > onset:  # PX4 Motor N, as the RotorPy generator and the alerts number them
                effs.append({"name": "motor_weak", "params": {"motor": motor, "eta": 1.0 - rate * (k - onset) / 10}})
            path = fleet / vid / f"flight_{k:03d}.ulg"
            path.parent.mkdir(parents=True, exist_ok=True)
            tasks.append((str(path), int(fr.integers(2**31)), effs, t))
            rows.append((f"{vid}/flight_{k:03d}.ulg", vid, time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))))
        if motor is not None:
            expected.append({"vehicle_id": vid, "kind": "motor_efficiency", "motor": motor, "onset_flight": onset})
    t0 = time.perf_counter()
    todo = [x for x in tasks if not Path(x[0]).exists()]
    for _, r in run_tasks(_rp_flight, todo, ExecConfig(workers=2, task_memory_mb=None)):
        if isinstance(r, TaskFailure):
            raise RuntimeError(f"RotorPy flight failed: {r}")
    with open(fleet / "manifest_rotorpy.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["path", "vehicle_id", "start_utc"])
        w.writerows(rows)
    base_rows = (fleet / "manifest.csv").read_text().splitlines()
    (fleet / "manifest_all.csv").write_text("\n".join(base_rows + [",".join(r) for r in rows]) + "\n")
    truth = json.loads((fleet / "fleet_truth.json").read_text())
    truth["expected_alerts"] += expected
    truth["rotorpy_vehicles"] = [v[0] for v in RP_VEHICLES]
    (fleet / "fleet_truth_all.json").write_text(json.dumps(truth, indent=1))
    _emit(Path(a.work), {"what": "generate_rotorpy", "vehicles": len(RP_VEHICLES), "flights": a.flights,
                         "generated": len(todo), "wall_s": time.perf_counter() - t0})


def cmd_throughput(a) -> None:
    import shutil

    from px4mix.fleet.analyses import GapParams, fleet_gap
    from px4mix.fleet.execute import ExecConfig
    from px4mix.fleet.scan import scan_fleet

    fleet, work = Path(a.fleet), Path(a.work)
    man = _subset_manifest(fleet, work / "tp" / "manifest.csv", a.n_scan, per_vehicle=a.n_scan // 20 or 1)
    for backend in a.backends.split(","):
        for workers in [int(w) for w in a.workers.split(",")]:
            ray = None
            if backend == "ray":
                import ray as ray_mod

                ray_mod.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                ray = "auto"
            try:
                cfg = ExecConfig(workers=workers, ray=ray)
                db = work / "tp" / f"db_{backend}_{workers}"
                shutil.rmtree(db, ignore_errors=True)
                s = scan_fleet(man, db, exec_cfg=cfg)
                _emit(work, {"what": "scan", "backend": backend, "workers": workers, "logs": s["scanned"],
                             "errors": s["errors"], "wall_s": s["wall_s"], "logs_per_s": s["logs_per_s"]})
                g = fleet_gap(db, params=GapParams(n_boot=a.n_boot), exec_cfg=cfg, limit=a.n_gap)
                _emit(work, {"what": "gap", "backend": backend, "workers": workers, "logs": g["run"],
                             "errors": g["errors"], "wall_s": g["wall_s"], "logs_per_s": g["per_s"], "n_boot": a.n_boot})
                if a.n_ident:
                    from px4mix.fleet.ident import fleet_ident

                    i = fleet_ident(db, exec_cfg=cfg, limit=a.n_ident)
                    _emit(work, {"what": "ident", "backend": backend, "workers": workers, "logs": i["run"],
                                 "errors": i["errors"], "wall_s": i["wall_s"], "logs_per_s": i["per_s"]})
            finally:
                if backend == "ray":
                    ray_mod.shutdown()


def cmd_memory(a) -> None:
    """Peak RSS of a fresh scanning process for each fleet size (the store grows, a task's memory does not)."""
    fleet, work = Path(a.fleet), Path(a.work)
    for n in [int(x) for x in a.sizes.split(",")]:
        man = _subset_manifest(fleet, work / "mem" / f"m{n}.csv", n)
        db = work / "mem" / f"db{n}"
        code = ("import json, resource, sys, time\n"
                "from px4mix.fleet.scan import scan_fleet\nfrom px4mix.fleet.execute import ExecConfig\n"
                f"s = scan_fleet({str(man)!r}, {str(db)!r}, exec_cfg=ExecConfig(workers=2))\n"
                "s['parent_max_rss_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\n"
                "s['worker_max_rss_mb'] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024\n"
                "print(json.dumps(s))\n")
        import shutil

        shutil.rmtree(db, ignore_errors=True)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", os.getcwd())})
        s = json.loads(out.stdout.strip().splitlines()[-1])
        _emit(work, {"what": "scan_memory", "logs": n, "scanned": s["scanned"], "errors": s["errors"],
                     "wall_s": s["wall_s"], "logs_per_s": s["logs_per_s"], "parent_max_rss_mb": s["parent_max_rss_mb"],
                     "worker_max_rss_mb": s["worker_max_rss_mb"],
                     "mean_log_mb": sum(os.path.getsize(r) for r in _paths(man)) / max(n, 1) / 2**20})


def _paths(man: Path) -> list[str]:
    return [r["path"] for r in csv.DictReader(man.read_text().splitlines())]


def cmd_alerts(a) -> None:
    """Scan the whole fleet (pool, 2 workers), report, compare the alerts with the generator's truth, and measure
    the coverage of the per-flight 95 % intervals of the battery resistance against the simulated truth."""
    import numpy as np

    from px4mix.fleet.execute import ExecConfig
    from px4mix.fleet.report import write_report
    from px4mix.fleet.scan import scan_fleet
    from px4mix.fleet.store import read_rows
    from px4mix.fleet.trends import fleet_trends

    fleet, work = Path(a.fleet), Path(a.work)
    db = Path(a.db) if a.db else work / "full"  # memory's db1000 is the same scan: given here, nothing is rescanned
    s = scan_fleet(fleet / a.manifest, db, exec_cfg=ExecConfig(workers=2))
    _emit(work, {"what": "scan_full", "logs": s["scanned"], "skipped": s["skipped_unchanged"], "errors": s["errors"],
                 "wall_s": s["wall_s"], "logs_per_s": s["logs_per_s"]})
    rows = read_rows(db / "logs.parquet")
    t = time.perf_counter()
    tr = fleet_trends(rows)
    write_report(db, rows, tr)
    truth = json.loads((fleet / a.truth).read_text())
    exp = truth["expected_alerts"]
    # fleets generated before motors were named PX4's 1-based Motor N (session 2) wrote 0-based rotor indices
    base0 = any(e["motor"] == 0 for e in exp)
    want = {(e["vehicle_id"], e["kind"], None if e["motor"] is None else e["motor"] + base0): e["onset_flight"]
            for e in exp}
    got = {(x["vehicle_id"], x["kind"], x["motor"]): x["evidence"] for x in tr["alerts"]}
    onset_err = {f"{k[0]}/{k[1]}/{k[2]}": got[k]["onset_flight"] - want[k] for k in want if k in got}
    # interval coverage: r_int truth = 4 cells x r_cell of that flight (from the truth sidecar)
    cover, z = [], []
    for r in rows:
        if r.get("r_int_ohm") is None:
            continue
        sp = Path(r["path"]).with_suffix(".truth.json")
        side = json.loads(sp.read_text()) if sp.exists() else {}
        effs = (side.get("truth") or {}).get("effects") or []
        rc = [e["params"]["r_cell_ohm"] for e in effs if e.get("name") == "battery_sag"]
        if rc and r.get("r_int_se"):
            true_r = 4 * rc[0]
            z.append((r["r_int_ohm"] - true_r) / r["r_int_se"])
            cover.append(abs(z[-1]) <= 1.96)
    # calibration of the per-flight standard errors without truth: on series with no alert the quantity is constant,
    # so consecutive differences over their combined SE should have a spread of ~1 (> 1: SEs too small)
    spread: dict[str, list] = {}
    flagged = {(x["vehicle_id"], x["evidence"]["series"]) for x in tr["alerts"]}
    for vid, v in tr["vehicles"].items():
        for name, ser in v["series"].items():
            if (vid, name) in flagged or ser["y"].size < 3 or not np.all(np.isfinite(ser["se"])):
                continue
            zz = np.diff(ser["y"]) / np.sqrt(ser["se"][1:] ** 2 + ser["se"][:-1] ** 2)
            spread.setdefault(ser["kind"], []).extend(zz.tolist())
    se_spread = {k: round(float(1.4826 * np.median(np.abs(np.array(v) - np.median(v)))), 3) for k, v in spread.items()}
    _emit(work, {"what": "alerts", "vehicles": len(tr["vehicles"]), "logs": len(rows), "se_spread_robust": se_spread,
                 "series_tested": tr["config"]["series_tested"], "alpha_per_series": tr["config"]["alpha_per_series"],
                 "expected": len(want), "raised": len(got), "truth_motors_0_based": base0, "missed": [list(k) for k in want if k not in got],
                 "extra": [list(k) for k in got if k not in want], "onset_error_flights": onset_err,
                 "trends_report_s": time.perf_counter() - t,
                 "r_int_95_coverage": float(np.mean(cover)) if cover else None, "r_int_n": len(cover),
                 "r_int_z_median": float(np.median(z)) if z else None})


GRAVITY = 9.80665


def flight_truth(log_path: str) -> dict | None:
    """What a generated flight's truth sidecar says the health quantities are: per-motor efficiency eta (PX4 Motor
    N order), thrust-to-weight at the motors' mean efficiency, THR_MDL_FAC, internal resistance. None without one."""
    import numpy as np

    sp = Path(log_path).with_suffix(".truth.json")
    if not sp.exists():
        return None
    t = json.loads(sp.read_text())["truth"]
    sim = t.get("simulator", "?")
    effs = t.get("effects") or (t.get("config") or {}).get("effects") or []
    weak = [e for e in effs if e.get("name") == "motor_weak"]
    zero_based = sim == "px4mix.sim" and any(e["params"]["motor"] == 0 for e in weak)  # older px4mix sidecars
    veh = t.get("vehicle") or {}
    n = int(veh.get("rotor_count", 4))
    eta, eps, payload, r_cell = np.ones(n), 0.0, 0.0, None
    for e in effs:
        p = e["params"]
        if e["name"] == "motor_weak":
            eta[p["motor"] - (0 if zero_based else 1)] *= p["eta"]
        elif e["name"] == "thrust_scale":
            eps = p["eps"]
        elif e["name"] == "payload_drop" and (p.get("drop_s") is None or p["drop_s"] > 1e6):
            payload += p["mass_kg"]
        elif e["name"] == "battery_sag":
            r_cell = p["r_cell_ohm"]
    out = {"simulator": sim, "eta": eta}
    if "max_thrust_n" in veh and "mass_kg" in veh:
        out["t2w"] = n * veh["max_thrust_n"] * (1 + eps) * float(np.mean(eta)) / ((veh["mass_kg"] + payload) * GRAVITY)
    if "thr_mdl_fac" in veh:
        out["thr_mdl_fac"] = float(veh["thr_mdl_fac"])
    if r_cell is not None and r_cell > 0:
        out["r_int_ohm"] = 4 * r_cell
    return out


def _cov(z) -> dict:
    import numpy as np

    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    if not z.size:
        return {"n": 0}
    return {"n": int(z.size), "coverage95": round(float(np.mean(np.abs(z) <= 1.96)), 4),
            "z_robust_sd": round(float(1.4826 * np.median(np.abs(z - np.median(z)))), 3),
            "z_median": round(float(np.median(z)), 3), "abs_z_q95": round(float(np.quantile(np.abs(z), 0.95)), 3)}


def interval_coverage(rows: list[dict]) -> dict:
    """Coverage of the per-flight 95 % intervals against the truth sidecars, per quantity and simulator:
    absolute (t2w, THR_MDL_FAC, battery resistance) and as the trends use them (motor efficiency relative to the
    vehicle's baseline, with the change common to the motors removed; t2w moved to the median motor)."""
    import numpy as np

    from px4mix.fleet.trends import BASELINE_FLIGHTS, vehicle_series

    rows = [r for r in rows if not r.get("error")]
    truth = {r["sha256"]: flight_truth(r["path"]) for r in rows}
    z: dict[str, list] = {}
    width: dict[str, list] = {}

    def put(key, est, se, true, rel_to=None):
        if est is None or se is None or true is None or not np.isfinite(se) or se <= 0:
            return
        z.setdefault(key, []).append((est - true) / se)
        width.setdefault(key, []).append(2 * 1.96 * se / (abs(rel_to) if rel_to else 1.0))

    if not any(truth.values()):
        return {}
    for r in rows:
        t = truth[r["sha256"]]
        if not t:
            continue
        s = t["simulator"]
        put(f"t2w/{s}", r.get("t2w"), r.get("t2w_se"), t.get("t2w"), t.get("t2w"))
        put(f"thr_mdl_fac/{s}", r.get("thr_mdl_fac"), r.get("thr_mdl_fac_se"),
            t.get("thr_mdl_fac", r.get("thr_mdl_fac_param")))
        put(f"battery_resistance/{s}", r.get("r_int_ohm"), r.get("r_int_se"), t.get("r_int_ohm"), t.get("r_int_ohm"))
    by_v: dict[str, list] = {}
    for r in rows:
        if truth[r["sha256"]]:
            by_v.setdefault(r["vehicle_id"], []).append(r)
    for vid, vr in by_v.items():
        vr.sort(key=lambda r: (r["start_utc"], r["path"]))
        s = truth[vr[0]["sha256"]]["simulator"]
        ser = vehicle_series(vr)
        eta = np.array([truth[r["sha256"]]["eta"] for r in vr])
        L = np.log(eta)
        D = L - np.median(L[:BASELINE_FLIGHTS], axis=0)
        c = np.median(D, axis=1)
        rel = np.exp(D - c[:, None])
        for i in range(eta.shape[1]):
            x = ser.get(f"motor_efficiency[{i + 1}]")
            if x is None:
                continue
            for y, se, k in zip(x["y"], x["se"], x["idx"]):
                put(f"motor_efficiency_trend/{s}", y, se, rel[k, i], 1.0)
        x = ser.get("thrust_to_weight")
        t2w = np.array([truth[r["sha256"]].get("t2w", np.nan) for r in vr])
        t2w_med = t2w * np.exp(c) / np.mean(np.exp(D), axis=1)
        if x is not None:
            for y, se, k in zip(x["y"], x["se"], x["idx"]):
                put(f"thrust_to_weight_trend/{s}", y, se, t2w_med[k], t2w_med[k])
    return {k: {**_cov(v), "median_width95": float(np.median(width[k]))} for k, v in sorted(z.items())}


def cmd_intervals(a) -> None:
    from px4mix.fleet.store import read_rows

    rows = read_rows(Path(a.db) / "logs.parquet")
    res = interval_coverage(rows)
    _emit(Path(a.work), {"what": "interval_coverage", "db": a.db, "logs": len(rows), "coverage": res})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--out", required=True)
    g.add_argument("--vehicles", type=int, default=20)
    g.add_argument("--flights", type=int, default=50)
    g.add_argument("--seed", type=int, default=0)
    for name in ("throughput", "memory", "alerts"):
        q = sub.add_parser(name)
        q.add_argument("--fleet", required=True)
        q.add_argument("--work", required=True)
        if name == "throughput":
            q.add_argument("--n-scan", type=int, default=60)
            q.add_argument("--n-gap", type=int, default=6)
            q.add_argument("--n-boot", type=int, default=50)
            q.add_argument("--backends", default="pool,ray")
            q.add_argument("--workers", default="1,2")
            q.add_argument("--n-ident", type=int, default=0, help="also `fleet ident` on this many logs")
        if name == "alerts":
            q.add_argument("--db", default=None)
            q.add_argument("--manifest", default="manifest.csv")
            q.add_argument("--truth", default="fleet_truth.json")
        if name == "memory":
            q.add_argument("--sizes", default="100,1000")
    iv = sub.add_parser("intervals", help="coverage of the per-flight intervals against the truth sidecars")
    iv.add_argument("--db", required=True)
    iv.add_argument("--work", required=True)
    r = sub.add_parser("rotorpy")
    r.add_argument("--fleet", required=True)
    r.add_argument("--work", required=True)
    r.add_argument("--flights", type=int, default=14)
    r.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    {"generate": cmd_generate, "rotorpy": cmd_rotorpy, "throughput": cmd_throughput, "memory": cmd_memory, "alerts": cmd_alerts,
     "intervals": cmd_intervals}[a.cmd](a)


if __name__ == "__main__":
    main()
