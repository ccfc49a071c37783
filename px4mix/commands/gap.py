"""`px4mix gap LOG`: diagnose the sim-to-real gap of a log (issue 7)."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("gap", help="diagnose the sim-to-real gap: where, which unmodelled effects (a primary plus "
                       "secondaries, each with its share), how far it shrinks; motors are PX4's 1-based Motor N")
    p.add_argument("log", help="flight log (ULog, tlog, DataFlash, CSV)")
    p.add_argument("--vehicle", help="vehicle description: .params, .toml, .ulg or preset (default: the log's params)")
    p.add_argument("--json", dest="json_out", help="write the full result JSON here")
    p.add_argument("--report", help="write an HTML report with plots into this directory")
    p.add_argument("--boot", type=int, default=200, help="bootstrap resamples (default 200)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.set_defaults(func=run)


def _pct(x: float) -> str:
    """Shares span 1e-3 (a wind next to a weak motor's moment) to 1: two significant digits below 10 %."""
    return f"{100 * x:.2g} %" if abs(x) < 0.1 else f"{100 * x:.0f} %"


def run(args) -> int:
    from px4mix.errors import ConfigError
    from px4mix.gap.diagnose import diagnose_gap
    from px4mix.gap.report import write_report
    from px4mix.io import atomic_write_text
    from px4mix.logs import read_log

    if args.boot < 10:
        raise ConfigError(f"--boot must be >= 10, got {args.boot}")
    flog = read_log(args.log)
    keep = {} if args.report else None
    result = diagnose_gap(flog, args.vehicle, n_boot=args.boot, seed=args.seed, keep=keep)
    if args.json_out:
        atomic_write_text(args.json_out, json.dumps(result, indent=2))
    if args.report:
        write_report(result, args.report, keep)
    v = result["verdict"]
    print(f"verdict: {v['effect']}" + (f" (motor {v['motor']}, CA_ROTOR{v['rotor_index']})"
                                       if v.get("motor") is not None else "")
          + f"  confidence {v['confidence']:.2f}" + (f"  share of the gap {_pct(v['share'])}"
                                                     if v.get("share") is not None else ""))
    if v.get("summary"):
        print(f"  {v['effect']}: {v['summary']}")
    for a in v.get("also", []):
        print(f"  also {a['effect']}: {a['summary']}  (share of the gap {_pct(a['share'])}, "
              f"CI {_pct(a['share_ci'][0])}..{_pct(a['share_ci'][1])})")
    print(f"  {v.get('reason', '')}")
    if v.get("separating_manoeuvre"):
        print(f"  separate them with: {v['separating_manoeuvre']}")
    for e in result["effects"]:
        if e.get("heldout_reduction") is None:
            print(f"  {e['name']:<15} not testable: {e['reason']}")
        else:
            print(f"  {e['name']:<15} held-out {100 * e['heldout_reduction']:6.1f} %  sel {e['selection_freq']:.2f}"
                  f"  BIC w {e['bic_weight']:.2f}  {e['summary']}")
    s = result["shrink"]
    if s.get("before") is not None:
        print(f"shrink ({s['metric']}): {s['before']:.3g} -> {s['after']:.3g}  fraction {s['fraction']:.2f}"
              + (f"  with {s['effect']}: {s['fitted']}" if s.get("fitted") else ""))
        rep = s.get("replay")
        if rep and rep.get("windows"):
            vel = rep["vel_rmse_mps"]
            print(f"replay ({rep['windows']} x {rep['window_s']} s open loop): velocity RMSE {vel['before']:.3g} -> "
                  f"{vel['after']:.3g} m/s")
    conc = (result.get("where_detail") or {}).get("concentrated", [])
    if conc:
        print("gap concentrates in: " + "; ".join(conc[:5]))
    if v.get("supported") is False:  # outputs are written, but the data cannot support a verdict (exit code 5)
        from px4mix.errors import InsufficientDataError

        return InsufficientDataError.exit_code
    return 0
