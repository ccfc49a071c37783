"""`px4mix fleet scan|gap|fit|ident|report|generate`: many logs of many vehicles, per-vehicle trends and alerts."""

from __future__ import annotations

import json
import sys

EXIT_ALERT = 7  # --fail-on-alert: the fleet check failed (README exit code 7: a verification check failed)


def _exec_args(p) -> None:
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                   help="run the tasks on a Ray cluster: 'auto' (a running cluster, else a local one) or its address "
                   "(needs the extra px4mix[fleet]); same results as the process pool")
    p.add_argument("--retries", type=int, default=2, help="retries of a task whose worker died (default 2)")
    p.add_argument("--task-memory-mb", type=int, default=4096, help="memory bound per task in MB (default 4096)")


def register(sub) -> None:
    p = sub.add_parser("fleet", help="fleet scale: scan thousands of logs, per-vehicle trends, alerts, HTML report")
    fs = p.add_subparsers(dest="fleet_command", metavar="SUBCOMMAND")

    s = fs.add_parser("scan", help="one row per log in FLEET_DIR/logs.parquet (incremental by sha256)")
    s.add_argument("source", metavar="DIR|MANIFEST", help="folder of logs, or a CSV manifest (path, vehicle_id, "
                   "start_utc, airframe, mapping: vehicle_id, start_utc and airframe override what the log says; "
                   "mapping is that log's CSV column map)")
    s.add_argument("--db", required=True, metavar="FLEET_DIR")
    s.add_argument("--rescan", action="store_true", help="rescan unchanged files too")
    s.add_argument("--mapping", default=None, metavar="TOML",
                   help="column mapping for the CSV/text logs the manifest gives none: a TOML file or a bundled name "
                   "(e.g. acsl); stored with each log, so fleet gap/fit/ident read it the same way (a changed "
                   "mapping rescans)")
    _exec_args(s)
    s.set_defaults(func=run_scan)

    g = fs.add_parser("gap", help="diagnose the sim-to-real gap of every log -> FLEET_DIR/gap.parquet")
    g.add_argument("--db", required=True, metavar="FLEET_DIR")
    g.add_argument("--vehicle", default=None, metavar="ID")
    g.add_argument("--n-boot", type=int, default=100, help="bootstrap resamples per log (default 100)")
    g.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N logs (by vehicle, time)")
    _exec_args(g)
    g.set_defaults(func=run_gap)

    f = fs.add_parser("fit", help="identify each vehicle's thrust curve across its flights -> FLEET_DIR/fit.parquet")
    f.add_argument("--db", required=True, metavar="FLEET_DIR")
    f.add_argument("--vehicle", default=None, metavar="ID")
    f.add_argument("--max-logs", type=int, default=20, help="most recent fit-capable logs per vehicle (default 20)")
    _exec_args(f)
    f.set_defaults(func=run_fit)

    i = fs.add_parser("ident", help="identify every log's attitude dynamics (px4mix ident: rate-loop delay, "
                      "inertia, bandwidth per axis) -> FLEET_DIR/ident.parquet")
    i.add_argument("--db", required=True, metavar="FLEET_DIR")
    i.add_argument("--vehicle", default=None, metavar="ID")
    i.add_argument("--axis", default="all", choices=["roll", "pitch", "yaw", "all"])
    i.add_argument("--model", default="arx", choices=["arx", "armax", "all"],
                   help="black-box models per axis (default arx; its bandwidth is trended)")
    i.add_argument("--no-intervals", action="store_true", help="skip ident's jackknife intervals (faster)")
    i.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N logs (by vehicle, time)")
    _exec_args(i)
    i.set_defaults(func=run_ident)

    r = fs.add_parser("report", help="trends, change tests, alerts -> FLEET_DIR/report.html + alerts.json")
    r.add_argument("--db", required=True, metavar="FLEET_DIR")
    r.add_argument("--false-alarm", type=float, default=0.01, metavar="P",
                   help="chance of any alert in a fleet where nothing changed (default 0.01)")
    r.add_argument("--fail-on-alert", action="store_true", help=f"exit {EXIT_ALERT} if any alert is raised")
    r.add_argument("--alert-on-ident", action="store_true",
                   help="let fleet ident's series (lag, delay, inertia, bandwidth) raise alerts too (default: trended "
                   "and tested, monitor only)")
    r.set_defaults(func=run_report)

    gen = fs.add_parser("generate", help="simulate a fleet with known degradations (for checks and benchmarks)")
    gen.add_argument("--out", required=True, metavar="DIR")
    gen.add_argument("--vehicles", type=int, default=20)
    gen.add_argument("--flights", type=int, default=50)
    gen.add_argument("--seed", type=int, default=0)
    _exec_args(gen)
    gen.set_defaults(func=run_generate)
    p.set_defaults(func=lambda args: (p.print_help(sys.stderr), 2)[1])


