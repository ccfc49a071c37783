"""``identify``: logs -> per-axis ARX / ARMAX / NARX models, held-out validation and the rate plant's physics.

Flow per axis: prepare (data.py) -> select orders and delay on validation blocks (linear.py) -> fit NARX with the
selected delay (narx.py) -> score every model on the held-out test blocks, which no choice ever looks at ->
"best" = highest VALIDATION free-run fit (never the test fit) -> for the rate loop, the grey-box physical
parameters at the source rate with jackknife intervals (physical.py).
The constant input disturbance term is an experiment per model: fitted without and with it; it is kept when it
raises the validation free-run fit by more than ``OFFSET_MIN_GAIN`` points.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.flightlog import FlightLog
from px4mix.ident.data import AXES, AxisData, Loop, PrepConfig, Split, prepare_axis
from px4mix.ident.linear import evaluate, select_armax, select_arx
from px4mix.ident.validate import correlations

log = logging.getLogger(__name__)

MODELS = ("arx", "armax", "narx_poly", "narx_net")
OFFSET_MIN_GAIN = 1.0  # fit points on validation data
BLACKBOX_RATE_HZ = 50.0  # default rate of the black-box models (the ARMAX study downsampled 100 -> 50 Hz)


@dataclass(frozen=True)
class IdentConfig:
    axes: tuple[str, ...] = AXES
    models: tuple[str, ...] = MODELS
    loop: Loop = Loop.RATE
    split: Split = Split.SEGMENT
    rate_hz: float = BLACKBOX_RATE_HZ  # black-box models
    physical: bool = True  # rate loop: grey-box K, tau, delay, inertia at the source rate
    intervals: bool = True  # jackknife intervals of the physical parameters
    offset: str = "auto"  # "auto" (experiment, keep if it helps), "on", "off"
    block_s: float = 10.0
    seed: int = 0
    # processes for the axes (each axis's black-box models and its physical fit are separate tasks): 1 = serial in
    # this process, 0 = one per core (at most one per task). Results equal the serial run's (parallel.py).
    workers: int = 1


def _clean(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.floating):
        return _clean(float(x))
    if isinstance(x, np.integer):
        return int(x)
    return x


def _score(model, data: AxisData, train: bool = True) -> dict:
    nan = {"one_step": float("nan"), "free_run": float("nan")}
    tr = evaluate(model, data.role("train")) if train else nan
    va, te = evaluate(model, data.role("val")), evaluate(model, data.role("test"))
    return {"train": tr["free_run"], "train_one_step": tr["one_step"], "val_one_step": va["one_step"],
            "val_free_run": va["free_run"], "heldout_one_step": te["one_step"], "heldout_free_run": te["free_run"]}


def _residual_tests(model, data: AxisData) -> dict:
    m = model.orders.start if hasattr(model, "orders") else model.start
    blocks = [b for b in data.role("test") if b.y.size > m + 2]
    e = [b.y[m:] - model.one_step(b.u, b.y) for b in blocks]
    u = [b.u[m:] for b in blocks]
    return correlations(e, u)


def _with_offset_experiment(fit_fn, cfg: IdentConfig, data: AxisData):
    """(chosen model, experiment dict): fit without and with the constant input term per ``cfg.offset``."""
    if cfg.offset == "off":
        m = fit_fn(False)
        return m, None
    if cfg.offset == "on":
        return fit_fn(True), None
    m0, m1 = fit_fn(False), fit_fn(True)
    s0, s1 = _score(m0, data, train=False), _score(m1, data, train=False)
    v0 = s0["val_free_run"] if s0["val_free_run"] is not None and math.isfinite(s0["val_free_run"]) else -math.inf
    v1 = s1["val_free_run"] if s1["val_free_run"] is not None and math.isfinite(s1["val_free_run"]) else -math.inf
    keep = v1 > v0 + OFFSET_MIN_GAIN
    exp = {"without": s0, "with": s1, "input_offset": getattr(m1, "offset", None), "kept": bool(keep),
           "rule": f"kept if the validation free-run fit rises by > {OFFSET_MIN_GAIN} points"}
    return (m1 if keep else m0), exp


def identify_axis(logs: list[FlightLog], axis: str, cfg: IdentConfig, keep: dict | None = None,
                  physical: bool = True) -> dict:
    """One axis: every requested model, scored; with ``physical`` (and cfg.physical on the rate loop) the grey-box
    parameters too (a parallel run computes them as their own task: ``physical_parameters``)."""
    from px4mix.ident.narx import PolyNarx
    from px4mix.ident.net import NetNarx
    from px4mix.ident.physical import characterise

    t0 = time.perf_counter()
    pcfg = PrepConfig(rate_hz=cfg.rate_hz, split=cfg.split, block_s=cfg.block_s)
    data = prepare_axis(logs, axis, cfg.loop, pcfg)
    out: dict = {"loop": cfg.loop.value, "input": data.input_desc, "output": data.output_desc,
                 "rate_hz": data.rate_hz, "source_rate_hz": data.source_rate_hz, "split": data.split_summary(),
                 "closed_loop": data.closed_loop, "notes": list(data.notes), "models": {}}
    fitted = {}
    arx, arx_table = None, []
    if {"arx", "armax", "narx_poly", "narx_net"} & set(cfg.models):
        def fit_arx(off):
            nonlocal arx_table
            m, arx_table = select_arx(data, offset=off)
            return m

        arx, arx_exp = _with_offset_experiment(fit_arx, cfg, data)
        if "arx" in cfg.models:
            fitted["arx"] = (arx, arx_exp, {"candidates": arx_table})
    nk = arx.orders.nk if arx is not None else 1
    if "armax" in cfg.models:
        def fit_armax(off):
            base = replace(arx, offset=0.0)
            return select_armax(data, base, offset=off)[0]

        m, exp = _with_offset_experiment(fit_armax, cfg, data)
        fitted["armax"] = (m, exp, {})
    if "narx_poly" in cfg.models:
        m = PolyNarx(ny=3, nu=2, nk=nk).fit(data.role("train"))
        fitted["narx_poly"] = (m, None, {"terms": m.terms()})
    if "narx_net" in cfg.models:
        from px4mix.ident.linear import candidate_delays
        from px4mix.ident.net import select_input_lag

        net_nk, lag_table = select_input_lag(data.role("train"), data.role("val"), 3, candidate_delays(data.rate_hz),
                                             1.0 / data.rate_hz)
        m = NetNarx(ny=3, nk=net_nk, rate_hz=data.rate_hz, seed=cfg.seed).fit(data.role("train"), data.role("val"))
        fitted["narx_net"] = (m, None, {"hidden_units": m.hidden, "input_lags": 1, "output_lags": m.ny,
                                        "input_lag_selection": {"rule": "best validation free-run fit of the linear "
                                                                "ARX(3, 1, nk) of the net's regressors",
                                                                "candidates": lag_table},
                                        "training": m.selection})
    best, best_val = None, -math.inf
    for name, (m, exp, extra) in fitted.items():
        s = _score(m, data)
        tests = _residual_tests(m, data)
        entry = {"fit_percent": {"train": s["train"], "train_one_step": s["train_one_step"],
                                 "val_one_step": s["val_one_step"], "val_free_run": s["val_free_run"],
                                 "heldout_one_step": s["heldout_one_step"],
                                 "heldout_free_run": s["heldout_free_run"]},
                 "whiteness_ok": tests["whiteness_ok"], "independence_ok": tests["independence_ok"],
                 "correlations": tests}
        if hasattr(m, "orders"):
            ch = characterise(m)
            entry.update({"orders": m.orders.to_dict(), "delay_s": m.orders.nk / data.rate_hz,
                          "input_offset": m.offset if m.has_offset else None,
                          "a": m.a.tolist(), "b": m.b.tolist(), "c": m.c.tolist(),
                          "poles": ch["poles"], "poles_s": ch["poles_s"], "stable": ch["stable"],
                          "integrating": ch["integrating"], "dc_gain": ch["dc_gain"],
                          "bandwidth_hz": ch["bandwidth_hz"], "bandwidth_definition": ch["bandwidth_definition"],
                          "bode": ch["bode"], "step": ch["step"]})
        else:
            entry.update({"orders": {"ny": m.ny, "nk": m.nk, **({"nu": m.nu} if hasattr(m, "nu") else {})},
                          "delay_s": m.nk / data.rate_hz})
        if exp is not None:
            entry["offset_experiment"] = exp
        entry.update(extra)
        out["models"][name] = entry
        v = s["val_free_run"]
        if v is not None and math.isfinite(v) and v > best_val:
            best, best_val = name, v
    out["best"] = best
    fits = [m.get("fit_percent") or {} for m in out["models"].values()]
    if cfg.loop == Loop.RATE and any((f.get("heldout_one_step") or 0) >= 80 and (f.get("heldout_free_run") or 0) < 50
                                     for f in fits):
        out["notes"].append(
            "held-out free run far below one step: the slow part of the rate is moved by torque the logged setpoint "
            "does not carry (disturbances the closed loop rejects: wind, prop wash), so any model driven by the "
            "setpoint alone drifts; measured on RotorPy at PX4's default 50 Hz logging: ARX free run 97-98 % "
            "without wind, 6 % with gusts acting through blade flapping and rotor drag, one step 96-98 % in both "
            "(BENCHMARKS.md, identification (session 4)): the data, not the 50 Hz rate or the model class")
    out["best_rule"] = "highest validation free-run fit (the held-out test blocks are never used for a choice)"
    if physical and wants_physical(cfg):
        out["physical"] = physical_or_error(logs, axis, cfg)
    out["seconds"] = time.perf_counter() - t0
    if keep is not None:
        keep[axis] = {"data": data, "models": {k: v[0] for k, v in fitted.items()}}
    return out


def wants_physical(cfg: IdentConfig) -> bool:
    return cfg.physical and cfg.loop == Loop.RATE


def physical_or_error(logs: list[FlightLog], axis: str, cfg: IdentConfig) -> dict:
    try:
        return physical_parameters(logs, axis, cfg)
    except InsufficientDataError as e:
        return {"error": str(e)}


def moment_per_unit(flog: FlightLog, axis: str) -> tuple[float, str]:
    """N m per unit of normalised torque setpoint under the log's allocation params (PX4: 1 / scale)."""
    from px4mix.flightlog import SignalName
    from px4mix.sim.mixer_px4 import effectiveness_matrix, normalised_mix
    from px4mix.vehicle import vehicle_from_params

    if not flog.has(SignalName.TORQUE_SETPOINT) and flog.has(SignalName.WRENCH_SETPOINT):
        return 1.0, "the log's commanded moments in N m"

    v = vehicle_from_params(flog.meta.params, name="log", origin=flog.meta.path)
    _, scale = normalised_mix(effectiveness_matrix(v))
    return 1.0 / float(scale[1 + AXES.index(axis)]), v.sources.get("rotors", "rotors")


