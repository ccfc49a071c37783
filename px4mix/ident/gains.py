"""Rate-loop gains suggested from the identified plant, as a QGroundControl .params snippet (never applied).

Method (stated in the snippet): plant G(s) = K e^{-s delay} / (s (tau s + 1)) from the grey-box fit (normalised
torque setpoint -> rad/s, the units of PX4's MC_*RATE_P/I/D with MC_*RATE_K = 1); PX4's parallel rate PID
C(s) = P + I/s + D s, with I = P w_c / 5 (integral corner a factor 5 below crossover) and D/P kept from the log's
current gains (its D-term filtering was tuned for that ratio; PX4 default 0.02 if absent). The crossover w_c
is the highest on a rising grid up to which the loop (delay as a 3rd-order Pade) stays closed-loop stable with
phase margin >= 45 deg and gain margin >= 6 dB (python-control margins and poles), capped at a fifth of the log's
Nyquist frequency. PX4's auto-tuner identifies a discrete model online and places
poles; this is the offline, margin-based analogue, so the numbers are suggestions to review and fly carefully.
"""

from __future__ import annotations

import math

import numpy as np

from px4mix.ident.data import AXES

PX4_RATE_PREFIX = {"roll": "MC_ROLLRATE", "pitch": "MC_PITCHRATE", "yaw": "MC_YAWRATE"}
PM_MIN_DEG, GM_MIN_DB, I_CORNER = 45.0, 6.0, 5.0


def _loop(K, tau, delay, P, I, D):
    import control

    s = control.tf("s")
    G = K / (s * (tau * s + 1))
    if delay > 1e-5:
        num, den = control.pade(delay, 3)
        G = G * control.tf(num, den)
    C = P + I / s + D * s / (1 + s / 300.0)  # D through a 50 Hz-ish filter, like PX4's D-term low-pass
    return C * G


def suggest_axis(phys: dict, current: dict) -> dict | None:
    import control

    K, tau, delay = phys.get("K"), phys.get("tau_s"), max(phys.get("delay_s") or 0.0, 0.0)
    if not K or K <= 0 or tau is None:
        return None
    p0, d0 = current.get("P"), current.get("D")
    d_ratio = (d0 / p0) if p0 and d0 is not None and p0 > 0 else 0.02  # PX4 defaults D/P = 0.003/0.15
    w_max = 2 * math.pi * phys["rate_hz"] / 10.0
    best = None
    for wc in np.geomspace(2.0, w_max, 40):
        # P from |C G(j wc)| = 1 with I = P wc / 5, D = d_ratio P
        jw = 1j * wc
        g = K * np.exp(-jw * delay) / (jw * (tau * jw + 1))
        c_per_p = 1 + (wc / I_CORNER) / jw + d_ratio * jw / (1 + jw / 300.0)
        P = 1.0 / abs(c_per_p * g)
        I, D = P * wc / I_CORNER, d_ratio * P
        L = _loop(K, tau, delay, P, I, D)
        gm, pm, _, _ = control.margin(L)
        gm_db = 20 * math.log10(gm) if gm and np.isfinite(gm) and gm > 0 else float("inf")
        stable = bool(np.all(np.real(control.poles(control.feedback(L, 1))) < 0))
        if not (stable and pm >= PM_MIN_DEG and gm_db >= GM_MIN_DB):
            break  # crossovers rise along the grid: the first failure ends the search
        best = {"P": float(P), "I": float(I), "D": float(D), "crossover_hz": float(wc / (2 * math.pi)),
                "phase_margin_deg": float(pm), "gain_margin_db": float(gm_db)}
    if best is not None and p0:
        gm, pm, _, _ = control.margin(_loop(K, tau, delay, p0, current.get("I") or 0.0, d0 or 0.0))
        best["current"] = {**current, "phase_margin_deg": float(pm),
                           "gain_margin_db": float(20 * math.log10(gm)) if gm and np.isfinite(gm) else None}
    return best


def suggest_gains(result: dict, flog) -> dict:
    params = flog.meta.params
    out = {"method": __doc__.split("\n\n")[1].replace("\n", " "), "axes": {}}
    for ax in AXES:
        a = result["axes"].get(ax) or {}
        phys = a.get("physical")
        if not phys or "error" in phys:
            continue
        pre = PX4_RATE_PREFIX[ax]
        cur = {k: params.get(f"{pre}_{k}") for k in ("P", "I", "D")}
        s = suggest_axis(phys, cur)
        if s is not None:
            out["axes"][ax] = s
    return out


def write_params_snippet(path, sugg: dict) -> None:
    from px4mix.vehicle import write_qgc_params

    params, comments = {}, ["px4mix ident: SUGGESTED rate-loop gains from the identified plant; review, never load "
                            "blindly; fly a hover test first", sugg["method"]]
    for ax, s in sugg["axes"].items():
        pre = PX4_RATE_PREFIX[ax]
        params.update({f"{pre}_P": round(s["P"], 4), f"{pre}_I": round(s["I"], 4), f"{pre}_D": round(s["D"], 5)})
        comments.append(f"{ax}: crossover {s['crossover_hz']:.1f} Hz, phase margin {s['phase_margin_deg']:.0f} deg, "
                        f"gain margin {s['gain_margin_db']:.1f} dB" + (
                            f" (current gains: PM {s['current']['phase_margin_deg']:.0f} deg)" if s.get("current")
                            else ""))
    write_qgc_params(path, params, comments)
