"""What a flight log contains and which px4mix commands it can serve: ``inspect_log`` (JSON-ready dict) and
``format_inspect`` (the human summary ``px4mix inspect`` prints).

``supports`` says, for each later command, whether the log can serve it and what is missing otherwise:
  fit     multicopter, >= MIN_FIT_IN_AIR_S in the air, motor commands (motor_output or motor_demand) logged
          at >= MIN_FIT_MOTOR_RATE_HZ, attitude, body rates and a translational signal (velocity,
          acceleration or specific force) for the kinematic wrench.
  gap     exactly what ``px4mix gap`` will do: px4mix.gap.segments.gap_plan (>= 8 s usable in the air, motor
          outputs at >= 4 Hz, attitude, body rates, velocity), with its mode (full_rate / averaged), the effects
          not testable at this rate and the channels left out.
  sim     a multicopter vehicle description can be built from the log's PX4 parameters.
  export  a mixer fitted from this log (so: fit is supported).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError, Px4mixError
from px4mix.flightlog import FlightLog, SignalName

# PX4's default logger profile logs actuator topics at ~10 Hz; the attitude loop's bandwidth is ~10 Hz, so a
# command sampled below 20 Hz aliases the very corrections a mixer fit is about (REFERENCE.md section 3).
MIN_FIT_MOTOR_RATE_HZ = 20.0
MIN_FIT_IN_AIR_S = 10.0  # s: at least a few hundred samples at the minimum rate, several manoeuvres
MAX_LISTED_MESSAGES = 20

PARAMS_OF_INTEREST = (
    "MAV_TYPE", "SYS_AUTOSTART", "CA_AIRFRAME", "CA_ROTOR_COUNT", "THR_MDL_FAC", "MPC_THR_HOVER", "MC_AIRMODE",
    "MC_BAT_SCALE_EN", "BAT1_N_CELLS", "BAT_N_CELLS", "BAT1_V_CHARGED", "BAT1_V_EMPTY", "BAT1_R_INTERNAL",
    "SDLOG_PROFILE", "PWM_MAIN_MIN", "PWM_MAIN_MAX", "PWM_MIN", "PWM_MAX", "UAVCAN_ENABLE", "SIH_MASS",
    "SIH_T_MAX", "MOT_THST_EXPO", "MOT_PWM_MIN", "MOT_PWM_MAX", "MOT_SPIN_MIN", "FRAME_CLASS", "FRAME_TYPE",
)
ROTOR_PARAMS = ("PX", "PY", "PZ", "CT", "KM")


def _r(x, nd: int = 3):
    return None if x is None else round(float(x), nd)


def _battery(log: FlightLog) -> dict:
    out = {"v_min": None, "v_max": None, "v_start": None, "v_end": None, "current_max_a": None, "source": None}
    if log.has(SignalName.BATTERY_VOLTAGE):
        s = log[SignalName.BATTERY_VOLTAGE]
        v = s.values[:, 0]
        v = v[np.isfinite(v)]
        if v.size:
            out.update(v_min=_r(v.min()), v_max=_r(v.max()), v_start=_r(v[0]), v_end=_r(v[-1]), source=s.source)
    if log.has(SignalName.BATTERY_CURRENT):
        a = log[SignalName.BATTERY_CURRENT].values[:, 0]
        a = a[np.isfinite(a)]
        if a.size:
            out["current_max_a"] = _r(a.max())
    return out


def _params(log: FlightLog) -> dict:
    p = log.meta.params
    out = {k: p[k] for k in PARAMS_OF_INTEREST if k in p}
    for i in range(log.meta.rotor_count or 0):
        for f in ROTOR_PARAMS:
            if f"CA_ROTOR{i}_{f}" in p:
                out[f"CA_ROTOR{i}_{f}"] = p[f"CA_ROTOR{i}_{f}"]
    return {k: _r(v, 6) for k, v in out.items()}


def _multicopter_in_air_s(log: FlightLog) -> float:
    segs = log.segments
    total = segs.in_air_s
    for a, b in segs.in_air:
        for c, d in segs.fixed_wing:
            total -= max(0.0, min(b, d) - max(a, c))
    return max(total, 0.0)


def _supports(log: FlightLog, warnings: list[str]) -> dict:
    meta = log.meta
    mc_air = _multicopter_in_air_s(log)
    base = []
    if meta.vehicle_type not in ("multicopter", "vtol"):
        base.append(f"vehicle type is {meta.vehicle_type}, not a multicopter")
    if not log.segments.armed and log.has(SignalName.ARMED):
        base.append("never armed")
    motor = next((n for n in (SignalName.MOTOR_OUTPUT, SignalName.MOTOR_DEMAND) if log.has(n)), None)
    state_missing = [n.value for n in (SignalName.ATTITUDE_Q, SignalName.ANGULAR_VELOCITY) if not log.has(n)]
    translational = any(log.has(n) for n in (SignalName.VELOCITY_NED, SignalName.ACCELERATION_NED,
                                                 SignalName.SPECIFIC_FORCE))

    fit = list(base)
    if mc_air < MIN_FIT_IN_AIR_S:
        fit.append(f"{mc_air:.1f} s of multicopter flight, need >= {MIN_FIT_IN_AIR_S:.0f} s")
    if motor is None:
        fit.append("no motor commands (actuator_outputs / actuator_motors or equivalent)")
    elif log[motor].rate_hz < MIN_FIT_MOTOR_RATE_HZ:
        fit.append(f"motor commands at {log[motor].rate_hz:.0f} Hz, need >= {MIN_FIT_MOTOR_RATE_HZ:.0f} Hz")
    fit += [f"no {m}" for m in state_missing]
    if not translational:
        fit.append("no velocity, acceleration or specific force")
    if not meta.rotor_count:
        fit.append("rotor count unknown")

    from px4mix.gap.segments import gap_plan  # numpy only; the nominal check below needs scipy

    plan = gap_plan(log)
    if plan.supported:
        from px4mix.gap.diagnose import supports_gap  # the very steps `px4mix gap` takes: the two always agree

        gap = supports_gap(log)
    else:
        gap = {**plan.as_dict(), "physics": None}

    sim, sim_notes = [], []
    if meta.vehicle_type not in ("multicopter", "vtol"):
        sim.append(f"vehicle type is {meta.vehicle_type}, not a multicopter")
    elif meta.autopilot != "px4" or not meta.params:
        sim.append("no PX4 parameters to describe the vehicle (give a vehicle file or preset instead)")
    else:
        from px4mix.vehicle import vehicle_from_params

        try:
            v = vehicle_from_params(meta.params, name=Path(meta.path).stem, origin="log")
            defaults = sorted(k for k, src in v.sources.items() if str(src).startswith(("PX4 default", "assumed")))
            if defaults:
                sim_notes.append(f"PX4 defaults used for {', '.join(defaults)}")
        except Px4mixError as e:
            sim.append(f"vehicle description from the log's parameters fails: {e}")

    export = [] if not fit else ["needs a mixer fitted from this log, and fit is not supported"]
    return {
        "fit": {"supported": not fit, "missing": fit},
        "gap": gap,
        "sim": {"supported": not sim, "missing": sim, "notes": sim_notes},
        "export": {"supported": not export, "missing": export},
    }


def _warnings(log: FlightLog) -> list[str]:
    meta, segs = log.meta, log.segments
    out = list(meta.warnings)
    out += [f"file damage: {c}" for c in meta.corruption]
    for name in (SignalName.MOTOR_OUTPUT, SignalName.MOTOR_DEMAND):
        if log.has(name) and 0 < log[name].rate_hz < MIN_FIT_MOTOR_RATE_HZ:
            what = "motor outputs" if name == SignalName.MOTOR_OUTPUT else "motor demands"
            out.append(f"{what} logged at {log[name].rate_hz:.0f} Hz: too sparse to fit a mixer (need >= "
                       f"{MIN_FIT_MOTOR_RATE_HZ:.0f} Hz; PX4: SDLOG_PROFILE high rate or system identification)")
    if not (log.has(SignalName.MOTOR_OUTPUT) or log.has(SignalName.MOTOR_DEMAND)):
        out.append("no motor outputs in the log: a mixer cannot be fitted from it")
    if log.has(SignalName.ARMED) and not segs.armed:
        out.append("never armed: the log holds no flight")
    elif segs.armed and not segs.in_air:
        out.append("armed but never in the air: a ground-only log")
    if meta.vehicle_type in ("fixed_wing", "ground"):
        out.append(f"vehicle type is {meta.vehicle_type}: px4mix models multicopter mixers")
    fw = sum(b - a for a, b in segs.fixed_wing)
    if fw > 0:
        out.append(f"VTOL flew {fw:.1f} s as a fixed wing: those intervals are not multicopter data")
    if meta.dropouts:
        total = sum(d.duration_s for d in meta.dropouts)
        out.append(f"{len(meta.dropouts)} logging dropouts, {total:.3f} s in total")
    return out


def inspect_log(log: FlightLog) -> dict:
    """JSON-ready summary: format, vehicle, duration, flight, signals, battery, parameters, warnings, supports."""
    meta, segs = log.meta, log.segments
    warnings = _warnings(log)
    messages = [m for m in meta.messages if m.level in ("emergency", "alert", "critical", "error", "warning")]
    signals = [
        {"name": s.name.value, "rate_hz": _r(s.rate_hz), "n": len(s), "source": s.source, "units": s.units,
         "columns": list(s.columns), "t0_s": _r(s.t_s[0]) if len(s) else None,
         "t1_s": _r(s.t_s[-1]) if len(s) else None}
        for s in log.signals.values()
    ]
    return {
        "file": Path(meta.path).name,
        "format": meta.source_format,
        "autopilot": meta.autopilot,
        "autopilot_version": meta.autopilot_version,
        "hardware": meta.hardware,
        "vehicle_type": meta.vehicle_type,
        "rotor_count": meta.rotor_count,
        "duration_s": _r(log.duration_s),
        "header_duration_s": _r(meta.header_duration_s),
        "armed_s": _r(sum(b - a for a, b in segs.armed)),
        "in_air_s": _r(segs.in_air_s),
        "in_air_source": segs.in_air_source,
        "flights": [{"takeoff_s": _r(a), "landing_s": _r(b), "duration_s": _r(b - a)} for a, b in segs.in_air],
        "fixed_wing_s": _r(sum(b - a for a, b in segs.fixed_wing)),
        "signals": signals,
        "battery": _battery(log),
        "params_of_interest": _params(log),
        "param_count": len(meta.params),
        "params_changed": [{"t_s": _r(c["t_s"]), "name": c["name"], "value": _r(c["value"], 6)}
                           for c in meta.extra.get("changed_params", [])],
        "messages": {
            "count": len(meta.messages),
            "warnings_and_errors": [{"t_s": _r(m.t_s), "level": m.level, "text": m.text}
                                    for m in messages[:MAX_LISTED_MESSAGES]],
        },
        "dropouts": {"count": len(meta.dropouts), "total_s": _r(sum(d.duration_s for d in meta.dropouts))},
        "corruption": list(meta.corruption),
        "assumptions": list(meta.assumptions),
        "warnings": warnings,
        "supports": _supports(log, warnings),
    }


def format_inspect(report: dict) -> str:
    """The human-readable summary of an inspect_log report."""
    r = report
    lines = [
        f"{r['file']}: {r['format']} log, {r['autopilot']} {r['autopilot_version'] or ''}".rstrip(),
        f"  vehicle    {r['vehicle_type']}, {r['rotor_count'] or '?'} rotors, hardware {r['hardware'] or 'unknown'}",
        f"  duration   {r['duration_s']:.1f} s, armed {r['armed_s']:.1f} s, in air {r['in_air_s']:.1f} s "
        f"({r['in_air_source']})",
    ]
    for f in r["flights"]:
        lines.append(f"    flight   {f['takeoff_s']:.2f} -> {f['landing_s']:.2f} s ({f['duration_s']:.1f} s)")
    b = r["battery"]
    if b["v_min"] is not None:
        cur = f", up to {b['current_max_a']:.1f} A" if b["current_max_a"] is not None else ""
        lines.append(f"  battery    {b['v_start']:.2f} -> {b['v_end']:.2f} V (range {b['v_min']:.2f}-{b['v_max']:.2f} V{cur})")
    lines.append(f"  signals    {len(r['signals'])}")
    for s in r["signals"]:
        lines.append(f"    {s['name']:<26} {s['rate_hz']:>8.1f} Hz  {s['n']:>6}  {s['source']}")
    if r["params_of_interest"]:
        lines.append("  params     " + ", ".join(f"{k}={v:g}" for k, v in r["params_of_interest"].items()))
    for c in r["params_changed"]:
        lines.append(f"  changed    {c['t_s']:8.2f} s {c['name']} = {c['value']:g}")
    for m in r["messages"]["warnings_and_errors"]:
        lines.append(f"  message    {m['t_s']:8.2f} s {m['level']}: {m['text']}")
    for a in r["assumptions"]:
        lines.append(f"  assumed    {a}")
    for w in r["warnings"]:
        lines.append(f"  WARNING    {w}")
    for cmd, s in r["supports"].items():
        state = "yes" if s["supported"] else "no: " + "; ".join(s["missing"])
        if cmd == "gap" and s["supported"] and (s.get("not_testable") or s.get("channels_left_out")):
            extra = [f"{s['mode']} mode"] if s.get("mode") == "averaged" else []
            extra += [f"{', '.join(s['not_testable'])} not testable"] if s.get("not_testable") else []
            extra += [f"channels {', '.join(s['channels_left_out'])} left out"] if s.get("channels_left_out") else []
            state += f" ({'; '.join(extra)})"
        lines.append(f"  {cmd:<10} {state}")
    return "\n".join(lines)


def require_support(log: FlightLog, command: str) -> None:
    """Raise InsufficientDataError (exit 5) naming the file and every reason if ``log`` cannot serve ``command``
    ('fit', 'gap', 'sim' or 'export'); for commands to call before they start work."""
    report = inspect_log(log)
    if command not in report["supports"]:
        raise ConfigError(f"unknown command '{command}' (one of {', '.join(report['supports'])})")
    s = report["supports"][command]
    if not s["supported"]:
        raise InsufficientDataError(f"{log.meta.path}: cannot serve '{command}': {'; '.join(s['missing'])}")