def physical_parameters(logs: list[FlightLog], axis: str, cfg: IdentConfig) -> dict:
    """Grey-box rate plant at the source rate (<= 250 Hz) on training blocks, scored on held-out blocks."""
    from px4mix.ident.physical import TAU_MAX_S, fit_rate_plant, intervals

    pcfg = PrepConfig(rate_hz=None, split=cfg.split, block_s=cfg.block_s)
    data = prepare_axis(logs, axis, Loop.RATE, pcfg)
    resampled = data.source_rate_hz > data.rate_hz * 1.05
    # every log is causal: the setpoint of stamp k cannot move the rate of stamp k (a negative delay would fit the
    # feedback path). px4mix's simulator applies the motor lag at the end of each physics step, which makes its
    # logged delay half a physics step (1 ms at 500 Hz) shorter than the configured one, so a zero-delay sim
    # flight logs -1 ms: its search starts at -T/2
    meta = logs[0].meta
    px4mix_sim = meta.source_format == "sim" or meta.hardware in ("SIM", "px4mix.sim")
    min_delay = -0.5 / data.rate_hz if px4mix_sim else 0.0
    gb = fit_rate_plant(data.role("train"), data.rate_hz, min_delay_s=min_delay)
    shift = 0.5 / data.rate_hz if resampled else 0.0
    mpu, src = moment_per_unit(logs[0], axis)
    inertia = mpu / gb.K if gb.K > 0 else None
    com = None
    if gb.thrust_coupling is not None and axis != "yaw":
        # a CoM offset c adds -c x F, F = (0, 0, -T) FRD: M_x = +c_y T, M_y = -c_x T; in normalised units
        # coupling = +-c * scale_axis / scale_thrust
        from px4mix.sim.mixer_px4 import effectiveness_matrix, normalised_mix
        from px4mix.vehicle import vehicle_from_params

        _, scale = normalised_mix(effectiveness_matrix(vehicle_from_params(logs[0].meta.params)))
        sign = 1.0 if axis == "roll" else -1.0
        com = sign * gb.thrust_coupling * float(scale[0]) / float(scale[1 + AXES.index(axis)])
    model = ("omega_dot = -c omega + K (lag_tau(u(t - delay)) + d0 + k_f lag_tau(f(t - delay) - mean f)), "
             "f = collective thrust setpoint")
    out = {"rate_hz": data.rate_hz, "source_rate_hz": data.source_rate_hz, "model": model,
           **gb.to_dict(), "delay_s": gb.delay_s + shift,
           "inertia_kgm2": inertia, "moment_per_unit_nm": mpu,
           "com_offset_m": com, "com_offset_axis": {"roll": "body y (FRD)", "pitch": "body x (FRD)"}.get(axis),
           "inertia_basis": f"I = M_per_unit / K with M_per_unit = 1/scale of the log's allocation ({src}); "
                            "a wrong CA_ROTORn_CT or geometry scales it",
           "motor_bandwidth_hz": 1.0 / (2 * math.pi * gb.tau_s) if gb.tau_s > 0 else None,
           # at frequencies well below 1/tau, lag and delay are one phase: delay + tau is what the data pins down
           "effective_lag_s": gb.delay_s + shift + gb.tau_s}
    T = 1.0 / data.rate_hz
    lo = -2.0 * T if min_delay is None else min_delay
    out["delay_search_from_s"] = lo
    out["resolved"] = {"tau_s": bool(0.25 * T < gb.tau_s < 0.97 * TAU_MAX_S),
                       "delay_s": bool(lo + 0.05 * T < gb.delay_s < 0.08 + 0.9 * T)}
    if resampled:
        out["notes"] = [f"resampled {data.source_rate_hz:.0f} -> {data.rate_hz:.0f} Hz: delay corrected by +T/2 "
                        "for the smoothed (not held) input"]
    if data.rate_hz < 100:
        out.setdefault("notes", []).append(f"{data.rate_hz:.0f} Hz: a motor lag or delay shorter than "
                                           f"~{2000 / data.rate_hz:.0f} ms is not resolved; tau and delay are "
                                           "reported as unresolved, their intervals span the delay + tau trade-off")
        out["resolved"]["tau_s"] = out["resolved"]["delay_s"] = False
    if cfg.intervals:
        ci = intervals(data.role("train"), data.rate_hz, gb, moment_per_unit_nm=mpu, min_delay_s=min_delay,
                       tau_resolved=out["resolved"]["tau_s"], delay_resolved=out["resolved"]["delay_s"])
        for k in ("delay_s", "effective_lag_s"):
            if k in ci:
                ci[k]["estimate"] += shift
                ci[k]["ci95"] = [v + shift for v in ci[k]["ci95"]]
        out["intervals"] = ci
        if not ci:
            out.setdefault("notes", []).append("no intervals: the jackknife needs >= 3 training blocks")
        k_ci = ci.get("K", {}).get("ci95")
        out["resolved"]["K"] = bool(k_ci and k_ci[0] > 0)
        if ci and not out["resolved"]["K"]:
            # a gain whose interval reaches 0: the axis was not excited enough for any of its parameters; the lag
            # intervals become the whole search range and the inertia's is unbounded above
            out["resolved"]["tau_s"] = out["resolved"]["delay_s"] = False
            ci["tau_s"]["ci95"] = [0.0, TAU_MAX_S]
            ci["delay_s"]["ci95"] = [lo + shift, 0.08 + T + shift]
            ci["effective_lag_s"]["ci95"] = [lo + shift, TAU_MAX_S + 0.08 + T + shift]
            if "inertia_kgm2" in ci:
                ci["inertia_kgm2"]["ci95"] = [mpu / k_ci[1] if k_ci and k_ci[1] > 0 else 0.0, None]
            ci["unexcited"] = "K's interval reaches 0: tau, delay and inertia intervals are the search range"
    if not all(out["resolved"].values()):
        bad = [k for k, v in out["resolved"].items() if not v]
        out.setdefault("notes", []).append(f"not resolved by this data: {', '.join(bad)} (at a search bound or an "
                                           "interval through zero); effective_lag_s = delay + tau is the robust part")
    return out


