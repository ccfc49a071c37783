"""Rate-plant evidence for `gap`: what a log's dynamics say about actuator delay and motor lag, and when they cannot.

Public API (stable; schema ``px4mix.ident.evidence/1``):

    rate_plant_evidence(logs, axes=("roll", "pitch", "yaw"), *, block_s=6.0) -> dict
    lag_verdicts(evidence, nominal_tau_s, nominal_delay_s=0.0) -> dict

``rate_plant_evidence`` fits the grey-box rate plant (px4mix.ident.physical) per axis at the source rate and
returns, per axis, each quantity as ``{"estimate", "ci95", "resolved"}``: ``delay_s``, ``tau_s``,
``effective_lag_s`` (delay + tau: what closed-loop data pins down best), ``K``, ``inertia_kgm2``,
``input_offset``, plus ``can_tell`` (which of delay / tau / their split the data resolves) and ``reasons`` (why
not: rate too low, search bound, gain through zero). The 95 % intervals add the jackknife's sampling spread, the
model-form spread over pre-filter / offset choices and the delay's time-stamp quantisation (physical.intervals);
their coverage on flights the method was not tuned on is in BENCHMARKS.md, "identification (session 4)".

``lag_verdicts`` compares that with the nominal vehicle's motor time constant and delay (e.g. SIH_T_TAU and 0)
and says per axis and effect (``actuator_delay``, ``motor_lag``, ``lag``) whether the log shows MORE, LESS,
CONSISTENT or CANNOT_TELL, with the excess and its interval. Every log is closed-loop (flown under its own rate
controller): inputs correlate with the output noise, which the intervals cover only as far as it biases the fit
on RotorPy and px4mix flights.
"""

from __future__ import annotations

import enum
import logging
import math

from px4mix.errors import InsufficientDataError
from px4mix.ident.data import AXES

log = logging.getLogger(__name__)

SCHEMA = "px4mix.ident.evidence/1"
MIN_RATE_FOR_LAG_HZ = 100.0  # Hz: below this a delay or motor lag of a few ms is below one sample period
QUANTITIES = ("delay_s", "tau_s", "effective_lag_s", "K", "inertia_kgm2", "input_offset")
_CI_KEY = {"input_offset": "offset"}


class Verdict(str, enum.Enum):
    MORE = "more"  # the log's value exceeds the nominal beyond its 95 % interval
    LESS = "less"
    CONSISTENT = "consistent"  # the interval contains the nominal
    CANNOT_TELL = "cannot_tell"  # the data does not resolve the quantity (see the axis' reasons)

    def __str__(self) -> str:
        return self.value


def _axis_evidence(phys: dict, source_rate_hz: float) -> dict:
    ci = phys.get("intervals") or {}
    res = dict(phys.get("resolved") or {})
    reasons = []
    if source_rate_hz < MIN_RATE_FOR_LAG_HZ:
        reasons.append(f"rate too low: {source_rate_hz:.0f} Hz source (< {MIN_RATE_FOR_LAG_HZ:.0f} Hz); delay and "
                       f"motor lag below ~{2000 / source_rate_hz:.0f} ms are not observable, only their sum")
        res["tau_s"] = res["delay_s"] = False
    if not res.get("tau_s", True) or not res.get("delay_s", True):
        reasons.append("delay and motor lag not split: one of them sits at its search bound (the data fits the "
                       "same total lag either way); only delay + tau is evidence")
    if not ci:
        reasons.append("no intervals (fewer than 3 training blocks)")
    if not res.get("K", True):
        reasons.append("gain K not resolved (its interval reaches 0): too little excitation on this axis")
    out = {}
    for q in QUANTITIES:
        est = phys.get(q)
        item = ci.get(_CI_KEY.get(q, q)) or {}
        resolved = bool(item.get("ci95")) and {"delay_s": res.get("delay_s", True), "tau_s": res.get("tau_s", True),
                                                "K": res.get("K", True),
                                                "inertia_kgm2": res.get("K", True)}.get(q, True)
        out[q] = {"estimate": est, "ci95": item.get("ci95"), "resolved": bool(resolved and est is not None)}
    out["can_tell"] = {"delay_s": out["delay_s"]["resolved"], "tau_s": out["tau_s"]["resolved"],
                       "delay_vs_tau": out["delay_s"]["resolved"] and out["tau_s"]["resolved"],
                       "effective_lag_s": out["effective_lag_s"]["resolved"]}
    out["reasons"] = reasons
    out["gyro_coupling"] = phys.get("gyro_coupling")
    return out


