"""`px4mix fit` and `px4mix evaluate`: thin wrappers over px4mix.models.pipeline."""

from __future__ import annotations

import json
import sys

from px4mix.commands import add_mapping_option
from px4mix.dynamics import Smoother
from px4mix.errors import ConfigError
from px4mix.features import FEATURE_SETS, FEATURES, MOTOR_INPUT_SETS, MOTOR_INPUTS
from px4mix.models.dataset import DatasetConfig, SplitKind, Target, WrenchSource
from px4mix.models.pipeline import COMPLEXITY, FitConfig, evaluate_model, fit_logs


def register(sub) -> None:
    p = sub.add_parser("fit", help="fit motor mixers (sqrt baseline, feature variants, neural mixer) from flight logs")
    p.add_argument("inputs", nargs="+", metavar="LOG_OR_DIR")
    p.add_argument("--model", default="all", choices=list(COMPLEXITY) + ["all"])
    p.add_argument("--split", default="flight", choices=[s.value for s in SplitKind],
                   help="random: the paper's 60/20/20; flight: held-out flights (or time segments if < 3 flights)")
    p.add_argument("--out", required=True, help="output directory (models/, fit.json, report.html, px4_params.params)")
    p.add_argument("--json", action="store_true", help="print the JSON summary on stdout")
    p.add_argument("--features", default=None,
                   help=f"inputs of baseline_features and nn: a set ({', '.join(FEATURE_SETS)}) or comma-separated "
                        "names. Default: nn x1 = state only (height above ground, axial/transverse speed, body "
                        "rates) + battery_v when logged, which carries over to flights the network did not see; "
                        "baseline_features x2 (+ battery_v) with a linear map. x2 is the paper's eq. 14 set: it "
                        "adds absolute position, yaw and accelerations, from which a network learns where and when "
                        "each training flight was (held-out nn/baseline 0.99 with x2 vs 0.36 with x1 + battery on "
                        "RotorPy ground-effect flights)")
    p.add_argument("--feature-map", default=None, choices=["linear", "quadratic"],
                   help="baseline_features phi(x2) (default: quadratic with >= 100 training samples per weight)")
    p.add_argument("--compare-splits", action="store_true",
                   help="also fit on the other split kind and report both held-out MSEs (twice the time)")
    p.add_argument("--no-battery", action="store_true", help="do not add battery voltage to the feature models")
    p.add_argument("--ensemble", type=int, default=None, help="models trained at once per kind (default 4)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--patience", type=int, default=None,
                   help="early stopping: stop after this many epochs without a gain on the validation split "
                        "(held-out flights) (default 10 for nn, 8 for the baselines; 0: run every epoch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hidden", default="10", help="NN hidden layer sizes, comma separated (default 10)")
    p.add_argument("--motor-inputs", default="auto", metavar="SET_OR_NAMES",
                   help=f"nn per-motor inputs beside o_i: auto, {', '.join(MOTOR_INPUT_SETS)}, or comma-separated "
                        f"names of {', '.join(MOTOR_INPUTS)}. What each rotor sees of the motion (its hub's axial "
                        "speed v_axial + omega . (r_i x a_i), the yaw rate signed by its spin), so the shared network "
                        "can make per-motor, rate-dependent corrections such as rotor drag (held-out RotorPy drag "
                        "flights: nn/baseline 0.77 -> 0.07); they hurt on translational lift (0.82 -> 0.91). auto "
                        "(default): half the ensemble members get the 'rotor' set and the validation flights pick; "
                        "the model says which (model.json motor_inputs, format_version 2 when used)")
    p.add_argument("--vehicle", default=None, help="vehicle preset or .params/.toml/.ulg (default: the log's params)")
    p.add_argument("--target", default="motor_output", choices=[t.value for t in Target])
    p.add_argument("--wrench", default="auto", choices=[w.value for w in WrenchSource],
                   help="desired wrench the mixer maps: kinematic (what the vehicle did: eq. 5/3 with logged drag and "
                        "motor lag), setpoint (SI wrench_setpoint_frd, else PX4's normalised setpoints through the "
                        "allocation and CA_ROTORn_CT), accelerometer, or auto (default: setpoint where every log "
                        "has one, else kinematic; both are compared in fit.json where both exist)")
    add_mapping_option(p)
    p.add_argument("--smoother", default="loess", choices=["loess", "savgol"])
    p.add_argument("--window", type=float, default=0.2, help="smoothing window, s (default 0.2)")
    p.add_argument("--prior-sd", default="0.02,0.05", metavar="MASS,TMAX",
                   help="relative 1-sigma of a stated SIH_MASS and of CA_ROTORn_CT (else SIH_T_MAX) used as priors "
                        "of the thrust-curve fit (default 0.02,0.05: a weighed vehicle, a thrust-stand value)")
    p.set_defaults(func=run_fit)
    e = sub.add_parser("evaluate", help="metrics of a saved mixer model on logs")
    e.add_argument("model", metavar="MODEL")
    e.add_argument("inputs", nargs="+", metavar="LOG")
    e.add_argument("--vehicle", default=None)
    e.add_argument("--json", action="store_true")
    add_mapping_option(e)
    e.set_defaults(func=run_evaluate)