def identify(logs: list[FlightLog], cfg: IdentConfig | None = None, keep: dict | None = None,
             progress=None) -> dict:
    """Identify every requested axis; returns the JSON-ready result (issue 16's shape, more fields)."""
    cfg = cfg or IdentConfig()
    bad = set(cfg.models) - set(MODELS)
    if bad:
        raise ConfigError(f"unknown model(s) {sorted(bad)} (known: {', '.join(MODELS)})")
    if not logs:
        raise ConfigError("no logs to identify")
    t0 = time.perf_counter()
    from px4mix.ident.parallel import identify_axes

    axes = {}
    for i, (ax, res) in enumerate(identify_axes(logs, cfg, keep)):
        if isinstance(res, InsufficientDataError):
            if len(cfg.axes) == 1:
                raise res
            log.warning("%s: %s", ax, res)
            res = {"error": str(res)}
        axes[ax] = res
        if progress:
            progress(i + 1, len(cfg.axes))
    axes = {ax: axes[ax] for ax in cfg.axes}  # the requested order, whichever finished first
    if all("error" in a for a in axes.values()):
        raise InsufficientDataError("; ".join(a["error"] for a in axes.values()))
    first = next(a for a in axes.values() if "error" not in a)
    result = {
        "logs": [lg.meta.path for lg in logs],
        "loop": cfg.loop.value,
        "rate_hz": first["rate_hz"],
        "split": {"method": cfg.split.value, "block_s": cfg.block_s,
                  "pattern": "train, val, test, train, train (cycling over blocks)" if cfg.split == Split.SEGMENT
                  else "last flight test, second last validation, rest train", "per_axis": {
                      a: v.get("split") for a, v in axes.items()}},
        "axes": axes,
        "seconds": time.perf_counter() - t0,
    }
    return _clean(result)
