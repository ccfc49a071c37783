"""`px4mix export` (model artifact -> fixed-point C + ONNX) and `px4mix verify` (bit-exactness, accuracy, cost)."""

from __future__ import annotations

import json
import sys

from px4mix.commands import add_mapping_option
from px4mix.errors import ConfigError, VerificationError


def register(sub) -> None:
    p = sub.add_parser("export", help="export a fitted mixer as fixed-point C (+ integer reference, ONNX)")
    p.add_argument("model_dir", metavar="MODEL_OR_FIT_DIR",
                   help="model artifact directory (model.json + weights.npz), or a `px4mix fit` output directory "
                        "(its recommended model is taken, and the command says which)")
    p.add_argument("--out", required=True, metavar="EXPORT_DIR", help="export directory (replaced atomically)")
    p.add_argument("--target", default="portable", choices=["portable", "cortex-m4", "cortex-m7"],
                   help="deployment target, recorded in export.json with its compiler flags; `verify` checks it "
                        "(portable: both Cortex-M targets). The C is the same for all.")
    p.add_argument("--calibration", help="calibration inputs: flight log(s) (.ulg/.bin/.tlog/.csv/.log or a directory) "
                   "or .npz with u (N,4) and x (N,n_features)", metavar="LOG_OR_NPZ")
    p.add_argument("--prefix", default="px4mix_mixer", help="C symbol prefix (a valid C identifier)")
    p.add_argument("--margin", type=float, default=0.25, help="range margin, fraction of the calibrated span (the wrench; and the state "
                   "features of a model without a stored training range: a model fitted since session 6 saturates "
                   "them at its model.json input_range, where the float model holds them)")
    p.add_argument("--vehicle", metavar="SPEC", help="vehicle (preset, .ulg, .params, .toml): setpoint -> wrench "
                   "matrix for the PX4 module")
    p.add_argument("--no-onnx", action="store_true", help="skip the ONNX export")
    add_mapping_option(p)
    p.set_defaults(func=run_export)

    v = sub.add_parser("verify", help="verify an export: host bit-exactness, accuracy, Cortex-M cost")
    v.add_argument("export_dir", metavar="EXPORT_DIR")
    v.add_argument("--json", action="store_true", help="print the full report as JSON")
    v.add_argument("--vectors", type=int, default=1_000_000, help="random host test vectors (default 1,000,000)")
    v.add_argument("--rate-hz", type=float, default=1000.0, help="control loop rate for %% CPU (default 1000)")
    v.add_argument("--cpu-mhz", type=float, default=168.0, help="target clock for %% CPU (default 168)")
    v.add_argument("--max-cpu", type=float, default=None, metavar="PCT", help="fail above this %% CPU (high estimate)")
    v.add_argument("--budget", type=float, default=0.1, metavar="PCT",
                   help="accuracy budget, %% of the command range (default 0.1)")
    v.add_argument("--targets", default="auto",
                   help="comma list of cortex-m4/cortex-m7, 'none', or 'auto' (the export's --target; both for portable)")
    v.set_defaults(func=run_verify)


def run_export(args) -> int:
    from px4mix.export import QuantOptions, export_model

    from px4mix.models.artifact import load_artifact, resolve_model_dir

    if not 0 <= args.margin <= 10:
        raise ConfigError(f"--margin {args.margin}: must be in [0, 10]")
    model_dir, which = resolve_model_dir(args.model_dir)
    if which:
        print(f"export: {which}")
    calibration = args.calibration
    if calibration is not None and args.mapping is not None:
        from px4mix.models.pipeline import dataset_inputs

        calibration = dataset_inputs([calibration], load_artifact(model_dir), vehicle=args.vehicle, mapping=args.mapping)
    info = export_model(model_dir, args.out, target=args.target, calibration=calibration,
                        prefix=args.prefix, opts=QuantOptions(margin=args.margin), onnx=not args.no_onnx,
                        vehicle=args.vehicle)
    plan = info.plan
    print(f"exported {plan.kind} mixer ({plan.n_motors} motors, {plan.n_x} features) to {info.directory}")
    print(f"  C: {', '.join(info.files)}; output Q{15 - plan.out_frac}.{plan.out_frac} in [{plan.out_lo:g}, {plan.out_hi:g}]")
    if plan.n_x and load_artifact(model_dir).meta.get("input_range"):
        print("  state features saturate at the model's training range (model.json input_range), as the float model")
    return 0


