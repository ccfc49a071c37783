"""diagnose_gap: the whole issue-7 pipeline on one FlightLog, returning the JSON-ready result."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from px4mix.blas import with_one_blas_thread
from px4mix.errors import InsufficientDataError, Px4mixError
from px4mix.flightlog import FlightLog
from px4mix.gap.effects import EffectName, iter_candidates
from px4mix.gap.nominal import IdentSet, NominalModel, PhysicsSource, classify_physics, identify_missing_multi, nominal_for
from px4mix.gap.segments import GapMode, gap_plan
from px4mix.gap.regimes import where as where_gap
from px4mix.gap.residuals import CHANNELS, prepare
from px4mix.gap.confidence import apply_confidence, apply_secondary_confidence
from px4mix.gap.multi import SelectionRule, SetFit, forward_select
from px4mix.gap.select import (SEPARATING_MANOEUVRES, EffectScore, Prepared, VerdictRule, decide, prepare_stats,
                              residual_checks, score_effects)
from px4mix.gap.shrink import shrink as shrink_gap
from px4mix.vehicle import VehicleDescription, load_vehicle, vehicle_from_params

log = logging.getLogger(__name__)

MIN_IDENTIFIED_R2 = 0.5  # an identified thrust model explaining less than this of the body-z variation ...
MAX_IDENTIFIED_Z_RMS_G = 0.25  # ... while missing it by more than this (in g) cannot anchor a verdict


def weak_nominal(data, model) -> str | None:
    """Why an identified thrust model cannot anchor a verdict, or None. A hover flight varies little, so R^2
    alone would refuse every log with an effect that dominates that little variation (a battery sag of 14 % of
    thrust on a real quad with 8S cells): refuse only where the model also misses by more than any library
    effect would (a quarter of g)."""
    weak = [i for i in model.identified if i.name == "SIH_T_MAX/SIH_MASS" and i.r2 < MIN_IDENTIFIED_R2]
    if not weak:
        return None
    rz = data.resid[data.ok, 2]
    rms_g = float(np.sqrt(np.mean(rz * rz))) / 9.80665
    if rms_g <= MAX_IDENTIFIED_Z_RMS_G:
        data.notes.append(f"identified thrust model: R^2 {weak[0].r2:.2f} on body z (little variation to explain), "
                          f"residual {rms_g:.3f} g RMS: kept")
        return None
    return (f"the nominal thrust model identified from the log explains only {100 * max(weak[0].r2, 0):.0f} % of the "
            f"body-z specific-force variation (R^2 {weak[0].r2:.2f} < {MIN_IDENTIFIED_R2}) and misses it by "
            f"{rms_g:.2f} g RMS (> {MAX_IDENTIFIED_Z_RMS_G} g); without the vehicle's mass, thrust and geometry "
            f"(--vehicle) the residual is the nominal model's own error, not an effect")


LOG_SUFFIXES = (".ulg", ".tlog", ".bin", ".log", ".csv")
MAV_TYPE_BY_ROTORS = {4: 2, 6: 13, 8: 14}  # MAVLink MAV_TYPE quadrotor, hexarotor, octorotor


def resolve_vehicle(flog: FlightLog, vehicle) -> tuple[VehicleDescription, str, PhysicsSource, str]:
    """The vehicle description, where it came from, and whether its parameters describe the physics."""
    if isinstance(vehicle, VehicleDescription):
        return vehicle, f"vehicle description '{vehicle.name}'", PhysicsSource.DESCRIPTION, "given by the caller"
    if vehicle is not None:
        return load_vehicle(vehicle), f"vehicle file {vehicle}", PhysicsSource.DESCRIPTION, f"--vehicle {vehicle}"
    params = dict(flog.meta.params)
    source = "the log's own PX4 parameters"
    if "THR_MDL_FAC" not in params and "MOT_THST_EXPO" in params:
        # ArduPilot's thrust expo is the same curve, thrust = (1 - e) u + e u^2 (REFERENCE.md section 3)
        params["THR_MDL_FAC"] = float(params["MOT_THST_EXPO"])
        source += " (THR_MDL_FAC from ArduPilot MOT_THST_EXPO)"
    n_log = flog.meta.rotor_count or 0
    if not any(k in params for k in ("CA_ROTOR_COUNT", "MAV_TYPE")) and n_log in MAV_TYPE_BY_ROTORS:
        params["MAV_TYPE"] = MAV_TYPE_BY_ROTORS[n_log]  # no geometry in the log: a standard frame of its rotor count
        source += f" (standard {n_log}-rotor X frame: the log has {n_log} motors and no geometry)"
    physics, why = classify_physics(params, flog.meta.hardware, flog.meta.source_format, flog.meta.autopilot_version)
    veh = vehicle_from_params(params, name=Path(flog.meta.path).stem, origin=f"log {flog.meta.path}")
    return veh, source, physics, why


def nominal_model(flog: FlightLog, vehicle=None, *, rate_hz: float | None = None):
    """(model, missing groups, plan) for one log before identification."""
    veh, source, physics, why = resolve_vehicle(flog, vehicle)
    model, missing = nominal_for(veh, source, physics, why)
    plan = gap_plan(flog)
    if plan.mode == GapMode.AVERAGED:
        model = replace(model, interval_average=False)
    return model, missing, plan


@with_one_blas_thread  # small and skinny products: BLAS threads cost more than they give (px4mix/blas.py)
def identify_vehicle(flogs: list[FlightLog], vehicle=None, *, rate_hz: float | None = None) -> NominalModel:
    """One vehicle's nominal model identified once across its flights (the first log's parameters describe the
    vehicle). Raises InsufficientDataError when none of the logs can serve."""
    model, missing, _ = nominal_model(flogs[0], vehicle)
    sets, reasons = [], []
    for fl in flogs:
        try:
            sets.append(IdentSet.from_data(prepare(fl, model, rate_hz=rate_hz)))
        except InsufficientDataError as e:
            reasons.append(str(e))
    if not sets:
        raise InsufficientDataError("; ".join(reasons))
    if missing:
        model = identify_missing_multi(model, sets, missing)
    names = ", ".join(Path(f.meta.path).name for f in flogs)
    return replace(model, source=f"{model.source}; identified once across {len(sets)} flight(s): {names}")


def diagnose_gaps(flogs: list[FlightLog], vehicle=None, **kw) -> list[dict]:
    """Several flights of one vehicle: thrust curve, mass ratio and drag identified once across all of them, then
    each flight diagnosed against that one nominal model, so their gap sizes are comparable."""
    try:
        model = identify_vehicle(flogs, vehicle, rate_hz=kw.get("rate_hz"))
    except InsufficientDataError:
        model = None  # each log then says why on its own
    return [diagnose_gap(fl, vehicle, nominal=model, **kw) for fl in flogs]


def fitted_nominal(flog: FlightLog, vehicle=None, *, rate_hz: float | None = None,
                   nominal: NominalModel | None = None):
    """The steps before any effect: plan, nominal model, resampled data, identification, the nominal's check.
    Returns (plan, model, data, missing, reason); ``reason`` is None when a verdict can follow. Used by
    ``diagnose_gap`` and by ``px4mix inspect`` (``supports_gap``), so both say the same."""
    plan = gap_plan(flog)
    if not plan.supported:
        try:
            model = nominal_model(flog, vehicle)[0] if nominal is None else nominal
        except Px4mixError:
            model = None
        return plan, model, None, [], f"{flog.meta.path}: " + "; ".join(plan.reasons)
    model, missing, plan = nominal_model(flog, vehicle)
    if nominal is not None:
        model = replace(nominal, interval_average=model.interval_average)
        missing = []
    try:
        data = prepare(flog, model, rate_hz=rate_hz, plan=plan)
        if missing:
            model = identify_missing_multi(model, [IdentSet.from_data(data)], missing)
            data = prepare(flog, model, rate_hz=rate_hz, plan=plan)
    except InsufficientDataError as e:
        return plan, model, None, missing, str(e)
    reason = weak_nominal(data, model)
    return plan, model, data, missing, (f"{flog.meta.path}: {reason}" if reason else None)


def supports_gap(flog: FlightLog) -> dict:
    """``inspect``'s supports.gap: the plan (mode, rates, effects not testable, channels left out) and whether
    ``px4mix gap`` on this log (its own parameters) will give a verdict, with the reasons if not."""
    import warnings

    plan = gap_plan(flog)
    if not plan.supported:
        return {**plan.as_dict(), "physics": None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            plan, model, data, _, reason = fitted_nominal(flog)
        except Px4mixError as e:  # gap itself stops with this error
            return {**gap_plan(flog).as_dict(), "supported": False, "missing": [str(e)], "physics": None}
    out = plan.as_dict()
    if reason and plan.supported:
        out["missing"] = [reason.removeprefix(f"{flog.meta.path}: ")]
    out["supported"] = reason is None
    out["physics"] = model.physics.value if model is not None else None
    return out


@with_one_blas_thread  # small and skinny products: BLAS threads cost more than they give (px4mix/blas.py)
def diagnose_gap(flog: FlightLog, vehicle=None, *, n_boot: int = 200, rate_hz: float | None = None, seed: int = 0,
                 window_s: float = 1.0, rule: VerdictRule = VerdictRule(), keep: dict | None = None,
                 nominal: NominalModel | None = None, reference: FlightLog | None = None) -> dict:
    """Diagnose the sim-to-real gap of one log. ``vehicle``: a VehicleDescription, preset name or file; default
    the log's own parameters. ``nominal``: a model already identified (``identify_vehicle``, several flights);
    ``reference``: a reference flight of the same vehicle to identify it on. ``keep``: if a dict, intermediate
    objects (data, model, prep, scores) are put in it for plotting."""
    t_start = time.perf_counter()
    if nominal is None and reference is not None:
        try:
            nominal = identify_vehicle([reference], vehicle, rate_hz=rate_hz)
        except InsufficientDataError as e:
            raise InsufficientDataError(f"reference flight {reference.meta.path}: {e}") from None
    plan, model, data, missing, reason = fitted_nominal(flog, vehicle, rate_hz=rate_hz, nominal=nominal)
    base = {"log": {"path": flog.meta.path, "duration_s": flog.duration_s}, "plan": plan.as_dict()}
    if reason:
        out = unsupported(reason, model)
        if data is not None:
            out["nominal"]["notes"] = data.notes
        return sanitize({**base, **out})
    exclude = {EffectName(k): why for k, why in data.not_testable.items() if k in EffectName._value2member_map_}
    if "thrust_to_weight" in missing:  # identified on this very flight (not on a reference flight or a fleet)
        exclude[EffectName.THRUST_SCALE] = "absorbed by the identified thrust-to-weight ratio (no SIH_MASS/SIH_T_MAX)"
    unavailable = dict(exclude)
    prep = prepare_stats(data, iter_candidates(data, model, unavailable))  # one effect at a time: a lower peak
    scores, info = score_effects(prep, n_boot=n_boot, seed=seed)
    verdict = decide(scores, info, rule)
    verdict["supported"] = True
    verdict["not_testable"] = {n.value: why for n, why in unavailable.items()}
    if unavailable and verdict["effect"] == "none":
        verdict["reason"] += "; not testable on this log: " + ", ".join(
            f"{n.value} ({why})" for n, why in unavailable.items())
    lead = verdict.get("leading", verdict["effect"])
    winner = next((s for s in scores if s.name.value == lead), None)
    checks, shrink_d, setfit = None, None, None
    if winner is not None:
        checks = residual_checks(prep, winner, [s for s in scores if s is not winner])
        setfit = forward_select(prep, scores, winner, info["n_eff"], n_boot=n_boot, seed=seed,
                                noise_floor=data.white_noise_floor())
        compose_verdict(verdict, prep, setfit, scores)
        shrink_d = shrink_gap(prep, model, setfit, window_s=window_s)
        p = verdict["members"][0]
        shrink_d.update({"effect": p["effect"], "effects": [m["effect"] for m in verdict["members"]],
                         "params": p["params"], "param_intervals": p["param_intervals"],
                         "fitted": "; ".join(m["summary"] for m in verdict["members"])})
    else:
        n = len(prep.rows) * prep.y.shape[1]
        rms = float(np.sqrt(prep.s0.sum() / n))
        shrink_d = {"metric": "heldout_residual_rms", "before": rms, "after": rms, "fraction": 0.0,
                    "note": "no effect added (verdict none)"}
        verdict.update({"also": [], "onset_s": None, "rotor_index": None, "share": None, "share_ci": None})
    apply_confidence(verdict, shrink_d, scores, info)
    # the secondaries from the set's evidence, before the primary's own ambiguity caps it: a rotor drag beside a
    # battery sag the voltage cannot tell from a thrust scale is no less sure for it (tuning suites: 4/4 right)
    apply_secondary_confidence(verdict)
    lead = verdict.get("leading", verdict["effect"])
    if verdict.get("kind") in ("effect", "ambiguous") and any(
            m["effect"] == lead and m.get("ambiguous_with") for m in verdict.get("members", [])):
        verdict["confidence"] = min(verdict["confidence"], SCALE_AMBIGUOUS_CONFIDENCE)
    members = {m["effect"]: m for m in verdict.pop("members", [])}
    where_d = where_gap(data, model)
    effects = [effect_entry(prep, s, members.get(s.name.value)) for s in scores]
    effects += [{"name": n.value, "testable": False, "reason": why} for n, why in unavailable.items()]
    out = {
        **base,
        "verdict": verdict,
        "effects": effects,
        "where": where_d["regimes"],
        "where_detail": {k: v for k, v in where_d.items() if k != "regimes"},
        "shrink": shrink_d,
        "nominal": {**model.summary(), "missing_in_description": missing, "notes": data.notes,
                    "timing_alignment_s": data.alignment_s},
        "residual_checks": checks,
        "selection": {**info, "forward": setfit.history if setfit is not None else []},
        "data": {"mode": data.mode.value, "channels_left_out": [c for c, k in zip(CHANNELS, data.channel_ok) if not k],
                 "grid_rate_hz": 1.0 / data.dt_s, "motor_rate_hz": data.motor_rate_hz, "lowpass_hz": data.fc_hz,
                 "seconds_used": float(len(prep.rows) * data.dt_s), "blocks": prep.n_blocks},
        "runtime_s": time.perf_counter() - t_start,
    }
    if keep is not None:
        keep.update({"data": data, "model": model, "prep": prep, "scores": scores, "set": setfit})
    return sanitize(out)


def compose_verdict(verdict: dict, prep: Prepared, fit: SetFit, scores: list[EffectScore]) -> None:
    """Primary effect (largest share of the gap) plus secondaries (``also``) from the selected set."""
    by_name = {s.name: s for s in scores}
    members = []
    for i, m in enumerate(fit.members):
        c = prep.cands[m.name][m.cand]
        params, pci = dict(fit.params[i]), dict(fit.param_ci[i])
        sc = by_name.get(m.name)
        if len(fit.members) == 1 and sc is not None and sc.candidate == m.cand:
            params, pci = dict(sc.params), dict(sc.param_ci)  # single effect: grid-refined estimates
        onset = {"onset_s": c.onset_s, "onset_ci": c.onset_ci}
        members.append({"effect": m.name.value, "motor": _int(params.get("motor")),
                        "rotor_index": _int(params.get("rotor_index")),
                        "share": fit.shares[i], "share_ci": list(fit.share_ci[i]), "keep_freq": fit.keep_freq[i],
                        "params": params, "param_intervals": pci, "onset_s": c.onset_s, "onset_ci": c.onset_ci,
                        "summary": describe_params(m.name, params, pci, onset)})
    members.sort(key=lambda d: -d["share"])
    _mark_scale_ambiguity(verdict, members, fit.scale_test)
    _mark_alternatives(verdict, members, fit.alternatives)
    for h in fit.history:
        if h.get("replaces"):
            verdict["reason"] += f"; {h['candidate']} replaces {h['replaces']}: {h['reason']}"
    verdict["members"] = members
    p = members[0]
    if verdict["kind"] == "effect":
        if p["effect"] != verdict["effect"]:
            verdict["reason"] += (f"; with the other effects in the set, {p['effect']} takes the largest share of "
                                  f"the gap ({100 * p['share']:.0f} %) and is named primary")
        verdict["effect"] = p["effect"]
    for k in ("motor", "rotor_index", "onset_s", "share", "share_ci"):
        verdict[k] = p[k] if verdict["kind"] == "effect" else None
    if verdict["kind"] == "effect":
        verdict["summary"] = p["summary"]
        if p.get("ambiguous_with"):  # the primary itself may as well be another effect: say which, and how to tell
            verdict["ambiguous_with"] = list(p["ambiguous_with"])
            verdict["separating_manoeuvre"] = p["separating_manoeuvre"]
    verdict["also"] = [{"effect": m["effect"], "motor": m["motor"], "rotor_index": m["rotor_index"],
                        "share": m["share"], "share_ci": m["share_ci"], "params": m["params"],
                        "onset_s": m["onset_s"], "keep_freq": m["keep_freq"], "summary": m["summary"]}
                       for m in (members[1:] if verdict["kind"] == "effect" else
                                 [x for x in members if x["effect"] not in verdict.get("ambiguous_with", [])])]
    for a, m in zip(verdict["also"], members[1:] if verdict["kind"] == "effect" else []):
        if m.get("ambiguous_with"):
            a.update({"ambiguous_with": m["ambiguous_with"], "separating_manoeuvre": m["separating_manoeuvre"]})


SCALE_PAIR = ("thrust_scale", "mass_change")
MOMENT_GATE = SelectionRule().max_moment_rest_for_scale
SCALE_AMBIGUOUS_CONFIDENCE = 0.5  # a primary that may as well be the other scale: at most a coin's worth


def _mark_scale_ambiguity(verdict: dict, members: list[dict], test: dict | None) -> None:
    """Flag a thrust scale or mass change that the log's moments cannot tell from the other (scale.scale_authority):
    the member names the better force-channel fit, ``ambiguous_with`` the other, with the separating manoeuvre."""
    verdict["scale_test"] = test
    if test is None or test["separable"]:
        return
    for m in members:
        if m["effect"] in SCALE_PAIR:
            other = SCALE_PAIR[1 - SCALE_PAIR.index(m["effect"])]
            m["ambiguous_with"] = [other]
            m["separating_manoeuvre"] = SEPARATING_MANOEUVRES[frozenset(SCALE_PAIR)]
            ci = test["moment_over_force_ci95"]
            why = ("the moment channels are not in this log" if not test["moments_logged"] else
                   f"moment/force scale CI {ci[0]:.2f}..{ci[1]:.2f} lies outside 0..1: the moments contradict both "
                   f"readings" if not test.get("ratio_plausible", True) else
                   f"the moment channels keep {test['moment_rest_over_noise_power']:.0f} noise powers the set does "
                   f"not explain" if test["timing_member"] and test["moment_rest_over_noise_power"] > MOMENT_GATE else
                   f"moment/force scale CI {test['moment_over_force_ci95'][0]:.2f}..{test['moment_over_force_ci95'][1]:.2f}")
            verdict["reason"] += (
                f"; {m['effect']} or {other}: not separable on this log ({why}; moment/force scale "
                f"{test['moment_over_force']:.2f}, 1 = thrust error, 0 = mass change); to separate: "
                f"{m['separating_manoeuvre']}")


def _mark_alternatives(verdict: dict, members: list[dict], alternatives: list[dict]) -> None:
    """Flag a member another effect fits as well held out (scale.voltage_alternatives: a thrust scale or battery
    sag where the voltage hardly varies): ``ambiguous_with`` the other, with the separating manoeuvre."""
    for a in alternatives:
        for m in members:
            if m["effect"] != a["effect"]:
                continue
            m["ambiguous_with"] = sorted(set(m.get("ambiguous_with", [])) | {a["ambiguous_with"]})
            man = SEPARATING_MANOEUVRES.get(frozenset({a["effect"], a["ambiguous_with"]}), "")
            m["separating_manoeuvre"] = "; ".join(x for x in (m.get("separating_manoeuvre"), man) if x)
            verdict["reason"] += (f"; {a['effect']} or {a['ambiguous_with']}: not separable on this log (the other "
                                  f"in its place fits within {abs(a['alternative_worse_by_noise_powers']):.1f} noise "
                                  f"powers held out); to separate: {man}")


def _int(x):
    return None if x is None else int(round(x))


def effect_entry(prep: Prepared, s: EffectScore, member: dict | None) -> dict:
    c = prep.cands[s.name][s.candidate]
    onset = {"onset_s": c.onset_s, "onset_ci": c.onset_ci}
    return {
        "name": s.name.value,
        "heldout_reduction": s.heldout_reduction,
        "ci": list(s.ci),
        "bic_weight": s.bic_weight,
        "selection_freq": s.selection_freq,
        "bic": s.bic,
        "n_params": s.n_params,
        "params": s.params,
        "param_intervals": s.param_ci,
        "motor": _int(s.params.get("motor")),
        "rotor_index": _int(s.params.get("rotor_index")),
        "onset_s": c.onset_s,
        "onset_ci": c.onset_ci,
        "in_set": member is not None,
        "share": member["share"] if member else 0.0,
        "share_ci": member["share_ci"] if member else None,
        "summary": describe_params(s.name, s.params, s.param_ci, onset),
    }


def unsupported(reason: str, model) -> dict:
    return {
        "verdict": {"effect": "none", "motor": None, "rotor_index": None, "onset_s": None, "also": [],
                    "confidence": 0.0, "ambiguous_with": [], "supported": False,
                    "kind": "unsupported", "reason": f"this log cannot support a verdict: {reason}"},
        "effects": [],
        "where": [],
        "shrink": {"metric": None, "before": None, "after": None, "fraction": None},
        "nominal": model.summary() if model is not None else {},
    }


def describe_params(name: EffectName, params: dict, ci: dict, onset: dict | None = None) -> str:
    text = _describe(name, params, ci)
    if onset and onset.get("onset_s") is not None:
        std = (onset.get("onset_ci") or {}).get("std")
        text += f" from t = {onset['onset_s']:.2f} s" + (f" +- {std:.2f} s" if std is not None else "")
    return text


def _describe(name: EffectName, params: dict, ci: dict) -> str:
    def pm(k, scale=1.0, unit="", fmt=".3g"):
        v = params.get(k)
        if v is None:
            return ""
        s = ci.get(k, {}).get("std")
        tail = f" +- {scale * s:.2g}" if s is not None else ""
        return f"{scale * v:{fmt}}{tail}{unit}"

    if name == EffectName.MOTOR_WEAK:
        return (f"motor {int(params['motor'])} (CA_ROTOR{int(params['rotor_index'])}) efficiency "
                f"{pm('efficiency', fmt='.2f')}")
    if name == EffectName.THRUST_SCALE:
        return f"thrust scale {pm('thrust_scale', fmt='.3f')}"
    if name == EffectName.BATTERY_SAG:
        return f"thrust ~ (V/V_ref)^{pm('voltage_exponent', fmt='.2f')}, scale at V_ref {pm('thrust_scale_at_v_ref', fmt='.3f')}"
    if name == EffectName.MOTOR_LAG:
        return f"motor time constant {pm('tau_s', 1000, ' ms', '.0f')}"
    if name == EffectName.ACTUATOR_DELAY:
        return f"actuator delay {pm('delay_s', 1000, ' ms', '.0f')}"
    if name == EffectName.COM_OFFSET:
        return f"centre of mass x {pm('com_x_m', 1000, ' mm', '.1f')}, y {pm('com_y_m', 1000, ' mm', '.1f')}"
    if name == EffectName.GROUND_EFFECT:
        return (f"thrust +{pm('thrust_increase_at_1R', 100, ' %', '.1f')} at z=R, "
                f"+{pm('thrust_increase_at_2R', 100, ' %', '.1f')} at 2R, +{pm('thrust_increase_at_5R', 100, ' %', '.1f')} at 5R")
    if name == EffectName.WIND:
        return (f"horizontal force N {pm('force_north_mps2', unit=' m/s^2')}, E {pm('force_east_mps2', unit=' m/s^2')}"
                f" (towards {params.get('force_heading_deg', float('nan')):.0f} deg)")
    if name == EffectName.ROTOR_DRAG:
        text = f"H-force coefficient {pm('c_h_n_per_mps_per_rotor_at_max_speed')} N/(m/s) per rotor at max speed"
        if "c_axial_n_per_mps_per_rotor_at_max_speed" in params:
            text += f", axial {pm('c_axial_n_per_mps_per_rotor_at_max_speed')}, at the hubs"
        return text
    if name == EffectName.FRAME_DRAG:
        return f"quadratic frame drag {pm('c_quad_n_per_mps2')} N/(m/s)^2"
    if name == EffectName.BLADE_FLAPPING:
        return f"flapping moment {pm('k_flap_nm_per_mps_per_rotor_at_max_speed')} N m/(m/s) per rotor at max speed"
    if name == EffectName.TRANSLATIONAL_LIFT:
        return f"translational lift {pm('k_h_n_per_mps2_per_rotor')} N/(m/s)^2 per rotor"
    if name == EffectName.MASS_CHANGE:
        if "mass_before_onset_kg" in params:
            return (f"mass {pm('mass_before_onset_kg', fmt='.3f')} kg -> {pm('mass_kg', fmt='.3f')} kg "
                    f"(change {pm('mass_change_kg', fmt='+.3f')} kg)")
        return f"mass {pm('mass_kg', fmt='.3f')} kg (change {pm('mass_change_kg', fmt='+.3f')} kg)"
    return ""


def sanitize(x):
    """JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {str(k): sanitize(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [sanitize(v) for v in x]
    if isinstance(x, np.ndarray):
        return sanitize(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x
