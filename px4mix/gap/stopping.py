"""The stopping and nesting rules of forward selection (px4mix.gap.multi.forward_select): when a newcomer is worth
its place in the set (held-out gain against the set before it, block bootstrap, white noise, BIC), when an effect
that nests another must earn its extra columns against it, and the grid members' re-profiling beside a newcomer."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from px4mix.gap.effects import EffectName
from px4mix.gap.select import Prepared
from px4mix.gap.setfit import JointStats, Member, channel_fraction, cv_sse, joint_stats, options_around, own_channels

# an effect that nests another replaces it when both would be in a set (its columns include the other's)
NESTS = {EffectName.WIND: {EffectName.ROTOR_DRAG, EffectName.FRAME_DRAG},
         EffectName.BATTERY_SAG: {EffectName.THRUST_SCALE}}


@dataclass(frozen=True)
class SelectionRule:
    max_effects: int = 3
    # a secondary must cut the held-out residual by this fraction of the nominal one: none, because one large
    # effect (a 27 mm CoM offset's moment, a weak motor's) can hold 99.99 % of the noise-weighted residual power
    # while a frame drag or a thrust error is plain to see in what it leaves (RotorPy tuning flights: 1e-4
    # rejected 2 true secondaries cutting 31 % and 94 % of the rest and no false one); what the primary leaves
    # is judged by the three tests below
    min_gain_of_gap: float = 0.0
    min_gain_of_rest: float = 0.15  # ... and by this fraction of what the set before it left
    min_boot_positive: float = 0.95  # ... in this fraction of block-bootstrap resamples of the held-out gain
    # ... and by this many times the white sensor noise's power (per weighted, low-passed sample): once the set
    # has explained the gross gap, what is left is the nominal's fine mismatch, which any effect can take a share
    # of, held out and bootstrap-stable, without being there. Set on RotorPy suites A and B (session 4): the
    # false secondaries that passed the other tests gained 1.7, 2.1 and 4.1 noise powers, the weakest true ones
    # (a frame drag next to a CoM offset) 11 and 14. Unless it explains at least this share of what is left above
    # the white noise (rest - 1 noise power): near the noise floor a true secondary takes nearly all of the
    # excess (a synthetic frame drag next to a 54 mm CoM offset: 3.1 noise powers, all of it), a false one a
    # fifth (16-23 % on A/B)
    min_gain_over_noise: float = 6.0
    min_share_of_excess: float = 0.5
    # thrust scale vs mass change (scale_authority): the moment channels tell them apart only when what the set
    # leaves there is near the noise. RotorPy A/B (session 4): separable flights (single thrust scales and
    # payloads, a thrust scale next to a CoM offset) left 0.2-16 noise powers per sample in the moment channels,
    # with a moment/force scale ratio of 1.00 +- 0.01 (thrust) and 0.00 (mass); next to a 120-150 ms motor lag
    # the lag's misfit leaves 97-278 and biases the ratio to -0.06 and 0.33 (truth 1): not separable
    max_moment_rest_for_scale: float = 40.0
    # ... and when the ratio's interval reaches [0, 1] (a thrust error 1, a payload 0) within this margin
    scale_ratio_margin: float = 0.15
    # ... and a scale member whose ratio is implausible and whose force-channel scale is below this (1 %) is
    # dropped: a thrust error or a payload moves the specific force, a moment-only "scale" is a misfit
    min_force_scale: float = 0.01


def with_member(members: list[Member], new: Member) -> list[Member]:
    nested = NESTS.get(new.name, set())
    return [m for m in members if m.name not in nested] + [new]


class Judge:
    """The stopping rule of one selection, on the block-bootstrap resamples the shares use; what it judges is
    appended to ``history``."""

    def __init__(self, prep: Prepared, boots: list[np.ndarray], n_eff: float, noise_floor: float | None,
                 rule: SelectionRule, history: list[dict]):
        self.prep, self.boots, self.n_eff, self.noise_floor, self.rule = prep, boots, n_eff, noise_floor, rule
        self.history = history
        self.nb = prep.n_blocks
        self.s0 = float(prep.s0.sum())
        self.n = float(len(prep.rows) * prep.y.shape[1])

    def bic(self, js_: JointStats, p: int, ms: list[Member] | None = None, channels: np.ndarray | None = None) -> float:
        """BIC of a set; on ``channels`` only when a newcomer is judged there (the rest elsewhere, another
        member's misfit, would otherwise drown its gain in the log-likelihood)."""
        th = js_.fit(np.ones(self.nb))
        sse, frac = float(js_.sse_blocks(th).sum()), 1.0
        if channels is not None and not channels.all():
            frac = channels.sum() / channels.size
            sse *= channel_fraction(self.prep, ms, th, channels)
        return self.n_eff * math.log(max(sse, 1e-300) / (self.n * frac)) + p * math.log(self.n_eff)

    def n_params(self, ms: list[Member]) -> int:
        return sum(self.prep.cands[m.name][m.cand].n_params for m in ms)

    def criterion(self, trial: list[Member], t: np.ndarray) -> float:
        """Among one effect's candidates (a throughout form against an onset: one parameter more, its onset placed
        on all the data): the held-out SSE with the BIC penalty, as fit_effect chooses."""
        return self.n_eff * math.log(max(float(t.sum()), 1e-300)) + self.n_params(trial) * math.log(self.n_eff)

    def __call__(self, trial, jt, t, base_members, base_js, base_cur, gain=None, extra=None, served_by=None,
                 nested=False) -> tuple[bool, dict]:
        """The stopping rule for ``trial`` (the base set plus one newcomer, last): (accepted, history entry).
        ``served_by``: the members whose channels count as taken (default the base set's). ``nested``: the
        newcomer against the effect it nests (its extra columns on trial), where the share-of-excess arm is off."""
        prep, rule, nb, s0, n, noise_floor = self.prep, self.rule, self.nb, self.s0, self.n, self.noise_floor
        gain = base_cur.sum() - t.sum() if gain is None else gain
        d = base_cur - t
        pos = float(np.mean([w @ d > 0 for w in self.boots]))
        over_noise = gain / (n * noise_floor ** 2) if noise_floor else float("inf")
        # the rest and its excess over the noise in the channels the new effect acts on (a frame drag: the
        # force channels), not in all six, when no member of the set acts there: a CoM offset's moment misfit
        # (166 noise powers in wdot) otherwise hides a frame drag that takes 75 % of the force channels' rest
        # (RotorPy tuning suite A, session 4). Where a member already acts (a frame drag after a rotor drag),
        # the newcomer may only be refining that member's law: judged on the whole rest, as before (B: a false
        # frame drag after battery_sag + rotor_drag takes all of the force channels' small excess)
        own = own_channels(prep, trial[-1])
        served = np.zeros_like(own)
        for m in (base_members if served_by is None else served_by):
            served |= own_channels(prep, m)
        if (own & served).any():
            own = np.ones_like(own)
        rest_own = base_cur.sum() * channel_fraction(prep, base_members, base_js.fit(np.ones(nb)), own)
        excess = rest_own - own.sum() * len(prep.rows) * noise_floor ** 2 if noise_floor else rest_own
        share_excess = gain / excess if excess > 0 else float("inf")
        ok = (gain >= rule.min_gain_of_gap * s0 and gain >= rule.min_gain_of_rest * rest_own
              and pos >= rule.min_boot_positive
              and (over_noise >= rule.min_gain_over_noise
                   or (share_excess >= rule.min_share_of_excess and not nested))
              and self.bic(jt, self.n_params(trial), trial, own)
              < self.bic(base_js, self.n_params(base_members), base_members, own))
        h = {"candidate": trial[-1].name.value, "gain_of_gap": gain / s0,
             "gain_of_rest": gain / max(base_cur.sum(), 1e-300),
             "gain_of_rest_in_its_channels": gain / max(rest_own, 1e-300),
             "judged_in_channels": [int(i) for i in np.flatnonzero(own)], "boot_positive": pos,
             "gain_over_noise_power": over_noise if noise_floor else None,
             "rest_over_noise_power": base_cur.sum() / (n * noise_floor ** 2) if noise_floor else None,
             "share_of_excess_over_noise": share_excess if np.isfinite(share_excess) else None,
             "accepted": bool(ok)}
        h.update(extra or {})
        return ok, h

    def unnest(self, pick: EffectName, trials: dict, members: list[Member]) -> EffectName:
        """An effect that nests another (wind: drag plus a world-frame force; battery sag: a thrust scale plus the
        voltage) must earn its extra columns against the one it nests, by the rule a secondary meets: on the px4mix
        generator a drag next to another effect was named wind (0.97-0.98) whose world-frame force added nothing
        held out (the same 747 or 112 noise powers as the drag alone, seeds 3-4). ``trials``: the best trial per
        effect name, (gain, set, stats, per-block cv, fold fits, criterion)."""
        inner = [k for k in NESTS.get(pick, ()) if k in trials]
        if not inner:
            return pick
        k = max(inner, key=lambda k: trials[k][0])
        if self.n_params(trials[pick][1]) <= self.n_params(trials[k][1]):
            return pick  # no extra parameter to earn (battery sag's one-parameter form against a thrust scale)
        _, tr_in, jt_in, t_in, _, _ = trials[k]
        # the nested effect already took the excess over the noise, so what is left of it says nothing of the
        # extra columns: the noise-power test alone (tuning suites, session 5: every true wind gained 10.9-209
        # noise powers over the drag it nests, no false one more than 0.1)
        ok_in, h_in = self(trials[pick][1], trials[pick][2], trials[pick][3], tr_in, jt_in, t_in,
                           extra={"against_nested": k.value}, served_by=members, nested=True)
        self.history.append(h_in)
        return pick if ok_in else k


def reprofiled(prep: Prepared, base: list[Member], new: Member | None):
    """``base`` (+ ``new``) with each grid member of ``base`` (a lag's tau, a delay) re-profiled over its grid
    neighbours: (cv total, set, stats, per-block cv, fold fits) of the best. A grid member was placed alone, where
    a second effect's signature pulls it: a 149 ms lag next to an 11 % thrust error fits 124 ms alone, which
    leaves the thrust error's moments contradicting the data, and a mass change (force only) takes its place
    (px4mix generator seeds 3-4, session 5: motor_lag + thrust_scale -> motor_lag + mass_change)."""
    opts = [[m] if prep.cands[m.name][m.cand].grid is None else
            [Member(m.name, ci) for ci in options_around(prep, m)] for m in base]
    best_ = None
    for combo in itertools.product(*opts):
        trial = list(combo) if new is None else with_member(list(combo), new)
        jt = joint_stats(prep, trial)
        t, fits = cv_sse(prep, jt)
        if best_ is None or t.sum() < best_[0]:
            best_ = (float(t.sum()), trial, jt, t, fits)
    return best_