def _exec_cfg(args):
    from px4mix.fleet.execute import ExecConfig

    return ExecConfig(workers=args.workers, ray=args.ray, retries=args.retries, task_memory_mb=args.task_memory_mb)


def _with_progress(desc: str, work):
    """work(progress) under a progress bar on stderr (progress(done, total)), closed however it ends."""
    from tqdm import tqdm

    bar = tqdm(total=0, desc=desc, file=sys.stderr, disable=not sys.stderr.isatty(), leave=False)

    def update(done, total):
        bar.total = total
        bar.update(done - bar.n)
    try:
        return work(update)
    finally:
        bar.close()


def _print_stored(label: str, res: dict, done: str) -> None:
    """The two summary lines of a per-log (or per-vehicle) fleet analysis."""
    print(f"{label:<14}{res['run']} {done} ({res['skipped_unchanged']} unchanged skipped, "
          f"{res['errors']} failed) in {res['wall_s']:.1f} s")
    print(f"store         {res['table']} ({res['rows']} rows)")


def run_scan(args) -> int:
    from px4mix.fleet.scan import scan_fleet

    res = _with_progress("fleet scan", lambda upd: scan_fleet(args.source, args.db, exec_cfg=_exec_cfg(args),
                                                              rescan=args.rescan, progress=upd,
                                                              mapping=args.mapping))
    print(f"scanned       {res['scanned']} logs ({res['skipped_unchanged']} unchanged skipped, {res['duplicates']} "
          f"duplicates, {res['errors']} failed) in {res['wall_s']:.1f} s on {res['workers']} {res['backend']} workers")
    print(f"store         {res['db']}/logs.parquet ({res['rows']} rows)")
    return 0


def run_gap(args) -> int:
    from px4mix.fleet.analyses import GapParams, fleet_gap

    res = _with_progress("fleet gap", lambda upd: fleet_gap(
        args.db, vehicle=args.vehicle, params=GapParams(n_boot=args.n_boot), exec_cfg=_exec_cfg(args),
        limit=args.limit, progress=upd))
    _print_stored("gap", res, "logs diagnosed")
    return 0


def run_fit(args) -> int:
    from px4mix.fleet.analyses import FitParams, fleet_fit

    res = fleet_fit(args.db, vehicle=args.vehicle, params=FitParams(max_logs=args.max_logs), exec_cfg=_exec_cfg(args))
    _print_stored("fit", res, "vehicles fitted")
    return 0


def run_ident(args) -> int:
    from px4mix.fleet.ident import AXES, IdentParams, fleet_ident

    models = {"arx": ("arx",), "armax": ("armax",), "all": ("arx", "armax", "narx_poly", "narx_net")}[args.model]
    params = IdentParams(axes=AXES if args.axis == "all" else (args.axis,), models=models,
                         intervals=not args.no_intervals)
    res = _with_progress("fleet ident", lambda upd: fleet_ident(
        args.db, vehicle=args.vehicle, params=params, exec_cfg=_exec_cfg(args), limit=args.limit, progress=upd))
    _print_stored("ident", res, "logs identified")
    return 0


def run_report(args) -> int:
    from px4mix.fleet.analyses import gap_sizes
    from px4mix.fleet.ident import ident_by_sha
    from px4mix.fleet.report import evidence_text, write_report
    from px4mix.fleet.store import fleet_dir, read_rows
    from px4mix.fleet.trends import TrendConfig, fleet_trends

    fdir = fleet_dir(args.db)
    rows = read_rows(fdir / "logs.parquet")
    cfg = TrendConfig(family_false_alarm=args.false_alarm)
    if args.alert_on_ident:
        from dataclasses import replace

        from px4mix.fleet.trends import IDENT_SERIES

        cfg = replace(cfg, alert_kinds=cfg.alert_kinds | {k for k, _, _ in IDENT_SERIES})
    trends = fleet_trends(rows, cfg, gap_by_sha=gap_sizes(fdir),
                          ident_by_sha=ident_by_sha(fdir))
    paths = write_report(fdir, rows, trends)
    for a in trends["alerts"]:
        motor = "" if a["motor"] is None else f" motor {a['motor']}"
        print(f"ALERT         {a['vehicle_id']} {a['kind']}{motor}: {evidence_text(a)}")
    print(f"vehicles      {len(trends['vehicles'])}, {len(trends['alerts'])} alert(s)")
    print(f"report        {paths['report']}")
    print(f"alerts        {paths['alerts']}")
    return EXIT_ALERT if args.fail_on_alert and trends["alerts"] else 0


def run_generate(args) -> int:
    from px4mix.fleet.synthetic import default_fleet, generate_fleet

    truth = _with_progress("fleet generate", lambda upd: generate_fleet(
        default_fleet(args.vehicles, args.flights, args.seed), args.out, exec_cfg=_exec_cfg(args), progress=upd))
    print(f"fleet         {args.vehicles} vehicles x {args.flights} flights in {args.out} (manifest.csv)")
    print(f"degradations  {json.dumps(truth['expected_alerts'])}")
    return 0
