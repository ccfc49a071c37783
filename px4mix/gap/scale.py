"""Which scale: a thrust error (the rotors' moment authority and the specific force) or a mass change (the specific
force only), read from the moment channels (scale_authority, settle_scales); a constant thrust error or battery
sag, read from the voltage's variation (voltage_alternatives). Used by px4mix.gap.multi.forward_select."""

from __future__ import annotations

import numpy as np

from px4mix.gap.effects import EffectName
from px4mix.gap.select import Prepared
from px4mix.gap.setfit import (SCALES_THRUST, TIMES_THRUST, JointStats, Member, _timed_column, _timing_offset, cv_sse,
                               joint_stats, options_around)
from px4mix.gap.stopping import SelectionRule, reprofiled


def scale_authority(prep: Prepared, members: list[Member], boots: list[np.ndarray], noise_floor: float | None,
                    rule: SelectionRule = SelectionRule()) -> dict | None:
    """Thrust scale or mass change? A thrust error scales the rotors' moment authority (angular acceleration per
    command) as well as the specific force; a mass change (payload at the centre of mass) only the specific force.
    With the set's other members in, fit the thrust's column split in two, a force-channel scale eps_f and a
    moment-channel scale eps_m: eps_m / eps_f is 1 for a thrust error, 0 for a mass change. The ratio is
    trusted when the moment channels are logged, its bootstrap interval lies on one side of 0.5, and, with a lag
    or delay in the set, the moment channels' rest is within ``max_moment_rest_for_scale`` white-noise powers
    per sample (else that member's misfit there biases it: not separable). None when no scale is in the set."""
    scales = [m for m in members if m.name in SCALES_THRUST]
    if not scales or EffectName.THRUST_SCALE not in prep.filtered or not noise_floor:
        return None
    others = [m for m in members if m.name not in SCALES_THRUST]
    on = next((prep.cands[m.name][m.cand].onset_s for m in scales), None)
    base = next((i for i, c in enumerate(prep.cands[EffectName.THRUST_SCALE]) if c.onset_s == on), 0)
    Xts = _timed_column(prep, Member(EffectName.THRUST_SCALE, base), prep.filtered[EffectName.THRUST_SCALE][base][0],
                        _timing_offset(prep, others))[:, :, 0]
    y = prep.y.copy()
    cols = []
    for m in others:
        Xf, of = prep.filtered[m.name][m.cand]
        if of is not None:
            y = y - of
        if Xf is not None:
            cols += [Xf[:, :, k] for k in range(Xf.shape[2])]
        grid = prep.cands[m.name][m.cand].grid
        if grid is not None and of is not None:
            # the grid member's parameter made continuous here (a lag's tau between its 15 % grid steps): the
            # offset's slope along the grid as a free column. At a grid point 5 % off, a 149 ms lag's misfit
            # biases the moment/force ratio of an 11 % thrust error to 0.77 or 1.47 (px4mix generator seed 3)
            nb_ = options_around(prep, m, 1)
            lo_, hi_ = prep.filtered[m.name][nb_[0]][1], prep.filtered[m.name][nb_[-1]][1]
            if len(nb_) > 1 and lo_ is not None and hi_ is not None:
                cols.append(hi_ - lo_)
    F, M = Xts.copy(), Xts.copy()
    F[:, 3:] = 0.0
    M[:, :3] = 0.0
    Z = np.stack(cols + [F, M], axis=2)
    starts = np.flatnonzero(np.r_[True, np.diff(prep.block_of_row) != 0])
    G = np.add.reduceat(np.einsum("nci,ncj->nij", Z, Z), starts, axis=0)
    h = np.add.reduceat(np.einsum("nci,nc->ni", Z, y), starts, axis=0)

    def fit(w):
        return np.linalg.lstsq(np.einsum("b,bij->ij", w, G), w @ h, rcond=None)[0][-2:]

    eps_f, eps_m = fit(np.ones(prep.n_blocks))
    th = np.linalg.lstsq(G.sum(0), h.sum(0), rcond=None)[0]
    rest = y - np.einsum("nck,k->nc", Z, th)
    moment_rest = float(np.mean(rest[:, 3:] ** 2) / noise_floor ** 2)
    # what a thrust error of the force channels' size would put in the moment channels, against their rest
    signal_over_rest = float(eps_f ** 2 * np.sum(M ** 2) / max(float(np.sum(rest[:, 3:] ** 2)), 1e-300))
    ratios = []
    for w in boots:
        ef, em = fit(w)
        ratios.append(em / ef if abs(ef) > 1e-12 else np.nan)
    ratio = float(eps_m / eps_f) if abs(eps_f) > 1e-12 else float("nan")
    lo, hi = (float(x) for x in np.nanpercentile(ratios, [2.5, 97.5])) if np.isfinite(ratios).any() else (np.nan,) * 2
    # the bias comes from a timing member's misfit, which lives in the moments as the column does; without one,
    # what the moments keep (default-profile interval means: 230-480 noise powers on A/B) is not correlated
    # with the column, and the bootstrap interval carries it (ratio 1.07, CI 1.00..1.12; 0.93, 0.59..1.22)
    timed = any(m.name in TIMES_THRUST for m in others)
    measurable = float(np.sum(M ** 2)) > 1e-6 * float(np.sum(F ** 2))  # the moment channels are in the log
    # a thrust error gives 1, a payload 0, both at once a ratio between: an interval that lies clear outside
    # [0, 1] says the moments contradict both readings (a member's misfit, not the scale, sets it), and the
    # test reads nothing (RotorPy C, session 4's confident wrong pair: a 130 ms lag + 10 % thrust error gave
    # -0.34, CI -0.46..-0.19, and was named mass_change at 0.98)
    plausible = bool(np.isfinite(lo) and hi >= -rule.scale_ratio_margin and lo <= 1.0 + rule.scale_ratio_margin)
    separable = bool(measurable and np.isfinite(lo) and plausible
                     and (moment_rest <= rule.max_moment_rest_for_scale or not timed))
    says = None
    if separable:
        says = ("thrust_scale" if lo > 0.5 else "mass_change" if hi < 0.5 else None)
    return {"eps_force": float(eps_f), "eps_moment": float(eps_m), "moment_over_force": ratio,
            "moment_over_force_ci95": [lo, hi], "moment_rest_over_noise_power": moment_rest,
            "moment_signal_over_rest": signal_over_rest,
            "moments_logged": measurable, "timing_member": timed, "ratio_plausible": plausible,
            "separable": separable and says is not None, "says": says}


