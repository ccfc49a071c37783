"""`px4mix gap LOG...`: diagnose the sim-to-real gap of one or several logs of one vehicle (issues 7, 11)."""

from __future__ import annotations

import json
from pathlib import Path

from px4mix.commands import add_mapping_option

LOG_SUFFIXES = (".ulg", ".tlog", ".bin", ".log", ".csv")


def register(sub) -> None:
    p = sub.add_parser("gap", help="diagnose the sim-to-real gap: where, which unmodelled effects (a primary plus "
                       "secondaries, each with its share), how far it shrinks; motors are PX4's 1-based Motor N")
    p.add_argument("log", nargs="+", help="flight log(s) (ULog, tlog, DataFlash, CSV); several logs of one vehicle "
                   "share one nominal model (thrust curve, thrust-to-weight, drag identified once across them)")
    p.add_argument("--vehicle", help="vehicle description: .params, .toml or preset; or a reference flight log of "
                   "the same vehicle, on which the nominal model is identified (default: the log's own params)")
    p.add_argument("--json", dest="json_out", help="write the full result JSON here (a list for several logs)")
    p.add_argument("--report", help="write an HTML report with plots into this directory (one subdirectory per log "
                   "for several logs)")
    p.add_argument("--boot", type=int, default=200, help="bootstrap resamples (default 200)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--ident-evidence", action="store_true",
                   help="also identify the rate plant (as `px4mix ident`) and say whether its delay and motor lag "
                        "agree with the timing effects gap names (reported beside the verdict; a few s per log)")
    add_mapping_option(p)
    p.set_defaults(func=run)


def _pct(x: float) -> str:
    """Shares span 1e-3 (a wind next to a weak motor's moment) to 1: two significant digits below 10 %."""
    return f"{100 * x:.2g} %" if abs(x) < 0.1 else f"{100 * x:.0f} %"


def _print_result(result: dict, header: str | None = None) -> None:
    if header:
        print(header)
    v = result["verdict"]
    print(f"verdict: {v['effect']}" + (f" (motor {v['motor']}, CA_ROTOR{v['rotor_index']})"
                                       if v.get("motor") is not None else "")
          + f"  confidence {v['confidence']:.2f}" + (f"  share of the gap {_pct(v['share'])}"
                                                     if v.get("share") is not None else ""))
    if v.get("summary"):
        print(f"  {v['effect']}: {v['summary']}")
    for a in v.get("also", []):
        alt = f" (or {' / '.join(a['ambiguous_with'])}: not separable on this log)" if a.get("ambiguous_with") else ""
        conf = f"confidence {a['confidence']:.2f}, " if a.get("confidence") is not None else ""
        print(f"  also {a['effect']}{alt}: {a['summary']}  ({conf}share of the gap {_pct(a['share'])}, "
              f"CI {_pct(a['share_ci'][0])}..{_pct(a['share_ci'][1])})")
    print(f"  {v.get('reason', '')}")
    if v.get("separating_manoeuvre"):
        print(f"  separate them with: {v['separating_manoeuvre']}")
    nominal = result.get("nominal") or {}
    for i in nominal.get("nuisance", []):
        print(f"  nominal {i['name']}: {i['value']:.3g} +- {i['std']:.2g} (part of the nominal model, not an effect)")
    d = result.get("data") or {}
    if d.get("mode") == "averaged":
        print(f"  averaged data: motor outputs at {d['motor_rate_hz']:.1f} Hz; only quasi-static effects tested")
    if d.get("channels_left_out"):
        print(f"  channels left out: {', '.join(d['channels_left_out'])}")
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


def run(args) -> int:
    from px4mix.errors import ConfigError, InsufficientDataError
    from px4mix.gap.diagnose import diagnose_gap, identify_vehicle
    from px4mix.gap.report import write_report
    from px4mix.gap.segments import gap_plan
    from px4mix.io import atomic_write_text
    from px4mix.logs import read_log

    if args.boot < 10:
        raise ConfigError(f"--boot must be >= 10, got {args.boot}")
    flogs = [read_log(p, mapping=args.mapping) for p in args.log]
    vehicle, nominal = args.vehicle, None
    if vehicle and Path(vehicle).suffix.lower() in LOG_SUFFIXES and Path(vehicle).is_file():
        ref = read_log(vehicle, mapping=args.mapping)
        if gap_plan(ref).supported:  # a reference flight: the nominal model is identified on it
            nominal = identify_vehicle([ref])
            vehicle = None
    if nominal is None and len(flogs) > 1:
        try:
            nominal = identify_vehicle(flogs, vehicle)
        except InsufficientDataError:
            nominal = None  # each log says why on its own
    results = []
    for k, flog in enumerate(flogs):
        keep = {} if args.report else None
        r = diagnose_gap(flog, vehicle, n_boot=args.boot, seed=args.seed, keep=keep, nominal=nominal)
        if args.ident_evidence and r["verdict"].get("supported") is not False:
            from px4mix.gap.ident_evidence import timing_evidence

            try:
                r["ident_evidence"] = timing_evidence(flog, r)
            except InsufficientDataError as e:
                r["ident_evidence"] = {"error": str(e)}
        results.append(r)
        if args.report:
            out = args.report if len(flogs) == 1 else str(Path(args.report) / f"{k:02d}_{Path(flog.meta.path).stem}")
            write_report(r, out, keep)
        _print_result(r, header=f"== {flog.meta.path}" if len(flogs) > 1 else None)
        if "ident_evidence" in r:
            from px4mix.gap.ident_evidence import summary_lines

            ev = r["ident_evidence"]
            print("\n".join(summary_lines(ev)) if "error" not in ev else f"ident rate plant: {ev['error']}")
    if args.json_out:
        atomic_write_text(args.json_out, json.dumps(results[0] if len(results) == 1 else results, indent=2))
    if any(r["verdict"].get("supported") is False for r in results):
        return InsufficientDataError.exit_code  # outputs are written, but a log cannot support a verdict (exit 5)
    return 0
