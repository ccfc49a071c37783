"""The log's attitude dynamics as evidence beside gap's verdict (issue 16, item 4).

gap names timing effects (``actuator_delay``, ``motor_lag``) from the translational and rotational residuals;
ident (px4mix.ident.evidence) fits the rate plant's delay and motor time constant with calibrated 95 % intervals.
Here they meet: per timing effect, whether ident sees more delay, or a motor lag other than the nominal one, and whether
that agrees with gap naming the effect. The nominal delay is gap's own timing alignment (the stamping shift it
treats as part of the nominal; an actuator delay is reported whole, that shift included), the nominal motor time
constant gap's ``motor_tau_s``. Roll and pitch only: yaw's moment is too weak in most flights to split the lag.

This is reported evidence, not a vote: the verdict and its calibrated confidence are left as they are (no
calibration of a combined rule has been measured).
"""

from __future__ import annotations

from px4mix.flightlog import FlightLog

SCHEMA = "px4mix.gap.ident_evidence/1"
TIMING_EFFECTS = ("actuator_delay", "motor_lag")
AXES = ("roll", "pitch")


# which ident verdicts show the effect: a delay beyond the nominal timing; a motor time constant off the nominal
# either way (gap's motor_lag is "a tau instead of the nominal one", slower or faster)
SHOWN_BY = {"actuator_delay": ("more",), "motor_lag": ("more", "less"), "lag": ("more", "less")}


def _ident_status(per_axis: dict, effect: str) -> tuple[str, str]:
    """(shows_it | shows_none | cannot_tell, which ident quantity decided) over the axes."""
    told = {ax: v[effect]["verdict"] for ax, v in per_axis.items() if v[effect]["verdict"] != "cannot_tell"}
    what = effect
    if not told:  # delay and tau not split: only their sum speaks
        told = {ax: v["lag"]["verdict"] for ax, v in per_axis.items() if v["lag"]["verdict"] != "cannot_tell"}
        what = "lag"
    if not told:
        return "cannot_tell", what
    return ("shows_it" if any(v in SHOWN_BY[what] for v in told.values()) else "shows_none"), what


def timing_evidence(flog: FlightLog, result: dict, axes: tuple[str, ...] = AXES) -> dict:
    """Ident's rate-plant evidence on the timing effects of gap ``result`` (diagnose_gap's dict for ``flog``)."""
    from px4mix.ident.evidence import lag_verdicts, rate_plant_evidence, summary_line

    nominal = result.get("nominal") or {}
    tau_s = float(nominal.get("motor_tau_s") or 0.0)
    delay_s = float(nominal.get("timing_alignment_s") or 0.0)
    ev = rate_plant_evidence([flog], axes)
    per_axis = lag_verdicts(ev, tau_s, delay_s)
    verdict = result.get("verdict") or {}
    named = {verdict.get("effect")} | {a["effect"] for a in verdict.get("also", [])}
    effects = {}
    for effect in TIMING_EFFECTS:
        status, what = _ident_status(per_axis, effect)
        gap_names = effect in named
        agreement = "cannot_tell" if status == "cannot_tell" else \
            "agrees" if (status == "shows_it") == gap_names else "disagrees"
        effects[effect] = {"gap_names_it": gap_names, "ident": status, "decided_by": what, "agreement": agreement,
                           "per_axis": {ax: v[what] for ax, v in per_axis.items()}}
    return {"schema": SCHEMA, "nominal_tau_s": tau_s, "nominal_delay_s": delay_s, "effects": effects,
            "axes": {ax: summary_line(ev, ax) for ax in ev["axes"]}, "caveats": ev.get("caveats", [])}


def summary_lines(evidence: dict) -> list[str]:
    lines = [f"ident rate plant (nominal delay {1e3 * evidence['nominal_delay_s']:.1f} ms, motor tau "
             f"{1e3 * evidence['nominal_tau_s']:.1f} ms):"]
    lines += [f"    {text}" for text in evidence["axes"].values()]
    for effect, e in evidence["effects"].items():
        said = "gap names it" if e["gap_names_it"] else "gap does not name it"
        shown = {"shows_it": "show it", "shows_none": "show none", "cannot_tell": "cannot tell"}[e["ident"]]
        via = " (from delay + tau)" if e["decided_by"] == "lag" else ""
        lines.append(f"  {effect}: {said}; the dynamics {shown}{via}: {e['agreement'].replace('_', ' ')}")
    return lines
