"""Several effects at once: forward selection on held-out reduction with a stopping rule, each member's share of
the gap (Shapley value of the held-out reduction, with a block-bootstrap interval), joint parameters.

The parts, by responsibility: px4mix.gap.setfit (the set's joint fit from per-block sufficient statistics, its
blocked cross-validation, Shapley shares and parameters), px4mix.gap.stopping (when a newcomer is worth its place,
nesting effects, grid members re-profiled), px4mix.gap.scale (thrust scale vs mass change by the moments, thrust
scale vs battery sag by the voltage). This module selects the set; the names it used to hold are re-exported.
"""

from __future__ import annotations

import numpy as np

from px4mix.gap.scale import VOLTAGE_ALTERNATIVE, scale_authority, settle_scales, voltage_alternatives  # noqa: F401
from px4mix.gap.select import EffectScore, Prepared
from px4mix.gap.setfit import (GRID_NEIGHBOURS, SCALES_THRUST, TIMES_THRUST, JointStats, Member, SetFit,  # noqa: F401
                               channel_fraction, cv_sse, joint_stats, member_params, own_channels, shares)
from px4mix.gap.stopping import NESTS, Judge, SelectionRule, reprofiled, with_member  # noqa: F401


def _options(prep: Prepared, score: EffectScore) -> list[int]:
    cands = prep.cands[score.name]
    key = cands[score.candidate].grid
    if key is None:
        return list(range(len(cands)))
    order = np.argsort([c.fixed[key] for c in cands])
    j = int(np.flatnonzero(order == score.candidate)[0])
    return [int(i) for i in order[max(j - GRID_NEIGHBOURS, 0):j + GRID_NEIGHBOURS + 1]]


def forward_select(prep: Prepared, scores: list[EffectScore], primary: EffectScore, n_eff: float,
                   rule: SelectionRule = SelectionRule(), n_boot: int = 200, seed: int = 0,
                   noise_floor: float | None = None) -> SetFit:
    """Start from the primary effect; add the effect (and candidate) that cuts the held-out residual most, while
    the gain passes the stopping rule (fraction of the gap, of the rest, bootstrap-positive, BIC)."""
    rng = np.random.default_rng(seed + 17)
    nb = prep.n_blocks
    boots = [np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float) for _ in range(n_boot)]
    s0 = float(prep.s0.sum())
    n = float(len(prep.rows) * prep.y.shape[1])
    members = [Member(primary.name, primary.candidate)]
    js = joint_stats(prep, members)
    cur, cur_fits = cv_sse(prep, js)
    history = [{"added": primary.name.value, "heldout_reduction": 1.0 - cur.sum() / s0}]
    by_name = {s.name: s for s in scores}
    judge = Judge(prep, boots, n_eff, noise_floor, rule, history)

    while len(members) < rule.max_effects:
        have = {m.name for m in members}
        regrid = any(prep.cands[m.name][m.cand].grid is not None for m in members)
        if regrid:  # the set's own best grid point first, so a newcomer's gain is not the re-profiling's
            _, members, js, cur, cur_fits = reprofiled(prep, members, None)
        trials = {}  # best trial per effect name
        for name, sc in by_name.items():
            if name in have or any(name in NESTS.get(h, ()) for h in have):
                continue
            through = None  # the best throughout form, which an onset form must beat by the rule
            for ci in _options(prep, sc):
                trial = with_member(members, Member(name, ci))
                jt = joint_stats(prep, trial)
                t, fits = cv_sse(prep, jt)
                crit = judge.criterion(trial, t)
                entry = (cur.sum() - t.sum(), trial, jt, t, fits, crit)
                if prep.cands[name][ci].onset_s is None and (through is None or crit < through[5]):
                    through = entry
                if name not in trials or crit < trials[name][5]:
                    trials[name] = entry
            if name in trials and through is not None and trials[name] is not through:
                # a secondary's onset (a step in time fits any regime change of the flight) must earn its time
                # parameter against the same effect throughout, by the rule a secondary meets: next to a RotorPy
                # 130 ms motor lag a thrust error was placed "from 17.7 s" (suite D, session 5)
                o = trials[name]
                ok_on, h_on = judge(o[1], o[2], o[3], through[1], through[2], through[3],
                                    extra={"against_throughout": name.value}, served_by=members)
                history.append(h_on)
                if not ok_on:
                    trials[name] = through
            if regrid and name in trials:  # its best candidate with the set's grid members re-profiled
                _, trial, jt, t, fits = reprofiled(prep, members, trials[name][1][-1])
                crit = judge.criterion(trial, t)
                if crit < trials[name][5]:
                    trials[name] = (cur.sum() - t.sum(), trial, jt, t, fits, crit)
        if not trials:
            break
        order = sorted(trials, key=lambda k: -trials[k][0])
        pick = judge.unnest(order[0], trials, members)
        gain, trial, jt, t, fits, _ = trials[pick]
        ok, h = judge(trial, jt, t, members, js, cur, gain)
        history.append(h)
        if not ok:
            # the largest gain may be a member's misfit taken up in the channels that member acts on (a blade
            # flapping moment leaves its gust-driven part in roll/pitch, which a thrust scale trims); an effect
            # acting only where no member does is then judged there (the wind's world-frame force beside blade
            # flapping: 93 % of the force channels' rest, px4mix generator seeds 3-4)
            served = np.zeros(prep.y.shape[1], dtype=bool)
            for m in members:
                served |= own_channels(prep, m)
            apart = [k for k in order if k != pick and not (own_channels(prep, trials[k][1][-1]) & served).any()]
            if apart:
                pick = judge.unnest(apart[0], trials, members)
                gain, trial, jt, t, fits, _ = trials[pick]
                ok, h = judge(trial, jt, t, members, js, cur, gain, extra={"in_channels_no_member_serves": True})
                history.append(h)
        if not ok:
            break
        members, js, cur, cur_fits = trial, jt, t, fits
    members, js, cur, cur_fits, test = settle_scales(prep, members, js, cur, cur_fits, boots, noise_floor, rule,
                                                     history)
    alternatives = []
    if noise_floor:
        members, js, cur, cur_fits, alternatives = voltage_alternatives(prep, members, js, cur, cur_fits, noise_floor,
                                                                        rule, history)
    out = SetFit(js, js.fit(np.ones(nb)), cur_fits, cur, history=history, scale_test=test, alternatives=alternatives)
    shares(prep, out, boots)
    member_params(prep, out, boots, n_eff, n)
    return out