def settle_scales(prep: Prepared, members: list[Member], js: JointStats, cur: np.ndarray, cur_fits: list,
                  boots: list[np.ndarray], noise_floor: float | None, rule: SelectionRule, history: list[dict]):
    """The selected set's thrust scale or mass change, by the scale test: of two inseparable scales one is kept,
    a moment-only "scale" is dropped, and one of the wrong name is replaced by the one the moments name.
    Returns (members, stats, cv per block, fold fits, the scale test)."""
    test = scale_authority(prep, members, boots, noise_floor, rule)
    if test is not None and not test["separable"] and sum(m.name in SCALES_THRUST for m in members) > 1:
        # thrust scale and mass change both in, while the moments cannot tell them apart: one force-channel
        # scale, the one whose set fits better held out (grid members re-profiled), flagged ambiguous
        options = []
        for drop in [m for m in members if m.name in SCALES_THRUST]:
            options.append((reprofiled(prep, [m for m in members if m is not drop], None), drop))
        (_, members, js, cur, cur_fits), drop = min(options, key=lambda o: o[0][0])
        history.append({"candidate": drop.name.value, "accepted": False, "dropped": True,
                        "reason": "thrust scale and mass change not separable on this log (moment channels)"})
        test = scale_authority(prep, members, boots, noise_floor, rule)
    if (test is not None and not test.get("ratio_plausible", True)
            and abs(test["eps_force"]) < rule.min_force_scale):
        # a "scale" that moves the moments by a ratio clear of [0, 1] and the specific force by less than
        # min_force_scale is neither a thrust error nor a payload (both move the vertical specific force): a
        # member's misfit in the moments (a RotorPy 96 ms lag's: eps_force -0.005, ratio 23, suite C)
        for m in [m for m in members if m.name in SCALES_THRUST]:
            history.append({"candidate": m.name.value, "accepted": False, "dropped": True,
                            "reason": f"moment-only scale (force {test['eps_force']:+.3f}, moment/force ratio "
                                      f"{test['moment_over_force']:.1f}): not a thrust error or a payload"})
        _, members, js, cur, cur_fits = reprofiled(prep, [m for m in members if m.name not in SCALES_THRUST], None)
        test = None
    if test is not None and test["separable"]:
        # the moments name the scale: a member of the other name (fitted on the force channels alone, or with
        # the unlagged moments) is replaced by the one they name, throughout-candidates only (onset forms differ)
        wrong = [m for m in members if m.name in SCALES_THRUST and m.name.value != test["says"]
                 and prep.cands[m.name][m.cand].onset_s is None]
        right = EffectName(test["says"])
        if wrong and right not in {m.name for m in members} and right in prep.cands:
            ci = next((i for i, c in enumerate(prep.cands[right]) if c.onset_s is None), None)
            if ci is not None:
                members = [Member(right, ci) if m is wrong[0] else m for m in members]
                js = joint_stats(prep, members)
                cur, cur_fits = cv_sse(prep, js)
                history.append({"candidate": right.value, "accepted": True, "replaces": wrong[0].name.value,
                                "reason": f"the moment channels scale by {test['moment_over_force']:.2f} of the "
                                          f"force channels (1 = thrust error, 0 = mass change)"})
    return members, js, cur, cur_fits, test


