"""`px4mix serve` (SITL-style MAVLink vehicle on loopback) and `px4mix loopback-test` (exported C in the loop)."""

from __future__ import annotations

import json


def register(sub) -> None:
    from px4mix.mavlink.server import API_LOCAL_PORT, API_REMOTE_PORT, GCS_LOCAL_PORT, GCS_REMOTE_PORT

    p = sub.add_parser("serve", help="serve the simulated vehicle over MAVLink (UDP, PX4 SITL ports, 127.0.0.1)")
    p.add_argument("--vehicle", default="sih_quadx", help="preset (sih_quadx, quad500) or .params/.toml/.ulg file")
    p.add_argument("--mixer", nargs="+", default=["px4"], metavar="KIND [DIR]",
                   help="px4 (default), 'model DIR' (fitted artifact) or 'c EXPORT_DIR' (exported C via ctypes)")
    p.add_argument("--effects", default="", help="e.g. ground_effect,wind:speed=5 (px4mix.sim effects)")
    clk = p.add_mutually_exclusive_group()
    clk.add_argument("--realtime", action="store_true", help="real-time clock with deadline statistics (default)")
    clk.add_argument("--speed", type=float, help="accelerated lockstep at N x real time (0: as fast as possible)")
    p.add_argument("--bind", default="127.0.0.1", help="local address to bind (default 127.0.0.1)")
    p.add_argument("--remote", default="127.0.0.1", help="address the clients listen on (default 127.0.0.1)")
    p.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --bind/--remote address")
    p.add_argument("--api-port", type=int, default=API_REMOTE_PORT, help=f"API/offboard client port ({API_REMOTE_PORT})")
    p.add_argument("--gcs-port", type=int, default=GCS_REMOTE_PORT, help=f"ground station port ({GCS_REMOTE_PORT}; 0 = none)")
    p.add_argument("--api-local-port", type=int, default=API_LOCAL_PORT, help=f"local API link port ({API_LOCAL_PORT})")
    p.add_argument("--gcs-local-port", type=int, default=GCS_LOCAL_PORT, help=f"local GCS link port ({GCS_LOCAL_PORT})")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--record", metavar="DIR", help="write session.tlog, session.ulg (+ truth sidecar) to DIR")
    key = p.add_mutually_exclusive_group()
    key.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (64 hex chars or 32 bytes)")
    key.add_argument("--signing-passphrase", help="MAVLink 2 signing key as SHA-256 of a passphrase")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="real time: run the loop with Linux SCHED_FIFO priority N (1..99, needs the privilege)")
    p.set_defaults(func=run_serve)

    q = sub.add_parser("loopback-test", help="fly the standard mission with PX4's mixer, the float model and the "
                                             "exported C over MAVLink; pass/fail against tolerances")
    q.add_argument("export_dir", metavar="EXPORT_DIR")
    q.add_argument("--mission", default="standard", help="standard, short, or a TOML file of mission fields")
    q.add_argument("--vehicle", help="vehicle (default: the model's vehicle if it is a preset, else sih_quadx)")
    q.add_argument("--effects", default="ground_effect", help="simulator effects during the runs (default ground_effect)")
    q.add_argument("--out", metavar="DIR", help="write loopback_report.json and one ULog per run")
    q.add_argument("--json", action="store_true", help="print the report as JSON")
    from px4mix.mavlink.loopback import Tolerances

    for name in Tolerances.__dataclass_fields__:
        q.add_argument(f"--tol-{name.replace('_', '-')}", type=float, dest=f"tol_{name}",
                       help=f"tolerance {name} (default {getattr(Tolerances(), name)})")
    q.set_defaults(func=run_loopback_test)


def run_serve(args) -> int:
    from px4mix.mavlink.server import LinkConfig, SessionOptions, serve_session
    from px4mix.mavlink.signing import key_from_passphrase, load_key

    key = load_key(args.signing_key) if args.signing_key else (
        key_from_passphrase(args.signing_passphrase) if args.signing_passphrase else None)
    links = LinkConfig(bind_addr=args.bind, api_port=args.api_port, gcs_port=args.gcs_port,
                       api_local_port=args.api_local_port, gcs_local_port=args.gcs_local_port,
                       remote_addr=args.remote, allow_non_loopback=args.allow_remote)
    opts = SessionOptions(vehicle=args.vehicle, mixer=tuple(args.mixer), effects=args.effects,
                          realtime=args.speed is None, speed=args.speed, links=links, duration_s=args.duration,
                          record_dir=args.record, signing_key=key, seed=args.seed, rt_priority=args.rt_priority)
    report = serve_session(opts, announce=lambda line: print(line, flush=True))
    print(report.summary())
    return 0


def run_loopback_test(args) -> int:
    from px4mix.errors import VerificationError
    from px4mix.mavlink.loopback import Tolerances, format_report, run_loopback
    from px4mix.mavlink.loopback_mission import load_mission
    from px4mix.sim.effects import parse_effects
    from px4mix.vehicle import load_vehicle

    tol = Tolerances(**{k: getattr(args, f"tol_{k}") for k in Tolerances.__dataclass_fields__
                        if getattr(args, f"tol_{k}") is not None})
    report = run_loopback(args.export_dir, mission=load_mission(args.mission),
                          vehicle=load_vehicle(args.vehicle) if args.vehicle else None,
                          effects=parse_effects(args.effects) if args.effects else [], tolerances=tol,
                          out_dir=args.out)
    print(json.dumps(report.to_json(), indent=1) if args.json else format_report(report))
    if not report.passed:
        failed = [k for k, ok in report.checks.items() if not ok]
        raise VerificationError(f"{len(failed)} loopback check(s) failed: {'; '.join(failed)}")
    return 0