def rate_plant_evidence(logs, axes=AXES, *, block_s: float = 6.0) -> dict:
    """Per-axis grey-box evidence (delay, motor lag, gain, inertia, offset) with calibrated 95 % intervals."""
    from px4mix.ident.data import Loop
    from px4mix.ident.run import IdentConfig, physical_parameters
    from px4mix.logs import read_log

    logs = [read_log(lg) if not hasattr(lg, "meta") else lg for lg in logs]
    cfg = IdentConfig(loop=Loop.RATE, block_s=block_s, axes=tuple(axes))
    out = {"schema": SCHEMA, "logs": [lg.meta.path for lg in logs], "closed_loop": True, "axes": {},
           "caveats": ["closed-loop data: the rate controller feeds the output noise back into the input",
                       "95 % intervals = jackknife + model-form spread + delay time-stamp quantisation; coverage "
                       "measured on RotorPy and px4mix flights (BENCHMARKS.md identification (session 4))"]}
    for ax in axes:
        try:
            phys = physical_parameters(logs, ax, cfg)
        except InsufficientDataError as e:
            out["axes"][ax] = {"error": str(e), "can_tell": {"delay_s": False, "tau_s": False, "delay_vs_tau": False,
                                                             "effective_lag_s": False}, "reasons": [str(e)]}
            continue
        src = float(phys.get("source_rate_hz") or phys["rate_hz"])
        out["axes"][ax] = _axis_evidence(phys, src)
        out["axes"][ax]["rate_hz"] = phys["rate_hz"]
        out["axes"][ax]["source_rate_hz"] = src
    return out


def _verdict(item: dict, nominal: float) -> dict:
    ci = item.get("ci95")
    if not item.get("resolved") or not ci or item.get("estimate") is None:
        return {"verdict": Verdict.CANNOT_TELL.value, "excess_s": None, "excess_ci95": None}
    lo, hi = ci
    v = Verdict.MORE if lo > nominal else Verdict.LESS if hi < nominal else Verdict.CONSISTENT
    return {"verdict": v.value, "excess_s": item["estimate"] - nominal, "excess_ci95": [lo - nominal, hi - nominal]}


def lag_verdicts(evidence: dict, nominal_tau_s: float, nominal_delay_s: float = 0.0) -> dict:
    """Per axis: actuator_delay (delay vs nominal), motor_lag (tau vs nominal) and lag (delay + tau vs their
    nominal sum) verdicts. Where delay and tau are not split only ``lag`` can say MORE / LESS."""
    out = {}
    for ax, a in evidence.get("axes", {}).items():
        if "error" in a:
            out[ax] = {k: {"verdict": Verdict.CANNOT_TELL.value, "excess_s": None, "excess_ci95": None}
                       for k in ("actuator_delay", "motor_lag", "lag")}
            continue
        out[ax] = {"actuator_delay": _verdict(a["delay_s"], nominal_delay_s),
                   "motor_lag": _verdict(a["tau_s"], nominal_tau_s),
                   "lag": _verdict(a["effective_lag_s"], nominal_tau_s + nominal_delay_s)}
    return out


def summary_line(evidence: dict, ax: str) -> str:
    a = evidence["axes"][ax]
    if "error" in a:
        return f"{ax}: {a['error']}"

    def ms(item):
        ci = item.get("ci95")
        e = item.get("estimate")
        if e is None or not math.isfinite(e):
            return "-"
        return f"{e * 1e3:.1f} ms" + (f" [{ci[0] * 1e3:.1f}, {ci[1] * 1e3:.1f}]" if ci else "")

    return (f"{ax}: delay {ms(a['delay_s'])}, tau {ms(a['tau_s'])}, delay + tau {ms(a['effective_lag_s'])}"
            + (f" ({'; '.join(a['reasons'])})" if a["reasons"] else ""))