def _names(spec: str, option: str, sets: dict, known, names_hint: str = "") -> tuple:
    """A named set of ``sets`` or a comma-separated list of names from ``known``; ConfigError naming ``option``."""
    if spec in sets:
        return tuple(sets[spec])
    names = tuple(s.strip() for s in spec.split(",") if s.strip())
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"{option}: unknown {unknown} (sets: {', '.join(sets)}{names_hint})")
    return names


def _features(spec: str | None):
    return None if spec is None else _names(spec, "--features", FEATURE_SETS, FEATURES)


def _motor_inputs(spec: str | None):
    if spec is None or spec == "auto":
        return None
    return _names(spec, "--motor-inputs", MOTOR_INPUT_SETS, MOTOR_INPUTS, f"; names: {', '.join(MOTOR_INPUTS)}")


def _vehicle(spec):
    if spec is None:
        return None
    from px4mix.vehicle import load_vehicle

    return load_vehicle(spec)


def run_fit(args) -> int:
    try:
        hidden = tuple(int(h) for h in args.hidden.split(",") if h.strip())
    except ValueError:
        raise ConfigError(f"--hidden: expected comma-separated integers, got '{args.hidden}'") from None
    try:
        prior_sd = tuple(float(v) for v in args.prior_sd.split(","))
        if len(prior_sd) != 2 or not all(0 < v < 1 for v in prior_sd):
            raise ValueError
    except ValueError:
        raise ConfigError(f"--prior-sd: expected MASS,TMAX relative standard deviations, each in (0, 1), got '{args.prior_sd}'") from None
    cfg = FitConfig(
        prior_sd=prior_sd,
        models=COMPLEXITY if args.model == "all" else (args.model,),
        split=args.split,
        dataset=DatasetConfig(target=args.target, wrench_source=args.wrench,
                              smoother=Smoother(args.smoother, args.window)),
        ensemble=args.ensemble, epochs=args.epochs, patience=args.patience, seed=args.seed, battery=not args.no_battery,
        features=_features(args.features), hidden=hidden, feature_map=args.feature_map,
        motor_inputs=_motor_inputs(args.motor_inputs), compare_splits=args.compare_splits,
    )
    summary = fit_logs(args.inputs, cfg, vehicle=_vehicle(args.vehicle), out_dir=args.out, mapping=args.mapping)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        print(f"{'model':<18} {'train':>10} {'val':>10} {'test':>10} {'fit %':>7}")
        for n, m in summary["models"].items():
            print(f"{n:<18} {m['mse']['train']:>10.3g} {m['mse']['val']:>10.3g} {m['mse']['test']:>10.3g} "
                  f"{m['fit_percent']:>7.1f}")
        p = summary["px4_params"]
        fit = p["fit"]
        if fit["identified"]:
            ci = fit["thr_mdl_fac"]["ci95"]
            print(f"THR_MDL_FAC {p['THR_MDL_FAC']} (95% CI {ci[0]:.3f}..{ci[1]:.3f}, model-form error included), "
                  f"MPC_THR_HOVER {p['MPC_THR_HOVER']}")
        else:
            hover = f", MPC_THR_HOVER {p['MPC_THR_HOVER']}" if p.get("MPC_THR_HOVER") is not None else ""
            print(f"THR_MDL_FAC null: {fit['reason']}{hover}")
        print(f"recommended: {summary['recommended']}  ({summary['split']} split, {summary['n_samples']['total']} samples)")
        for note in summary["notes"]:
            print(f"note: {note}")
        print(f"wrote {args.out}/ (models/, fit.json, report.html" + (", px4_params.params)" if fit["identified"] else ")"))
    return 0


def run_evaluate(args) -> int:
    res = evaluate_model(args.model, args.inputs, vehicle=_vehicle(args.vehicle), mapping=args.mapping)
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        print(f"{res['kind']} on {res['n_samples']} samples: MSE {res['mse']['test']:.4g}, fit {res['fit_percent']:.1f} %")
        for i, pm in enumerate(res["per_motor"]):
            print(f"  motor {i}: error mean {pm['mean']:+.4f} std {pm['std']:.4f}")
        rng = res.get("outside_training_range", {}).get("test")
        if rng is not None:
            print(f"outside the nn's training range: {100 * rng['fraction']:.1f} % of the samples "
                  f"({100 * rng['fraction_held']:.1f} % beyond its {100 * rng['margin']:.0f} % margin, held at the bound)")
        for note in res.get("notes", []):
            print(f"note: {note}")
    sys.stdout.flush()
    return 0
