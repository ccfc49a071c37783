"""`px4mix sim` (one simulated flight -> ULog + truth sidecar [+ tlog]) and `px4mix sim-batch` (many flights)."""

from __future__ import annotations

import sys
from pathlib import Path

from px4mix.commands import add_mapping_option
from px4mix.errors import ConfigError


def register(sub) -> None:
    p = sub.add_parser("sim", help="simulate a flight and write a PX4 ULog (+ truth sidecar, optional tlog)")
    p.add_argument("scenario", metavar="SCENARIO", nargs="?", help="bundled scenario name or scenario .toml")
    p.add_argument("--out", required=True, metavar="ULG", help="output ULog path (sidecar: <name>.truth.json)")
    p.add_argument("--effects", default="", help="extra effects, e.g. ground_effect,motor_weak:motor=2:eta=0.8,"
                   "wind:speed=5:start=10:end=20 (added to the scenario's own); motor_weak:motor=N is PX4's 1-based "
                   "Motor N (QGroundControl's Actuators page; CA_ROTOR{N-1})")
    p.add_argument("--no-scenario-effects", action="store_true", help="drop the effects the scenario lists")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="cut or extend the mission to S seconds")
    p.add_argument("--tlog", default=None, metavar="PATH", help="also write a MAVLink .tlog")
    p.add_argument("--mixer", default="px4", help="'px4' (PX4 allocation), a model artifact dir or an export dir")
    p.add_argument("--replay", metavar="LOG", help="fly LOG's own mission (setpoints, on its clock) instead of a "
                   "scenario; writes the ULog and an overlay report (<out>.replay/replay.html)")
    p.add_argument("--vehicle", help="with --replay: preset, .params, .toml or .ulg (default: the log's parameters)")
    add_mapping_option(p)
    p.set_defaults(func=run_sim)

    b = sub.add_parser("sim-batch", help="simulate many randomised flights across worker processes")
    b.add_argument("scenario", metavar="SCENARIO")
    b.add_argument("--n", type=int, default=8, help="number of flights (default 8)")
    b.add_argument("--out-dir", required=True, metavar="DIR", help="folder for flight_NNNN.ulg, sidecars, index.json")
    b.add_argument("--seed", type=int, default=0, help="seed of flight 0; flight i uses seed + i")
    b.add_argument("--effects", default="", help="effects every flight has (same syntax as sim)")
    b.add_argument("--no-randomize", action="store_true", help="do not add random effects")
    b.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    b.add_argument("--chunk", type=int, default=64,
                   help="at most this many flights vectorised together per worker task (default 64; larger "
                   "batches amortise numpy call overhead: ~3x the throughput of 8)")
    b.add_argument("--duration", type=float, default=None, metavar="S")
    b.add_argument("--ray", default=None, metavar="auto|ADDRESS", help="run the chunks on a Ray cluster (px4mix[fleet])")
    b.set_defaults(func=run_batch_cmd)


def _mixer(spec: str, vehicle):
    if spec == "px4":
        return None
    path = Path(spec)
    if not path.is_dir():
        raise ConfigError(f"--mixer {spec}: neither 'px4' nor a directory")
    if (path / "model.json").exists():
        from px4mix.models.mixer import ModelMixer

        return ModelMixer(path)
    from px4mix.export.ctypes_mixer import CMixer

    return CMixer(path)


