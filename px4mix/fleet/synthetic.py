"""A generated fleet with known degradations (px4mix.sim), for the fleet checks and the benchmark.

Every vehicle is a PX4 SIH quad X with its own constant manufacturing spread (per-motor efficiency 0.97-1.00,
thrust scale +-3 %, a centre-of-mass offset of a few mm). Every flight has a battery (internal-resistance sag),
light wind, a random start charge. Degradations, by vehicle kind, from the onset flight k0 on (flight k, 0-based):
  motor_wear      motor m's efficiency eta_m = 1 - rate (k - k0) / 10 (rate 0.01-0.02: 1-2 % per 10 flights)
  battery_aging   the pack's internal resistance R = R0 (1 + growth (k - k0)) (growth 2-4 % of R0 per flight)
  frame_rebuild   the mass steps up by ``mass_step`` (a fraction of the take-off mass) at k0 and stays
  healthy         none
Writes ``DIR/<vehicle>/flight_NNN.ulg`` (ULog info ``sys_uuid`` = vehicle id, mtime = start time), truth
sidecars, ``DIR/manifest.csv`` (path, vehicle_id, start_utc) and ``DIR/fleet_truth.json``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError
from px4mix.io import atomic_write_text

log = logging.getLogger(__name__)

KINDS = ("healthy", "motor_wear", "battery_aging", "frame_rebuild")
EPOCH = datetime(2026, 3, 2, 8, 0, tzinfo=timezone.utc)

# ~31 s flight: take-off, a hover, thrust doublets and a climb (current steps: the battery's resistance), short
# waypoint legs, a second hover, landing. Hovers carry the torque balance the motor efficiencies come from.
FLEET_MISSION = (
    {"type": "takeoff", "height_m": 2.0, "duration_s": 3.0},
    {"type": "hover", "duration_s": 5.0},
    {"type": "doublet", "axis": "thrust", "amplitude": 0.12, "period_s": 1.0, "repeats": 2, "pause_s": 1.0},
    {"type": "waypoints", "points": [[3.0, 0.0, 4.0], [3.0, 3.0, 3.0], [0.0, 0.0, 2.0]], "speed_mps": 2.5,
     "pause_s": 0.5},
    {"type": "hover", "duration_s": 5.0},
    {"type": "land", "speed_mps": 0.8},
)

# ~19 s: the same elements, shorter (the tests' fleet)
SHORT_MISSION = (
    {"type": "takeoff", "height_m": 2.0, "duration_s": 2.5},
    {"type": "hover", "duration_s": 4.5},
    {"type": "doublet", "axis": "thrust", "amplitude": 0.12, "period_s": 1.0, "repeats": 1, "pause_s": 0.5},
    {"type": "hover", "duration_s": 4.5},
    {"type": "land", "speed_mps": 1.0},
)


@dataclass(frozen=True)
class VehicleSpec:
    vehicle_id: str
    kind: str = "healthy"
    motor: int | None = None  # motor_wear: PX4's 1-based Motor N (as motor_weak:motor= and the alerts)
    onset_flight: int | None = None  # 0-based flight index where the degradation starts
    rate: float = 0.0  # motor_wear: efficiency lost per 10 flights; battery_aging: R growth per flight (of R0);
    #                    frame_rebuild: mass step (fraction of the take-off mass)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f"vehicle {self.vehicle_id}: kind '{self.kind}' not one of {', '.join(KINDS)}")
        if self.kind != "healthy" and self.onset_flight is None:
            raise ConfigError(f"vehicle {self.vehicle_id}: a {self.kind} vehicle needs an onset flight")


@dataclass(frozen=True)
class FleetSpec:
    vehicles: tuple[VehicleSpec, ...]
    n_flights: int = 50
    seed: int = 0
    r_cell_ohm: float = 0.012  # ohm per cell of a new pack (4S -> 0.048 ohm)
    mission: tuple = field(default=FLEET_MISSION)


def default_fleet(n_vehicles: int = 20, n_flights: int = 50, seed: int = 0) -> FleetSpec:
    """``n_vehicles`` vehicles: every 5th from the 2nd on wears a motor, every 5th from the 3rd ages its battery,
    the 4th is rebuilt heavier; the rest are healthy. Onsets and rates drawn from ``seed``."""
    rng = np.random.default_rng([seed, 14])
    out = []
    for v in range(n_vehicles):
        vid = f"veh{v:03d}"
        k0 = int(rng.integers(n_flights // 4, n_flights // 2 + 1))
        motor, rate = int(rng.integers(1, 5)), float(rng.uniform(0.01, 0.02))
        if v % 5 == 1:
            out.append(VehicleSpec(vid, "motor_wear", motor, k0, rate))
        elif v % 5 == 2:
            out.append(VehicleSpec(vid, "battery_aging", None, k0, float(rng.uniform(0.02, 0.04))))
        elif v == 3:
            out.append(VehicleSpec(vid, "frame_rebuild", None, k0, 0.12))
        else:
            out.append(VehicleSpec(vid, "healthy"))
    return FleetSpec(tuple(out), n_flights, seed)


@dataclass(frozen=True)
class FlightPlan:
    vehicle_id: str
    flight: int
    seed: int
    start_utc: str
    effects: tuple[dict, ...]  # (name, params) dicts for make_effect
    path: str  # relative to the fleet dir


def plan_fleet(spec: FleetSpec) -> list[FlightPlan]:
    plans = []
    for vi, v in enumerate(spec.vehicles):
        rng = np.random.default_rng([spec.seed, vi, 1])
        base = [{"name": "motor_weak", "motor": m, "eta": float(rng.uniform(0.97, 1.0))} for m in range(1, 5)]
        base.append({"name": "thrust_scale", "eps": float(rng.uniform(-0.03, 0.03))})
        base.append({"name": "com_offset", "x": float(rng.uniform(-0.005, 0.005)),
                     "y": float(rng.uniform(-0.005, 0.005))})
        t = EPOCH + timedelta(hours=3 * vi)
        for k in range(spec.n_flights):
            frng = np.random.default_rng([spec.seed, vi, 2, k])
            t += timedelta(hours=float(frng.uniform(6, 42)))
            effs = [dict(e) for e in base]
            r_cell = spec.r_cell_ohm
            if v.kind == "battery_aging" and k > v.onset_flight:
                r_cell *= 1.0 + v.rate * (k - v.onset_flight)
            effs.append({"name": "battery_sag", "soc0": float(frng.uniform(0.85, 1.0)), "r_cell_ohm": r_cell})
            effs.append({"name": "wind", "speed": float(frng.uniform(0.0, 2.5)), "heading_deg": float(frng.uniform(0, 360)),
                         "gust_sigma": 0.3})
            if v.kind == "motor_wear" and k > v.onset_flight:
                effs.append({"name": "motor_weak", "motor": v.motor, "eta": 1.0 - v.rate * (k - v.onset_flight) / 10})
            if v.kind == "frame_rebuild" and k >= v.onset_flight:
                effs.append({"name": "payload_drop", "mass_kg": v.rate * _MASS_KG, "drop_s": 1e9})
            seed = int(np.random.default_rng([spec.seed, vi, 3, k]).integers(2**31))
            plans.append(FlightPlan(v.vehicle_id, k, seed, t.strftime("%Y-%m-%dT%H:%M:%SZ"), tuple(effs),
                                    f"{v.vehicle_id}/flight_{k:03d}.ulg"))
    return plans


_MASS_KG = 1.0  # SIH_MASS of the sih_quadx preset (checked in _scenario)


def _scenario(mission):
    from px4mix.sim.scenario import scenario_from_dict

    sc = scenario_from_dict({"name": "fleet_flight", "vehicle": "sih_quadx", "mission": [dict(m) for m in mission]})
    if abs(sc.vehicle.mass_kg - _MASS_KG) > 1e-9:
        raise ConfigError(f"fleet generator: sih_quadx mass {sc.vehicle.mass_kg} kg, expected {_MASS_KG}")
    return sc


def simulate_chunk(arg) -> list[dict]:
    """Task: simulate a chunk of flights of one mission (vectorised) and write their ULogs. ``arg`` =
    (out_dir, mission, [FlightPlan, ...]). Returns one small dict per flight."""
    from px4mix.logs.px4.ulog_writer import write_px4_ulog
    from px4mix.logs.sidecar import write_truth_sidecar
    from px4mix.sim.effects import make_effect
    from px4mix.sim.recorder import build_flightlog
    from px4mix.sim.simulator import simulate_batch

    out_dir, mission, plans = arg
    sc = _scenario(mission)
    effs = [[make_effect(e["name"], {k: v for k, v in e.items() if k != "name"}) for e in p.effects] for p in plans]
    res = simulate_batch(sc, effs, [p.seed for p in plans])
    rows = []
    for b, p in enumerate(plans):
        one = res.vehicle(b)
        fl = build_flightlog(one, seed=p.seed)
        path = Path(out_dir) / p.path
        path.parent.mkdir(parents=True, exist_ok=True)
        write_px4_ulog(path, fl, dict(sc.vehicle.params), rates_hz=dict(sc.log_rates_hz),
                       info={"sys_name": "px4mix.sim", "ver_hw": "SIM", "sys_uuid": p.vehicle_id})
        write_truth_sidecar(path, {**one.truth, "vehicle_id": p.vehicle_id, "flight": p.flight})
        ts = datetime.strptime(p.start_utc, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc).timestamp()
        os.utime(path, (ts, ts))
        rows.append({"path": p.path, "vehicle_id": p.vehicle_id, "flight": p.flight})
    return rows


def generate_fleet(spec: FleetSpec, out_dir: str | Path, *, exec_cfg=None, chunk: int = 25, progress=None) -> dict:
    """Simulate and write the whole fleet; returns the truth document (also written to fleet_truth.json)."""
    from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plans = plan_fleet(spec)
    chunks = [(str(out_dir), spec.mission, plans[i:i + chunk]) for i in range(0, len(plans), chunk)]
    for _, r in run_tasks(simulate_chunk, chunks, exec_cfg or ExecConfig(), progress=progress):
        if isinstance(r, TaskFailure):
            raise RuntimeError(f"fleet generator: a simulation chunk failed: {r}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["path", "vehicle_id", "start_utc"])
    for p in plans:
        w.writerow([p.path, p.vehicle_id, p.start_utc])
    atomic_write_text(out_dir / "manifest.csv", buf.getvalue())
    truth = {"n_flights": spec.n_flights, "seed": spec.seed, "vehicles": [asdict(v) for v in spec.vehicles],
             "expected_alerts": expected_alerts(spec)}
    atomic_write_text(out_dir / "fleet_truth.json", json.dumps(truth, indent=1))
    return truth


def expected_alerts(spec: FleetSpec) -> list[dict]:
    """The alerts a correct fleet report raises: (vehicle, kind, motor, onset flight)."""
    kind_of = {"motor_wear": "motor_efficiency", "battery_aging": "battery_resistance",
               "frame_rebuild": "thrust_to_weight"}
    return [{"vehicle_id": v.vehicle_id, "kind": kind_of[v.kind], "motor": v.motor, "onset_flight": v.onset_flight}
            for v in spec.vehicles if v.kind != "healthy"]
