"""`ident --against`: identify the same rate-plant model on a real log and on the simulator, and say where they differ.

The simulator side is a simulator log given as a file, or the simulator's replay of the real log's own mission
(px4mix.sim.replay) with a vehicle description (preset, .params, .toml, .ulg, or ``log`` for the log's parameters).
Per axis the physical parameters (gain K, motor time constant tau, delay, constant input offset) are compared;
a parameter either side could not resolve never counts as a difference. Each side's 95 % interval is its
physical.intervals interval (jackknife + model-form spread + delay time-stamp quantisation), the difference's
interval is diff +- sqrt(h_real^2 + h_sim^2) with h each side's 95 % half-width (independent flights),
and a parameter "differs" when that interval excludes 0. The differences are mapped to the simulator effects that
produce them (gap evidence): delay and motor lag show up as phase, a CoM offset or steady wind as an input offset,
a thrust or inertia error as gain.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from px4mix.ident.data import AXES

log = logging.getLogger(__name__)

PARAMS = {  # physical parameter -> (interval key, what produces a difference)
    "K": ("K", ["thrust_scale", "motor_weak", "battery_sag", "inertia (SIH_IXX/IYY/IZZ)"], "gain"),
    "tau_s": ("tau_s", ["motor_lag"], "phase (motor lag)"),
    "delay_s": ("delay_s", ["actuator_delay"], "phase (transport delay)"),
    "input_offset": ("offset", ["com_offset", "wind"], "input offset"),
}


def _sim_logs(logs, against: str, cfg):
    """(FlightLogs of the simulator side, description)."""
    from px4mix.logs import read_log

    p = Path(against)
    if p.suffix.lower() in (".ulg", ".tlog", ".bin", ".csv", ".log"):  # a log; a vehicle from a ULog is 'log'
        return [read_log(p)], f"simulator log {p}"
    from px4mix.sim.replay import replay
    from px4mix.vehicle import load_vehicle

    vehicle = None if against == "log" else load_vehicle(against)
    out = []
    for lg in logs:
        res, plan = replay(lg, vehicle, seed=cfg.seed)
        out.append(res.flightlog)
    name = "the log's own parameters" if vehicle is None else vehicle.name
    return out, f"px4mix simulator replay of the same mission(s) with vehicle {name} ({plan.source})"


def _half(ci: dict | None) -> float:
    """95 % half-width of one side's interval (physical.intervals' half_width; else 1.96 se)."""
    if not ci:
        return float("nan")
    if ci.get("half_width") is not None:
        return float(ci["half_width"])
    return 1.96 * ci["se"] if ci.get("se") is not None else float("nan")


def _param_row(real: dict, sim: dict, key: str, ci_key: str) -> dict | None:
    rv, sv = real.get(key), sim.get(key)
    if rv is None or sv is None:
        return None
    rci = real.get("intervals", {}).get(ci_key)
    sci = sim.get("intervals", {}).get(ci_key)
    h_r, h_s = _half(rci), _half(sci)
    diff = rv - sv
    half = math.sqrt(h_r ** 2 + h_s ** 2) if math.isfinite(h_r) and math.isfinite(h_s) else float("nan")
    lo, hi = (diff - half, diff + half) if math.isfinite(half) else (None, None)
    return {"real": rv, "sim": sv, "diff": diff, "ratio": (rv / sv) if sv else None,
            "real_ci95": rci["ci95"] if rci else None, "sim_ci95": sci["ci95"] if sci else None,
            "ci95": [lo, hi], "differs": bool(lo is not None and (lo > 0 or hi < 0))}


def compare_physical(real_axes: dict, sim_axes: dict) -> dict:
    """Per-axis parameter differences. ``gap_evidence``: each difference whose 95 % interval excludes 0, with the
    difference, its interval and both sides' intervals; ``cannot_tell``: each parameter either side could not
    resolve (search bound, < 100 Hz, gain through 0), which is evidence neither way."""
    out, evidence, cannot = {}, [], []
    for ax in AXES:
        r = (real_axes.get(ax) or {}).get("physical")
        s = (sim_axes.get(ax) or {}).get("physical")
        if not r or not s or "error" in r or "error" in s:
            continue
        rows = {}
        for key, (ci_key, effects, what) in PARAMS.items():
            row = _param_row(r, s, key, ci_key)
            if row is None:
                continue
            res_key = {"K": "K", "tau_s": "tau_s", "delay_s": "delay_s"}.get(key)
            both = res_key is None or (r.get("resolved", {}).get(res_key, True) and
                                       s.get("resolved", {}).get(res_key, True))
            row["resolved_both"] = bool(both)
            row["differs"] = bool(row["differs"] and both)  # an unresolved estimate is no evidence
            rows[key] = row
            if row["differs"]:
                evidence.append({"axis": ax, "parameter": key, "effects": effects, "why": f"{what}: real "
                                 f"{row['real']:.4g} vs sim {row['sim']:.4g}", "diff": row["diff"],
                                 "diff_ci95": row["ci95"], "real_ci95": row["real_ci95"],
                                 "sim_ci95": row["sim_ci95"]})
            elif not both:
                sides = [name for name, d in (("real", r), ("sim", s))
                         if not d.get("resolved", {}).get(res_key, True)]
                cannot.append({"axis": ax, "parameter": key, "effects": effects,
                               "why": "not resolved on the " + " and ".join(sides) + " side"})
        bw_r, bw_s = r.get("motor_bandwidth_hz"), s.get("motor_bandwidth_hz")
        out[ax] = {"parameters": rows, "motor_bandwidth_hz": {"real": bw_r, "sim": bw_s}}
    return {"axes": out, "gap_evidence": evidence, "cannot_tell": cannot}


def compare_against(logs, against: str, cfg, out_dir=None) -> dict:
    """Identify ``logs`` (real) and their simulator counterpart with the same configuration; compare."""
    from dataclasses import replace

    from px4mix.ident.data import Loop
    from px4mix.ident.run import identify

    sim_logs, desc = _sim_logs(logs, against, cfg)
    c = replace(cfg, loop=Loop.RATE, physical=True, intervals=True, models=("arx",))
    real = identify(logs, c)
    sim = identify(sim_logs, c)
    cmp = compare_physical(real["axes"], sim["axes"])
    cmp["sim_source"] = desc
    cmp["fit_percent"] = {ax: {"real": _arx_fit(real, ax), "sim": _arx_fit(sim, ax)} for ax in AXES}
    cmp["interval_method"] = ("each side: jackknife over training blocks + model-form spread + delay time-stamp "
                              "quantisation (physical.intervals); difference: +- sqrt(h_real^2 + h_sim^2), h = each "
                              "side's 95 % half-width")
    if out_dir is not None and not Path(against).suffix.lower() in (".ulg", ".tlog", ".bin", ".csv", ".log"):
        from px4mix.sim.replay import write_replay_report

        for i, (lg, sl) in enumerate(zip(logs, sim_logs)):
            write_replay_report(lg, sl, Path(out_dir) / f"replay_{i}", {"sim": desc})
        cmp["replay_reports"] = [str(Path(out_dir) / f"replay_{i}" / "replay.html") for i in range(len(logs))]
    return cmp


def _arx_fit(res: dict, ax: str):
    a = res["axes"].get(ax) or {}
    m = (a.get("models") or {}).get("arx")
    return m["fit_percent"]["heldout_free_run"] if m else None


def summary_lines(cmp: dict) -> list[str]:
    lines = [f"against: {cmp['sim_source']}"]
    for ax, a in cmp["axes"].items():
        parts = []
        for k, r in a["parameters"].items():
            sc = 1e3 if k in ("tau_s", "delay_s") else 1.0
            unit = " ms" if sc == 1e3 else ""
            lo, hi = r["ci95"]
            iv = f" [{lo * sc:.3g}, {hi * sc:.3g}]" if lo is not None else ""
            flag = " DIFFERS" if r["differs"] else ""
            parts.append(f"{k} {r['real'] * sc:.4g} vs {r['sim'] * sc:.4g}{unit} (diff{iv}{flag})")
        lines.append(f"   {ax:<6} " + "; ".join(parts))
    for e in cmp["gap_evidence"]:
        lines.append(f"   evidence: {e['axis']} {e['parameter']} -> {', '.join(e['effects'])} ({e['why']})")
    if not cmp["gap_evidence"]:
        lines.append("   no physical parameter differs beyond its 95 % interval")
    for e in cmp.get("cannot_tell", []):
        lines.append(f"   cannot tell: {e['axis']} {e['parameter']} ({e['why']})")
    return lines