def run_sim(args) -> int:
    if args.replay:
        return _run_replay(args)
    if args.mapping:
        raise ConfigError("--mapping goes with --replay LOG (a scenario reads no log)")
    if not args.scenario:
        raise ConfigError("sim needs a SCENARIO (or --replay LOG)")
    if args.vehicle:
        raise ConfigError("--vehicle goes with --replay (a scenario names its own vehicle)")
    from px4mix.sim.effects import check_effect_list, parse_effects
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import load_scenario
    from px4mix.sim.simulator import simulate

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f"--duration {args.duration}: must be > 0 s")
        sc = sc.with_duration(args.duration)
    effects = ([] if args.no_scenario_effects else list(sc.effects)) + parse_effects(args.effects)
    check_effect_list(effects, "--effects (with the scenario's)")
    mixer = _mixer(args.mixer, sc.vehicle)
    bar = _bar(f"sim {sc.name}")
    try:
        res = simulate(sc, mixer=mixer, seed=args.seed, effects=effects,
                       progress=(lambda f: bar.update(round(f * 100) - bar.n)) if bar else None)
    finally:
        if bar:
            bar.close()
    paths = write_outputs(res, args.out, tlog_path=args.tlog)
    import numpy as np

    tr = res.trace
    air = tr["contact"] < 0.5
    err = np.linalg.norm(tr["pos_ned_m"] - tr["pos_sp_ned_m"], axis=1)
    print(f"scenario      {sc.name} ({sc.vehicle.name}), seed {res.truth['seed']}, mixer {res.truth['mixer']}")
    print(f"effects       {', '.join(e.name.value for e in effects) or 'none'}")
    print(f"simulated     {res.stats['sim_s']:.1f} s in {res.wall_s:.1f} s ({res.stats['realtime_factor']:.1f}x real time)")
    print(f"in air        {float(air.mean() * res.stats['sim_s']):.1f} s, max tracking error "
          f"{float(err[air].max()) if air.any() else 0.0:.2f} m, landed and disarmed: {bool(tr['armed'][-1] < 0.5)}")
    for kind, path in paths.items():
        print(f"{kind:13s} {path}")
    return 0


def run_batch_cmd(args) -> int:
    from px4mix.sim.batch import run_batch
    from px4mix.sim.effects import parse_effects

    bar = _bar("sim-batch", total=args.n)
    index = run_batch(args.scenario, args.n, out_dir=args.out_dir, seed0=args.seed, effects=parse_effects(args.effects),
                      randomize=not args.no_randomize, workers=args.workers, chunk=args.chunk,
                      duration_s=args.duration, progress=(lambda k, n: bar.update(k - bar.n)) if bar else None,
                      ray=args.ray)
    if bar:
        bar.close()
    ok = sum(1 for r in index["flights"] if r.get("landed_disarmed"))
    print(f"flights       {index['n_flights']} of {index['scenario']} in {index['wall_s']:.1f} s "
          f"({index['vehicle_seconds_per_wall_second']:.1f} vehicle-s per s incl. log writing)")
    print(f"landed        {ok}/{index['n_flights']} landed and disarmed")
    print(f"index         {Path(args.out_dir) / 'index.json'}")
    return 0


def _bar(desc: str, total: int = 100):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not sys.stderr.isatty(), leave=False)


def _run_replay(args) -> int:
    """The body of `px4mix sim --replay LOG --out ULG [--vehicle V] [--effects ...] [--seed N]`."""
    import json

    from px4mix.io import atomic_write_text
    from px4mix.logs import read_log
    from px4mix.sim.effects import parse_effects
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.replay import overlay, overlay_stats, replay, write_replay_report
    from px4mix.vehicle import load_vehicle

    if args.scenario:
        raise ConfigError("give either a SCENARIO or --replay LOG, not both")
    real = read_log(args.replay, mapping=args.mapping)
    vehicle = load_vehicle(args.vehicle) if args.vehicle else None
    res, plan = replay(real, vehicle, seed=args.seed or 0, effects=parse_effects(args.effects))
    paths = write_outputs(res, args.out, tlog_path=args.tlog)
    rep_dir = Path(args.out).with_suffix(".replay")
    info = {"mission": plan.source, "vehicle": plan.scenario.vehicle.name, "takeoff_s": round(plan.takeoff_s, 2),
            "landing_s": round(plan.landing_s, 2), "notes": " / ".join(plan.notes)}
    page = write_replay_report(real, res.flightlog, rep_dir, info)
    stats = overlay_stats(overlay(real, res.flightlog))
    atomic_write_text(rep_dir / "replay.json", json.dumps({"info": info, "rms_real_minus_sim": stats}, indent=1))
    print(f"replayed      {args.replay} ({plan.source}), vehicle {plan.scenario.vehicle.name}, "
          f"{res.stats['sim_s']:.1f} s in {res.wall_s:.1f} s")
    if "position" in stats:
        print("position RMS  " + ", ".join(f"{k} {v:.2f} m" for k, v in stats["position"].items() if v is not None))
    if "euler" in stats:
        print("attitude RMS  " + ", ".join(f"{k} {v:.3f} rad" for k, v in stats["euler"].items() if v is not None))
    for kind, path in paths.items():
        print(f"{kind:13s} {path}")
    print(f"report        {page}")
    return 0
