"""Fit mixers from flight logs end to end: logs -> dataset -> thrust-curve parameters -> models -> metrics -> files.

``fit_logs`` is what ``px4mix fit`` calls; ``evaluate_model`` is ``px4mix evaluate``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError, InputFileError, InsufficientDataError
from px4mix.flightlog import FlightLog
from px4mix.io import atomic_write_text
from px4mix.models.artifact import load_artifact, save_artifact
from px4mix.models.dataset import DatasetConfig, MixerDataset, SplitKind, build_dataset, split_indices
from px4mix.models.metrics import evaluate, predict
from px4mix.models.px4_params import fit_thrust_curve, param_values, write_params_snippet
from px4mix.models.torch_models import ModelKind, default_spec
from px4mix.models.train import default_train_config, fit_model
from px4mix.vehicle import VehicleDescription, preset, vehicle_from_params

log = logging.getLogger(__name__)
LOG_SUFFIXES = (".ulg", ".bin", ".tlog", ".csv", ".log")
COMPLEXITY = ("baseline", "baseline_subset", "baseline_features", "nn")
SAMPLES_PER_WEIGHT = 100  # baseline_features goes quadratic (324 terms per motor for x2) only with this much data
SIMPLER_WINS_WITHIN = 0.05  # a simpler model is recommended unless a richer one is > 5 % better on held-out data


@dataclass(frozen=True)
class FitConfig:
    models: tuple[str, ...] = COMPLEXITY
    split: SplitKind = SplitKind.FLIGHT
    dataset: DatasetConfig = DatasetConfig()
    ensemble: int | None = None
    epochs: int | None = None
    patience: int | None = None  # early stopping (epochs without a validation gain); None: per-model default, 0: off
    seed: int = 0
    battery: bool = True  # add battery voltage to the NN / baseline_features inputs when the logs have it
    features: tuple[str, ...] | None = None  # override the feature set of the feature models
    hidden: tuple[int, ...] = (10,)
    motor_inputs: tuple[str, ...] | None = None  # nn per-motor inputs (features.MOTOR_INPUTS); None: auto (half the
    # ensemble members have the default set, the validation split picks: torch_models.NN_DEFAULT_MOTOR_INPUTS)
    feature_map: str | None = None  # baseline_features: 'linear' / 'quadratic'; None: by data size
    compare_splits: bool = False  # also fit on the other split kind and report both test MSEs
    progress: bool | None = None
    prior_sd: tuple[float, float] = (0.02, 0.05)  # relative 1-sigma of a stated SIH_MASS and CA_ROTORn_CT/SIH_T_MAX

    def __post_init__(self):
        object.__setattr__(self, "split", SplitKind(self.split))
        if len(self.prior_sd) != 2 or not all(0 < v < 1 for v in self.prior_sd):
            raise ConfigError(f"prior_sd must be two relative standard deviations in (0, 1), got {self.prior_sd}")
        if self.patience is not None and self.patience < 0:
            raise ConfigError(f"patience must be >= 0 epochs (0: no early stopping), got {self.patience}")
        bad = [m for m in self.models if m not in COMPLEXITY]
        if bad:
            raise ConfigError(f"unknown model(s) {bad} (one of {', '.join(COMPLEXITY)}, or 'all')")


def expand_inputs(paths) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in LOG_SUFFIXES)
            if not found:
                raise InputFileError(f"{p}: directory holds no logs ({', '.join(LOG_SUFFIXES)})")
            out += found
        elif not p.exists():
            raise InputFileError(f"{p}: no such file")
        else:
            out.append(p)
    return out


def load_logs(inputs, mapping=None) -> list[FlightLog]:
    """FlightLogs from logs, directories of logs or FlightLog objects; ``mapping`` (a CSV column map) applies to
    the files detected as CSV/text, so one directory may mix ULogs with foreign text logs."""
    from px4mix.logs import detect_format, read_log

    def read(p):
        return read_log(p, mapping=mapping) if mapping is not None and detect_format(p) == "csv" else read_log(p)

    return [x if isinstance(x, FlightLog) else read(x) for x in
            ([i for i in inputs if isinstance(i, FlightLog)] + expand_inputs([i for i in inputs if not isinstance(i, FlightLog)]))]


def vehicle_for(logs: list[FlightLog], vehicle: VehicleDescription | None) -> tuple[VehicleDescription, str]:
    params = logs[0].meta.params
    if vehicle is not None:
        if params:
            from px4mix.vehicle import complete_from

            done = complete_from(vehicle, params, origin=f"log {logs[0].meta.path}")
            n = sum(1 for k in done.params if k not in vehicle.params)
            if n:
                return done, f"given ({vehicle.name}), {n} parameters it does not state taken from the log"
        return vehicle, f"given ({vehicle.name})"
    if params:
        return vehicle_from_params(params, name=Path(logs[0].meta.path).stem, origin=logs[0].meta.path), "log parameters"
    log.warning("no vehicle description and no parameters in the log: assuming preset sih_quadx")
    return preset("sih_quadx"), "assumed preset sih_quadx"


def auto_feature_map(n_train: int, n_features: int) -> str:
    """Quadratic phi(x2) (eq. 14) once there are SAMPLES_PER_WEIGHT training samples per weight, else linear."""
    from px4mix.models.artifact import n_phi

    return "quadratic" if n_train >= SAMPLES_PER_WEIGHT * n_phi(n_features, "quadratic") else "linear"


def recommend(models: dict, split_meta: dict, n_flights_train: int) -> tuple[str | None, list[str]]:
    notes = []
    test = {n: m["mse"].get("test", np.inf) for n, m in models.items()}
    if max(m["fit_percent"] for m in models.values()) <= 0:
        notes.append("no model beats a constant command per motor on held-out data (every NRMSE fit <= 0 %): "
                     "these logs cannot support a mixer fit (too short, too sparse or too little excitation)")
        return None, notes
    best = min(test, key=test.get)
    choice = best
    for n in [c for c in COMPLEXITY if c in test]:
        if test[n] <= test[best] * (1 + SIMPLER_WINS_WITHIN):
            choice = n
            break
    if split_meta.get("kind") == "random":
        notes.append("random split: neighbouring samples leak across train/val/test, so it flatters the richer models; "
                     "use --split flight for a recommendation")
    elif split_meta.get("unit") == "segment":
        notes.append("blocked split on time segments of too few flights: held-out segments share the flight's "
                     "battery state and conditions; trust a network only once it wins on held-out flights")
    if choice == "nn" and n_flights_train < 3:
        notes.append(f"the network was trained on {n_flights_train} flight(s): too little data to trust it on a new flight")
    if "baseline" in test and choice != "baseline":
        gain = 100 * (1 - test[choice] / test["baseline"])
        notes.append(f"{choice} is {gain:.0f} % below the baseline's held-out MSE")
    return choice, notes


def fit_models(ds: MixerDataset, split: dict, split_meta: dict, cfg: FitConfig, vehicle: VehicleDescription,
               curve_train) -> tuple[dict, dict, list[str]]:
    """Train every model of ``cfg.models`` on ``split`` (in order of complexity: the feature baselines start from
    the fitted sqrt baseline) and evaluate it on all splits: (results by name, FittedModel by name, notes)."""
    battery = cfg.battery and "battery_v" in ds.feature_names
    results, fitted, notes_pre = {}, {}, []
    n_train = len(split["train"])
    for name in cfg.models:
        fmap = None
        if name == "baseline_features":
            fmap = cfg.feature_map or auto_feature_map(n_train, len(cfg.features or default_spec(name, battery).features))
            notes_pre.append(f"baseline_features: {fmap} feature map ({n_train} training samples)")
        spec = default_spec(name, battery=battery, hidden=cfg.hidden, feature_map=fmap,
                            features=cfg.features if name in ("baseline_features", "nn") else None,
                            motor_inputs=cfg.motor_inputs)
        missing = [f for f in spec.features if f not in ds.feature_names]
        if missing:
            kept = tuple(f for f in spec.features if f in ds.feature_names)
            if not kept:
                notes_pre.append(f"{name} skipped: none of its features can be computed from these logs")
                continue
            notes_pre.append(f"{name}: features {missing} unavailable in these logs, fitted without them")
            spec = replace(spec, features=kept)
        if spec.motor_inputs:
            from px4mix.features import MOTOR_INPUT_NEEDS

            lost = [m for m in spec.motor_inputs if not set(MOTOR_INPUT_NEEDS[m]) <= set(spec.features)]
            if lost:
                notes_pre.append(f"{name}: per-motor inputs {lost} need features these logs lack, fitted without them")
                spec = replace(spec, motor_inputs=tuple(m for m in spec.motor_inputs if m not in lost))
        tc = default_train_config(name, ensemble=cfg.ensemble, epochs=cfg.epochs, seed=cfg.seed)
        if cfg.patience is not None:
            tc = replace(tc, patience=cfg.patience or None)
        fm = fit_model(ds, split, spec, vehicle, tc, curve_train, progress=cfg.progress,
                       meta_extra={"split": split_meta},
                       start_from=fitted.get("baseline") if name in ("baseline_subset", "baseline_features", "nn") else None)
        metrics = evaluate(fm.artifact, ds, split)
        fm.artifact.meta["metrics"] = {k: metrics[k] for k in ("mse", "mse_normalised", "per_motor", "fit_percent")}
        results[name] = {**metrics, "features": list(spec.features), "feature_map": spec.feature_map,
                         **({"motor_inputs": fm.artifact.motor_inputs} if spec.motor_inputs else {}),
                         **({"motor_inputs_auto": fm.artifact.meta["motor_inputs_auto"]}
                            if "motor_inputs_auto" in fm.artifact.meta else {}),
                         "ensemble": tc.ensemble, "best_member": fm.best_member, "epochs": tc.epochs,
                         "epochs_run": fm.history[-1]["epochs_run"], "stopped_early_at": fm.history[-1]["stopped_early_at"],
                         "best_epoch": fm.history[-1]["best_epoch"][fm.best_member]}
        fitted[name] = fm
    return results, fitted, notes_pre


def fit_logs(inputs, cfg: FitConfig = FitConfig(), vehicle: VehicleDescription | None = None,
             out_dir: str | Path | None = None, mapping=None) -> dict:
    """Fit every requested model; returns the JSON summary (and writes artifacts + report when out_dir is given)."""
    logs = load_logs(inputs, mapping=mapping)
    if not logs:
        raise InsufficientDataError("no logs given")
    vehicle, vehicle_src = vehicle_for(logs, vehicle)
    ds = build_dataset(logs, vehicle, cfg.dataset)
    split, split_meta = split_indices(ds, cfg.split, seed=cfg.seed)
    sd_m, sd_t = cfg.prior_sd
    curve_all = fit_thrust_curve(ds, vehicle, seed=cfg.seed, prior_sd_mass=sd_m, prior_sd_tmax=sd_t)
    curve_train = fit_thrust_curve(ds.subset(split["train"]), vehicle, seed=cfg.seed, n_boot=0, prior_sd_mass=sd_m,
                                   prior_sd_tmax=sd_t)
    autopilot = logs[0].meta.autopilot
    results, fitted, notes_pre = fit_models(ds, split, split_meta, cfg, vehicle, curve_train)
    n_train_flights = len(np.unique(ds.flight[split["train"]]))
    if not results:
        raise InsufficientDataError("no model could be fitted: " + "; ".join(notes_pre))
    choice, notes = recommend(results, split_meta, n_train_flights)
    notes = notes_pre + notes
    from px4mix.models.nn_range import warn_if_outside

    for name, r in results.items():  # the nn's held-out flights against its training range
        msg = warn_if_outside(r.get("outside_training_range", {}).get("test"), f"the {name}'s held-out test samples")
        if msg:
            notes.append(msg)
    logged = {k: logs[0].meta.params.get(k) for k in ("THR_MDL_FAC", "MPC_THR_HOVER", "MOT_THST_EXPO")
              if k in logs[0].meta.params}
    px4_params = {**param_values(curve_all, "px4"), "fit": curve_all.to_json(), "logged": logged}
    if autopilot == "ardupilot":
        px4_params.update(param_values(curve_all, "ardupilot"))
    if not curve_all.identified:
        notes.append(f"thrust curve: {curve_all.reason}; keep the vehicle's current THR_MDL_FAC / MPC_THR_HOVER")
    elif "THR_MDL_FAC" in logged and abs(logged["THR_MDL_FAC"] - curve_all.thr_mdl_fac.value) > 0.05 \
            and ds.config.target.value == "motor_output":
        notes.append(f"logged THR_MDL_FAC={logged['THR_MDL_FAC']:g} but the flight data says "
                     f"{curve_all.thr_mdl_fac.value:.3f} (95% CI {curve_all.thr_mdl_fac.ci95[0]:.3f}.."
                     f"{curve_all.thr_mdl_fac.ci95[1]:.3f})")
    if ds.config.wrench_source.value == "setpoint" and results.get("baseline", {}).get("fit_percent", 0) >= 99.0:
        notes.append(f"the commands are a near-exact function of the commanded wrench (baseline held-out fit "
                     f"{results['baseline']['fit_percent']:.2f} %): the autopilot's own allocation and thrust curve. "
                     "These models reproduce it; --wrench kinematic fits what the vehicle did instead")
    cmp_ = ds.info.get("wrench_comparison")
    if cmp_:
        fz = cmp_["F_z"]
        notes.append(f"wrench: fitted on the {ds.config.wrench_source.value} wrench ({ds.info['wrench_source_requested']}"
                     f" requested); setpoint vs kinematic F_z differ by {fz['rms_difference']:.3g} N RMS "
                     f"(bias {fz['bias']:+.3g} N, correlation {fz['correlation']:.3f}): a gap measurement in itself")
    if ds.config.target.value == "motor_demand":
        notes.append("target motor_demand (actuator_motors) is thrust-linear: the fit re-learns the autopilot's "
                     "allocation, not the thrust curve (use target motor_output)")
    summary = {
        "models": results,
        "split": cfg.split.value,
        "split_info": split_meta,
        "px4_params": px4_params,
        "n_samples": {"total": len(ds), **{k: int(len(v)) for k, v in split.items()},
                      "in_air": ds.info["n_in_air"], "saturated_dropped": ds.info["n_saturated"],
                      "flights": len(ds.flights)},
        "recommended": choice,
        "notes": notes,
        "vehicle": {"name": vehicle.name, "source": vehicle_src, "rotor_count": vehicle.rotor_count},
        "dataset": {"target": ds.config.target.value, "wrench_source": ds.config.wrench_source.value,
                    "wrench_source_requested": ds.info.get("wrench_source_requested"),
                    "wrench_comparison": ds.info.get("wrench_comparison"),
                    "features": list(ds.feature_names), "logs": ds.info["logs"], "fingerprint": ds.fingerprint()},
    }
    if cfg.compare_splits:
        other = SplitKind.RANDOM if cfg.split is SplitKind.FLIGHT else SplitKind.FLIGHT
        alt = fit_logs(logs, replace(cfg, split=other, compare_splits=False), vehicle=vehicle)
        comp = {n: {cfg.split.value: {"mse": results[n]["mse"]["test"], "fit_percent": results[n]["fit_percent"]},
                    other.value: {"mse": alt["models"][n]["mse"]["test"], "fit_percent": alt["models"][n]["fit_percent"]}}
                for n in results if n in alt["models"]}
        summary["split_comparison"] = comp
        for n, c in comp.items():
            notes.append(f"{n}: held-out fit {c['random']['fit_percent']:.1f} % on the random split, "
                         f"{c['flight']['fit_percent']:.1f} % on the blocked split (random splits leak neighbouring "
                         "samples into the test set)")
    if out_dir is not None:
        write_outputs(Path(out_dir), summary, fitted, ds, split, curve_all, autopilot)
    return summary


def write_outputs(out: Path, summary: dict, fitted: dict, ds: MixerDataset, split: dict, curve, autopilot: str) -> None:
    from px4mix.models.report import write_html, write_plots

    out.mkdir(parents=True, exist_ok=True)
    for name, fm in fitted.items():
        save_artifact(out / "models" / name, fm.artifact)
    if curve.identified:
        write_params_snippet(out / "px4_params.params", curve, "px4", source=", ".join(ds.flights))
    if curve.identified and autopilot == "ardupilot":
        write_params_snippet(out / "ardupilot_params.params", curve, "ardupilot", source=", ".join(ds.flights))
    test = split["test"][np.argsort(ds.t_s[split["test"]], kind="stable")]
    test = test[ds.flight[test] == ds.flight[test[0]]][:2000]
    series = {"t_s": ds.t_s[test], "target": ds.y[test, 0],
              "pred": {n: predict(fm.artifact, ds, test)[:, 0] for n, fm in fitted.items()}}
    plots = write_plots(out, summary, series)
    write_html(out, summary, plots)
    atomic_write_text(out / "fit.json", json.dumps(summary, indent=2, default=_json_default) + "\n")


def evaluate_model(model_dir, inputs, vehicle: VehicleDescription | None = None,
                   dataset: DatasetConfig | None = None, mapping=None) -> dict:
    """Metrics of a saved model on other logs (every sample is 'test')."""
    art = load_artifact(model_dir)
    logs = load_logs(inputs, mapping=mapping)
    vehicle, _ = vehicle_for(logs, vehicle)
    if vehicle.rotor_count != art.n_motors:
        raise ConfigError(f"{model_dir}: model drives {art.n_motors} motors, the log's vehicle has {vehicle.rotor_count}")
    cfg = dataset or DatasetConfig()
    data = art.meta.get("data", {})
    cfg = replace(cfg, target=data.get("target", cfg.target.value), wrench_source=data.get("wrench_source", cfg.wrench_source.value))
    ds = build_dataset(logs, vehicle, cfg)
    idx = {"test": np.arange(len(ds))}
    m = evaluate(art, ds, idx)
    from px4mix.models.nn_range import warn_if_outside

    msg = warn_if_outside(m.get("outside_training_range", {}).get("test"), "the evaluated samples")
    return {"model": str(model_dir), "kind": art.kind, "n_samples": len(ds), **m, "notes": [msg] if msg else []}


def dataset_inputs(inputs, art, vehicle=None, mapping=None) -> tuple[np.ndarray, np.ndarray]:
    """(u, x) of logs as a saved model sees them: its wrench source and its features, in-air samples only."""
    from px4mix.vehicle import load_vehicle

    logs = load_logs(inputs, mapping=mapping)
    veh, _ = vehicle_for(logs, load_vehicle(vehicle) if isinstance(vehicle, (str, Path)) else vehicle)
    data = art.meta.get("data", {})
    ds = build_dataset(logs, veh, DatasetConfig(target=data.get("target", "motor_output"),
                                                wrench_source=data.get("wrench_source", "kinematic")))
    return np.asarray(ds.u, dtype=np.float64), np.asarray(ds.features(art.features), dtype=np.float64).reshape(len(ds.u), -1)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