def run_verify(args) -> int:
    from px4mix.export.verify import VerifyOptions, verify

    if args.vectors < 1:
        raise ConfigError(f"--vectors {args.vectors}: must be >= 1")
    for name in ("rate_hz", "cpu_mhz"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be > 0")
    spec = args.targets.strip().lower()
    if spec == "auto":
        from px4mix.export import load_export

        tgt = load_export(args.export_dir).meta.get("target", "portable")
        targets = ("cortex-m4", "cortex-m7") if tgt == "portable" else (tgt,)
    else:
        targets = () if spec == "none" else tuple(t.strip() for t in spec.split(",") if t.strip())
    bad = [t for t in targets if t not in ("cortex-m4", "cortex-m7")]
    if bad:
        raise ConfigError(f"--targets: unknown {bad} (cortex-m4, cortex-m7 or none)")
    opts = VerifyOptions(n_vectors=args.vectors, budget_fraction=args.budget / 100, rate_hz=args.rate_hz,
                         cpu_mhz=args.cpu_mhz, max_cpu_percent=args.max_cpu, targets=targets)
    rep = verify(args.export_dir, opts, progress=lambda m: print(f"verify: {m} ...", file=sys.stderr))
    if args.json:
        print(json.dumps(rep, indent=1, default=_jsonable))
    else:
        _print_human(rep)
    return 0 if rep["ok"] else VerificationError.exit_code


def _jsonable(o):
    if hasattr(o, "items"):
        return dict(o)
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o).__name__)


def _mark(ok) -> str:
    return "PASS" if ok else "FAIL"


def _print_human(rep: dict) -> None:
    h, a = rep["host"], rep["accuracy"]
    print(f"host:     {_mark(h.get('bit_exact') and h.get('sanitizers_clean'))}  bit-exact={h.get('bit_exact')} on "
          f"{h.get('n_vectors', 0):,} random + {h.get('n_corner_vectors', 0):,} corner + "
          f"{h.get('n_motor_sweep', 0):,} sweep + {h.get('n_far_outside', 0):,} far-outside vectors; sanitizers clean={h.get('sanitizers_clean')}"
          + (f"; {h['error']}" if h.get("error") else ""))
    print(f"accuracy: {_mark(a['ok'])}  max {a['max_err']:.3g}, rms {a['rms_err']:.3g} {a['units']} "
          f"({a['max_err_percent_of_range']:.4f} % of range; budget {a['budget']:.3g}) on {a['n_samples']} held-out")
    far = a.get("far_outside")
    if far:
        print(f"outside:  {_mark(far['ok'])}  {far['n']} inputs far outside the range answer as at the bound="
              f"{far['same_as_at_bound']}; vs the float model (features "
              f"{'held at the same range' if far['float_held'] else 'not held: model without an input range'}) "
              f"max {far['max_err_vs_float']:.3g}")
    for name, t in rep["targets"].items():
        if not t.get("available"):
            print(f"{name}: skipped ({t.get('reason')})")
        elif "error" in t:
            print(f"{name}: FAIL  {t['error']}")
        else:
            cpu_ok = t.get("within_cpu_budget", True)
            print(f"{name}: {_mark(t['bit_exact'] and cpu_ok)}  bit-exact={t['bit_exact']} ({t['n_vectors']} vectors), "
                  f"{t['instructions_per_cycle']} instructions/cycle, est. {t['cycles_est'][0]}-{t['cycles_est'][1]} "
                  f"cycles (estimate), flash {t['flash_bytes']} B, RAM {t['ram_bytes']} B, "
                  f"{t['cpu_percent']:.3f} % CPU at {t['rate_hz']:g} Hz / {t['cpu_mhz']:g} MHz")
    print(f"overall:  {_mark(rep['ok'])}")