# a constant thrust error and battery sag (thrust ~ the logged voltage) differ only by the voltage's variation over
# the flight: where it is small, either fits the log
VOLTAGE_ALTERNATIVE = {EffectName.THRUST_SCALE: EffectName.BATTERY_SAG, EffectName.BATTERY_SAG: EffectName.THRUST_SCALE}


def voltage_alternatives(prep: Prepared, members: list[Member], js: JointStats, cur: np.ndarray, cur_fits: list,
                         noise_floor: float, rule: SelectionRule, history: list[dict]):
    """A thrust scale against battery sag (one parameter: the voltage's level and sag) in its place, and the
    other way round, held out with the set's other members in. Better by at least ``min_gain_over_noise``
    noise powers: the alternative replaces the member; within that: the member is kept and the alternative
    reported (``ambiguous_with``). px4mix pairs seed 8: a 2 % voltage range (14.74-15.02 V) fits a 7.8 %
    thrust error and a sag with exponent 0.93 to 1.3 noise powers of each other, and the verdict named the
    thrust scale at 0.76; seed 7, 2.4 %, tells them apart by 12.8 (session 5). Returns (members, stats, cv per
    block, fold fits, alternatives)."""
    n = float(len(prep.rows) * prep.y.shape[1])
    alternatives = []
    for m in list(members):
        other = VOLTAGE_ALTERNATIVE.get(m.name)
        if (other is None or other not in prep.cands or prep.cands[m.name][m.cand].onset_s is not None
                or any(x.name == other for x in members)):
            continue
        ci = min((i for i, c in enumerate(prep.cands[other]) if c.onset_s is None),
                 key=lambda i: prep.cands[other][i].n_params, default=None)
        if ci is None:
            continue
        trial = [Member(other, ci) if x is m else x for x in members]
        jt = joint_stats(prep, trial)
        t, fits = cv_sse(prep, jt)
        worse = float(t.sum() - cur.sum()) / (n * noise_floor ** 2)
        if worse <= -rule.min_gain_over_noise:
            history.append({"candidate": other.value, "accepted": True, "replaces": m.name.value,
                            "reason": f"{other.value} in its place fits {-worse:.1f} noise powers better held out"})
            members, js, cur, cur_fits = trial, jt, t, fits
        elif worse < rule.min_gain_over_noise:
            alternatives.append({"effect": m.name.value, "ambiguous_with": other.value,
                                 "alternative_worse_by_noise_powers": worse})
    return members, js, cur, cur_fits, alternatives
