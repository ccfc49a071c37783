"""`px4mix ident LOG...`: identify attitude dynamics (ARX, ARMAX, NARX) per axis, validated on held-out data (issue 16).

Heavy packages (scipy, sysidentpy, control, matplotlib) are imported inside ``run``.
"""

from __future__ import annotations

import json
import sys

from px4mix.commands import add_mapping_option

MODEL_CHOICES = {"arx": ("arx",), "armax": ("armax",), "narx": ("narx_poly", "narx_net"),
                 "all": ("arx", "armax", "narx_poly", "narx_net")}


def register(sub) -> None:
    p = sub.add_parser("ident", help="identify attitude dynamics (ARX, ARMAX, NARX) from logs; --against locates the "
                       "sim-to-real gap in the dynamics")
    p.add_argument("logs", nargs="+", metavar="LOG", help="flight log(s): ULog, tlog, DataFlash, CSV")
    p.add_argument("--axis", default="all", choices=["roll", "pitch", "yaw", "all"])
    p.add_argument("--model", default="all", choices=list(MODEL_CHOICES))
    p.add_argument("--loop", default="rate", choices=["rate", "attitude"],
                   help="rate: torque setpoint -> body rate (the plant; default); attitude: attitude setpoint -> "
                   "attitude (the closed loop, ULog only)")
    p.add_argument("--split", default="segment", choices=["segment", "flight"],
                   help="held-out data: blocks of every flight (default) or whole flights (needs >= 2 logs)")
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ",
                   help="sample rate of the black-box models (default 50 Hz, anti-alias filtered); the physical "
                   "rate-plant fit uses the source rate up to 250 Hz")
    p.add_argument("--offset", default="auto", choices=["auto", "on", "off"],
                   help="constant input disturbance term: auto fits without and with it and keeps it if it helps")
    p.add_argument("--no-intervals", action="store_true", help="skip the jackknife intervals (faster)")
    p.add_argument("--against", metavar="SIM_LOG_OR_VEHICLE",
                   help="also identify a simulator log, or replay LOG in the simulator with this vehicle "
                   "(preset, .params, .toml, .ulg, or 'log' for the log's own parameters), and report differences")
    p.add_argument("--out", metavar="DIR", help="write ident.json, plots and report.html here")
    p.add_argument("--params", metavar="FILE", help="write suggested rate-loop gains as a QGroundControl .params "
                   "snippet (never applied)")
    p.add_argument("--json", action="store_true", help="print the result JSON on stdout instead of the summary")
    add_mapping_option(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="processes for the axes: 0 = one per core (default), 1 = serial; same result either way")
    p.set_defaults(func=run)


def _fmt(v, spec=".1f"):
    return "   -  " if v is None else format(v, spec)


def _summary(result: dict) -> list[str]:
    lines = [f"loop {result['loop']}, black-box models at {result['rate_hz']:g} Hz, split {result['split']['method']}"]
    for ax, a in result["axes"].items():
        if "error" in a:
            lines.append(f"{ax:<6} not identified: {a['error']}")
            continue
        lines.append(f"{ax:<6} best {a['best']}  (fit %: held-out one-step / held-out free-run / train free-run)")
        for name, m in a["models"].items():
            f = m["fit_percent"]
            extra = ""
            if m.get("orders") and "na" in m["orders"]:
                o = m["orders"]
                extra = f"na {o['na']} nb {o['nb']} nk {o['nk']}" + (f" nc {o['nc']}" if o.get("nc") else "")
            if m.get("input_offset") is not None:
                extra += f"  offset {m['input_offset']:+.4f}"
            lines.append(f"   {name:<10} {_fmt(f['heldout_one_step'], '6.1f')} / {_fmt(f['heldout_free_run'], '7.1f')}"
                         f" / {_fmt(f['train'], '7.1f')}  white {'ok' if m['whiteness_ok'] else 'no'}  "
                         f"r_ue {'ok' if m['independence_ok'] else 'no'}  {extra}")
        p = a.get("physical")
        if p and "error" not in p:
            ci = p.get("intervals", {})

            def iv(k, scale=1.0, spec=".3g"):
                c = ci.get(k)
                if not c or None in c["ci95"]:
                    return ""
                return f" [{c['ci95'][0] * scale:{spec}}, {c['ci95'][1] * scale:{spec}}]"
            inertia = p.get("inertia_kgm2")
            lines.append(f"   physical ({p['rate_hz']:g} Hz): K {p['K']:.4g}{iv('K')} rad/s^2/unit, tau "
                         f"{p['tau_s'] * 1e3:.1f}{iv('tau_s', 1e3)} ms, delay {p['delay_s'] * 1e3:.1f}"
                         f"{iv('delay_s', 1e3)} ms, inertia {_fmt(inertia, '.4g')}{iv('inertia_kgm2')} kg m^2, "
                         f"offset {p['input_offset']:+.4f}" + (
                             f"  (unresolved: {', '.join(k for k, v in p['resolved'].items() if not v)}; delay + tau "
                             f"= {p['effective_lag_s'] * 1e3:.1f} ms)" if not all(p.get('resolved', {}).values())
                             else ""))
    return lines


def run(args) -> int:
    from px4mix.errors import ConfigError
    from px4mix.ident.data import AXES, Loop, Split
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.io import atomic_write_text
    from px4mix.logs import read_log

    if args.workers < 0:
        raise ConfigError(f"--workers {args.workers}: must be >= 0 (0 = one per core)")
    if not (1.0 <= args.rate <= 1000.0):
        raise ConfigError(f"--rate {args.rate}: must be within 1..1000 Hz")
    cfg = IdentConfig(axes=AXES if args.axis == "all" else (args.axis,), models=MODEL_CHOICES[args.model],
                      loop=Loop(args.loop), split=Split(args.split), rate_hz=args.rate,
                      intervals=not args.no_intervals, offset=args.offset, seed=args.seed,
                      workers=args.workers)
    from px4mix.ident.parallel import n_tasks, read_beside_imports

    # a parallel run reads the logs in a forked child while this process imports ident's heavy modules
    logs = read_beside_imports(
        lambda: [read_log(p, mapping=args.mapping) if args.mapping else read_log(p) for p in args.logs],
        cfg.workers, n_tasks(cfg))
    keep = {} if args.out else None
    result = identify(logs, cfg, keep=keep)
    comparison = None
    if args.against:
        from px4mix.ident.against import compare_against

        comparison = compare_against(logs, args.against, cfg, out_dir=args.out)
        result["against"] = comparison
    if args.params:
        from px4mix.ident.gains import suggest_gains, write_params_snippet

        sugg = suggest_gains(result, logs[0])
        write_params_snippet(args.params, sugg)
        result["suggested_gains"] = sugg
    if args.out:
        from pathlib import Path

        from px4mix.ident.report import write_report

        out = Path(args.out)
        atomic_write_text(out / "ident.json", json.dumps(result, indent=1))
        write_report(result, out, keep)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    for line in _summary(result):
        print(line)
    if comparison:
        from px4mix.ident.against import summary_lines

        for line in summary_lines(comparison):
            print(line)
    if args.out:
        print(f"report        {args.out}/report.html", file=sys.stdout)
    return 0
