"""Several effects at once: forward selection on held-out reduction with a stopping rule, each member's share of
the gap (Shapley value of the held-out reduction, with a block-bootstrap interval), joint parameters.

A set of candidates is fitted jointly from per-block sufficient statistics of all its columns, an effect's fixed
part (the offset of a grid effect: lag, delay) entering as a column whose coefficient is held at 1. Any subset is
then fitted from the same statistics (columns of absent members held at 0), so blocked cross-validation of every
subset (Shapley shares) and the block bootstrap cost a few small solves.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from px4mix.gap.effects import EffectName
from px4mix.gap.select import EffectScore, Prepared, folds, solve_signed

# an effect that nests another replaces it when both would be in a set (its columns include the other's)
NESTS = {EffectName.WIND: {EffectName.ROTOR_DRAG, EffectName.FRAME_DRAG},
         EffectName.BATTERY_SAG: {EffectName.THRUST_SCALE}}
GRID_NEIGHBOURS = 2  # grid effects (lag, delay) try their best single candidate and this many on each side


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


@dataclass
class Member:
    name: EffectName
    cand: int


@dataclass
class JointStats:
    members: list[Member]
    G: np.ndarray  # (nb, K, K)
    h: np.ndarray  # (nb, K)
    s: np.ndarray  # (nb,)
    cols: list[np.ndarray]  # free column indices per member
    fixed: list[int | None]  # offset column index per member (coefficient 1 when the member is in)
    sign: np.ndarray  # (K,)

    def fit(self, w: np.ndarray, subset: tuple[bool, ...] | None = None) -> np.ndarray:
        """Full coefficient vector (K,) fitted on block weights ``w`` with only the members in ``subset``."""
        subset = subset or (True,) * len(self.members)
        K = self.h.shape[1]
        theta = np.zeros(K)
        free = np.concatenate([c for c, on in zip(self.cols, subset) if on] + [np.zeros(0, dtype=int)]).astype(int)
        fix = [f for f, on in zip(self.fixed, subset) if on and f is not None]
        theta[fix] = 1.0
        G = np.einsum("b,bij->ij", w, self.G)
        h = w @ self.h
        if free.size:
            rhs = h[free] - G[np.ix_(free, fix)] @ np.ones(len(fix)) if fix else h[free]
            theta[free] = solve_signed(G[np.ix_(free, free)], rhs, tuple(int(x) for x in self.sign[free]))
        return theta

    def sse_blocks(self, theta: np.ndarray) -> np.ndarray:
        return self.s - 2 * self.h @ theta + np.einsum("bij,i,j->b", self.G, theta, theta)


# Effects that scale the rotor thrust (all channels) or the rotor specific force (force channels only), and the
# effects that change the thrust's timing (a lag, a delay: a fixed offset T_timed - T_nom on the thrust's
# channels). With both in a set, the scale acts on the timed thrust: its column is eps * T_timed, not
# eps * T_nom (the offset's scaled copy is added to the column). Without it a thrust scale next to a 130 ms
# motor lag scaled the unlagged moments, which the data contradict, and a mass change (force channels only)
# took its place (RotorPy tuning suites A and B, session 4: motor_lag + thrust_scale -> motor_lag + mass_change).
# Subsets of a set (Shapley shares) keep the timed column: second order (eps times the timing's correction).
SCALES_THRUST = {EffectName.THRUST_SCALE: slice(0, 6), EffectName.MASS_CHANGE: slice(0, 3)}
TIMES_THRUST = (EffectName.MOTOR_LAG, EffectName.ACTUATOR_DELAY)


def _timing_offset(prep: Prepared, members: list[Member], raw: bool = False) -> np.ndarray | None:
    """The offset (filtered and weighted, or ``raw``) of the set's thrust-timing member, if it has one."""
    for m in members:
        if m.name in TIMES_THRUST:
            c = prep.cands[m.name][m.cand]
            return c.offset if raw else prep.filtered[m.name][m.cand][1]
    return None


def _timed_column(prep: Prepared, m: Member, X: np.ndarray, timing: np.ndarray | None) -> np.ndarray:
    """A thrust-scaling member's column on the timed thrust (SCALES_THRUST); others unchanged."""
    c = prep.cands[m.name][m.cand]
    if timing is None or m.name not in SCALES_THRUST or c.onset_s is not None or c.n_linear != 1:
        return X
    X = X.copy()
    X[:, SCALES_THRUST[m.name], 0] += timing[:, SCALES_THRUST[m.name]]
    return X


def own_channels(prep: Prepared, m: Member) -> np.ndarray:
    """(6,) bool: the residual channels a member's columns (or fixed part) act on."""
    Xf, of = prep.filtered[m.name][m.cand]
    e = np.zeros(prep.y.shape[1])
    if Xf is not None:
        e += np.einsum("nck,nck->c", Xf, Xf)
    if of is not None:
        e += np.einsum("nc,nc->c", of, of)
    return e > 1e-9 * max(float(e.max()), 1e-300)


def channel_fraction(prep: Prepared, members: list[Member], theta: np.ndarray, channels: np.ndarray) -> float:
    """Fraction of the set's (in-sample) residual SSE that lies in ``channels``."""
    # theta laid out as joint_stats lays out its columns: each member's free columns, then its fixed part
    timing = _timing_offset(prep, members)
    pred = np.zeros_like(prep.y)
    k = 0
    for m in members:
        Xf, of = prep.filtered[m.name][m.cand]
        nk = prep.cands[m.name][m.cand].n_linear
        if nk:
            pred += np.einsum("nck,k->nc", _timed_column(prep, m, Xf, timing), theta[k:k + nk])
            k += nk
        if of is not None:
            pred += of * theta[k]
            k += 1
    r2 = np.sum((prep.y - pred) ** 2, axis=0)
    return float(r2[channels].sum() / max(r2.sum(), 1e-300))


def joint_stats(prep: Prepared, members: list[Member]) -> JointStats:
    starts = np.flatnonzero(np.r_[True, np.diff(prep.block_of_row) != 0])
    parts, cols, fixed, sign = [], [], [], []
    k = 0
    timing = _timing_offset(prep, members)
    for m in members:
        c = prep.cands[m.name][m.cand]
        Xf, of = prep.filtered[m.name][m.cand]
        nk = c.n_linear
        if nk:
            parts.append(_timed_column(prep, m, Xf, timing))
            cols.append(np.arange(k, k + nk))
            sign += list(c.sign)
            k += nk
        else:
            cols.append(np.zeros(0, dtype=int))
        if of is not None:
            parts.append(of[:, :, None])
            fixed.append(k)
            sign.append(0)
            k += 1
        else:
            fixed.append(None)
    Z = np.concatenate(parts, axis=2) if parts else np.zeros(prep.y.shape + (0,))
    G = np.add.reduceat(np.einsum("nci,ncj->nij", Z, Z), starts, axis=0)
    h = np.add.reduceat(np.einsum("nci,nc->ni", Z, prep.y), starts, axis=0)
    return JointStats(list(members), G, h, prep.s0.copy(), cols, fixed, np.array(sign, dtype=int))


def cv_sse(prep: Prepared, js: JointStats, subset=None, n_folds: int = 5) -> tuple[np.ndarray, list]:
    """Held-out SSE per block (each fold fitted on the others) and the per-fold coefficient vectors."""
    nb = prep.n_blocks
    out, fits = np.zeros(nb), []
    for f in folds(nb, n_folds):
        w = np.ones(nb)
        w[f] = 0.0
        th = js.fit(w, subset)
        out[f] = js.sse_blocks(th)[f]
        fits.append(th)
    return out, fits


@dataclass
class SetFit:
    """The selected set: members, full-data and per-fold coefficients, held-out SSE per block, shares."""

    js: JointStats
    theta: np.ndarray
    fold_thetas: list
    test_sse_blocks: np.ndarray
    shares: list[float] = field(default_factory=list)
    share_ci: list[tuple[float, float]] = field(default_factory=list)
    keep_freq: list[float] = field(default_factory=list)
    params: list[dict] = field(default_factory=list)
    param_ci: list[dict] = field(default_factory=list)
    history: list[dict] = field(default_factory=list)
    scale_test: dict | None = None  # scale_authority's measurement when a thrust scale or mass change is in
    alternatives: list[dict] = field(default_factory=list)  # members the data cannot tell from another effect

    @property
    def members(self) -> list[Member]:
        return self.js.members

    def member_theta(self, i: int, theta: np.ndarray | None = None) -> np.ndarray:
        th = self.theta if theta is None else theta
        return th[self.js.cols[i]]

    def heldout_correction(self, prep: Prepared) -> tuple[np.ndarray, np.ndarray]:
        """(N, 6) raw correction of the whole set on held-out rows (each fold's coefficients from the others)."""
        data = prep.data
        corr = np.zeros((data.n, 6))
        mask = np.zeros(data.n, dtype=bool)
        blocks = np.unique(data.block[prep.rows])
        timing = _timing_offset(prep, self.members, raw=True)
        parts = []  # each member's raw (timed) columns and fixed part, made once for all folds
        for m in self.members:
            c = prep.cands[m.name][m.cand]
            parts.append((_timed_column(prep, m, c.columns(), timing), c.offset))
        for f, th in zip(folds(prep.n_blocks, len(self.fold_thetas)), self.fold_thetas):
            rows = np.isin(data.block, blocks[f])
            pred = np.zeros((data.n, 6))
            for i, (Xt, offset) in enumerate(parts):
                pred += (offset if offset is not None else 0.0) + (
                    np.einsum("nck,k->nc", Xt, self.member_theta(i, th)) if Xt.shape[2] else 0.0)
            corr[rows] = pred[rows]
            mask |= rows
        return corr, mask


def _options(prep: Prepared, score: EffectScore) -> list[int]:
    cands = prep.cands[score.name]
    key = cands[score.candidate].grid
    if key is None:
        return list(range(len(cands)))
    order = np.argsort([c.fixed[key] for c in cands])
    j = int(np.flatnonzero(order == score.candidate)[0])
    return [int(i) for i in order[max(j - GRID_NEIGHBOURS, 0):j + GRID_NEIGHBOURS + 1]]


def _options_around(prep: Prepared, m: Member, k: int = GRID_NEIGHBOURS) -> list[int]:
    """A grid member's candidate and its ``k`` neighbours on each side (sorted by the grid parameter)."""
    cands = prep.cands[m.name]
    key = cands[m.cand].grid
    order = np.argsort([c.fixed[key] for c in cands])
    j = int(np.flatnonzero(order == m.cand)[0])
    return [int(i) for i in order[max(j - k, 0):j + k + 1]]


def _with(members: list[Member], new: Member) -> list[Member]:
    nested = NESTS.get(new.name, set())
    return [m for m in members if m.name not in nested] + [new]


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

    def bic(js_, p, ms=None, channels=None):
        """BIC of a set; on ``channels`` only when a newcomer is judged there (the rest elsewhere, another
        member's misfit, would otherwise drown its gain in the log-likelihood)."""
        th = js_.fit(np.ones(nb))
        sse, frac = float(js_.sse_blocks(th).sum()), 1.0
        if channels is not None and not channels.all():
            frac = channels.sum() / channels.size
            sse *= channel_fraction(prep, ms, th, channels)
        return n_eff * math.log(max(sse, 1e-300) / (n * frac)) + p * math.log(n_eff)

    def n_params(ms):
        return sum(prep.cands[m.name][m.cand].n_params for m in ms)

    def judge(trial, jt, t, base_members, base_js, base_cur, gain=None, extra=None, served_by=None, nested=False):
        """The stopping rule for ``trial`` (the base set plus one newcomer, last): (accepted, history entry).
        ``served_by``: the members whose channels count as taken (default the base set's). ``nested``: the
        newcomer against the effect it nests (its extra columns on trial), where the share-of-excess arm is off."""
        gain = base_cur.sum() - t.sum() if gain is None else gain
        d = base_cur - t
        pos = float(np.mean([w @ d > 0 for w in boots]))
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
              and (over_noise >= rule.min_gain_over_noise or (share_excess >= rule.min_share_of_excess and not nested))
              and bic(jt, n_params(trial), trial, own) < bic(base_js, n_params(base_members), base_members, own))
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

    def reprofiled(base: list[Member], new: Member | None):
        """``base`` (+ ``new``) with each grid member of ``base`` (a lag's tau, a delay) re-profiled over its grid
        neighbours: (cv total, set, stats, per-block cv, fold fits) of the best. A grid member was placed alone, where
        a second effect's signature pulls it: a 149 ms lag next to an 11 % thrust error fits 124 ms alone, which
        leaves the thrust error's moments contradicting the data, and a mass change (force only) takes its place
        (px4mix generator seeds 3-4, session 5: motor_lag + thrust_scale -> motor_lag + mass_change)."""
        opts = [[m] if prep.cands[m.name][m.cand].grid is None else
                [Member(m.name, ci) for ci in _options_around(prep, m)] for m in base]
        best_ = None
        for combo in itertools.product(*opts):
            trial = list(combo) if new is None else _with(list(combo), new)
            jt = joint_stats(prep, trial)
            t, fits = cv_sse(prep, jt)
            if best_ is None or t.sum() < best_[0]:
                best_ = (float(t.sum()), trial, jt, t, fits)
        return best_

    while len(members) < rule.max_effects:
        have = {m.name for m in members}
        regrid = any(prep.cands[m.name][m.cand].grid is not None for m in members)
        if regrid:  # the set's own best grid point first, so a newcomer's gain is not the re-profiling's
            _, members, js, cur, cur_fits = reprofiled(members, None)
        trials = {}  # best trial per effect name
        for name, sc in by_name.items():
            if name in have or any(name in NESTS.get(h, ()) for h in have):
                continue
            through = None  # the best throughout form, which an onset form must beat by the rule
            for ci in _options(prep, sc):
                trial = _with(members, Member(name, ci))
                jt = joint_stats(prep, trial)
                t, fits = cv_sse(prep, jt)
                # among one effect's candidates, a throughout form against an onset (one parameter more, its
                # onset placed on all the data): the held-out SSE with the BIC penalty, as fit_effect chooses
                crit = n_eff * math.log(max(float(t.sum()), 1e-300)) + n_params(trial) * math.log(n_eff)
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
                _, trial, jt, t, fits = reprofiled(members, trials[name][1][-1])
                crit = n_eff * math.log(max(float(t.sum()), 1e-300)) + n_params(trial) * math.log(n_eff)
                if crit < trials[name][5]:
                    trials[name] = (cur.sum() - t.sum(), trial, jt, t, fits, crit)
        if not trials:
            break
        order = sorted(trials, key=lambda k: -trials[k][0])

        def unnest(pick):
            # an effect that nests another (wind: drag plus a world-frame force; battery sag: a thrust scale plus
            # the voltage) must earn its extra columns against the one it nests, by the rule a secondary meets: on
            # the px4mix generator a drag next to another effect was named wind (0.97-0.98) whose world-frame force
            # added nothing held out (the same 747 or 112 noise powers as the drag alone, seeds 3-4)
            inner = [k for k in NESTS.get(pick, ()) if k in trials]
            if not inner:
                return pick
            k = max(inner, key=lambda k: trials[k][0])
            if n_params(trials[pick][1]) <= n_params(trials[k][1]):
                return pick  # no extra parameter to earn (battery sag's one-parameter form against a thrust scale)
            _, tr_in, jt_in, t_in, _, _ = trials[k]
            # the nested effect already took the excess over the noise, so what is left of it says nothing of
            # the extra columns: the noise-power test alone (tuning suites, session 5: every true wind gained
            # 10.9-209 noise powers over the drag it nests, no false one more than 0.1)
            ok_in, h_in = judge(trials[pick][1], trials[pick][2], trials[pick][3], tr_in, jt_in, t_in,
                                extra={"against_nested": k.value}, served_by=members, nested=True)
            history.append(h_in)
            return pick if ok_in else k

        pick = unnest(order[0])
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
                pick = unnest(apart[0])
                gain, trial, jt, t, fits, _ = trials[pick]
                ok, h = judge(trial, jt, t, members, js, cur, gain, extra={"in_channels_no_member_serves": True})
                history.append(h)
        if not ok:
            break
        members, js, cur, cur_fits = trial, jt, t, fits
    test = scale_authority(prep, members, boots, noise_floor, rule)
    if test is not None and not test["separable"] and sum(m.name in SCALES_THRUST for m in members) > 1:
        # thrust scale and mass change both in, while the moments cannot tell them apart: one force-channel
        # scale, the one whose set fits better held out (grid members re-profiled), flagged ambiguous
        options = []
        for drop in [m for m in members if m.name in SCALES_THRUST]:
            options.append((reprofiled([m for m in members if m is not drop], None), drop))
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
        _, members, js, cur, cur_fits = reprofiled([m for m in members if m.name not in SCALES_THRUST], None)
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
    alternatives = []
    if noise_floor:
        members, js, cur, cur_fits, alternatives = voltage_alternatives(prep, members, js, cur, cur_fits, noise_floor,
                                                                        rule, history)
    out = SetFit(js, js.fit(np.ones(nb)), cur_fits, cur, history=history, scale_test=test, alternatives=alternatives)
    _shares(prep, out, boots)
    _member_params(prep, out, boots, n_eff, n)
    return out


def _shares(prep: Prepared, fit: SetFit, boots: list[np.ndarray]) -> None:
    """Shapley value of each member in the held-out reduction (fraction of the nominal residual SSE); the
    interval resamples blocks of the held-out SSE of every subset."""
    k = len(fit.members)
    s0 = prep.s0
    test = {}
    for subset in itertools.product((False, True), repeat=k):
        test[subset] = s0.copy() if not any(subset) else cv_sse(prep, fit.js, subset)[0]

    def shapley(w):
        tot = float(w @ s0)
        out = np.zeros(k)
        for i in range(k):
            for subset in test:
                if subset[i]:
                    continue
                with_i = tuple(True if j == i else subset[j] for j in range(k))
                r = sum(subset)
                wt = math.factorial(r) * math.factorial(k - r - 1) / math.factorial(k)
                out[i] += wt * float(w @ (test[subset] - test[with_i])) / tot
        return out

    fit.shares = [float(x) for x in shapley(np.ones(prep.n_blocks))]
    bs = np.array([shapley(w) for w in boots])
    fit.share_ci = [(float(np.percentile(bs[:, i], 2.5)), float(np.percentile(bs[:, i], 97.5))) for i in range(k)]


def _member_params(prep: Prepared, fit: SetFit, boots: list[np.ndarray], n_eff: float, n: float) -> None:
    """Physical parameters of each member from the joint fit, bootstrap std/interval, and how often the member
    stays worth its BIC penalty when the others are in (keep frequency)."""
    js, k = fit.js, len(fit.members)
    samples = [dict() for _ in range(k)]
    keep = np.zeros(k)
    pen = [prep.cands[m.name][m.cand].n_params * math.log(n_eff) for m in fit.members]
    # a member acting only in channels no other member serves is judged there, as the stopping rule judged it:
    # on all six a true wind beside blade flapping (the force channels) was kept in 0 % of resamples, the
    # flapping's rest in roll/pitch drowning its gain (px4mix pairs seeds 7 and 8)
    own = [own_channels(prep, m) for m in fit.members]
    apart = [k > 1 and not any((own[i] & own[j]).any() for j in range(k) if j != i) and not own[i].all()
             for i in range(k)]
    for w in boots:
        th = js.fit(w)
        sse_w = float(w @ js.sse_blocks(th))
        nw = float(w @ prep.rows_per_block) * prep.y.shape[1]
        full = n_eff * math.log(max(sse_w, 1e-300) / nw)
        for i, m in enumerate(fit.members):
            c = prep.cands[m.name][m.cand]
            for key, v in (c.physical(fit.member_theta(i, th)) if c.physical else {}).items():
                samples[i].setdefault(key, []).append(float(v))
            if k > 1:
                sub = tuple(j != i for j in range(k))
                th_sub = js.fit(w, sub)
                sse_sub = float(w @ js.sse_blocks(th_sub))
                if apart[i]:  # both on the member's channels (in-sample fractions of each fit's rest)
                    sse_w_i = sse_w * channel_fraction(prep, fit.members, th, own[i])
                    sse_sub_i = sse_sub * channel_fraction(prep, fit.members, th_sub, own[i])
                    red = n_eff * math.log(max(sse_sub_i, 1e-300) / max(sse_w_i, 1e-300))
                    keep[i] += red > pen[i]
                else:
                    red = n_eff * math.log(max(sse_sub, 1e-300) / nw)
                    keep[i] += red - full > pen[i]
            else:
                keep[i] += 1
    for i, m in enumerate(fit.members):
        c = prep.cands[m.name][m.cand]
        fit.params.append({key: float(v) for key, v in (c.physical(fit.member_theta(i)) if c.physical else {}).items()})
        fit.param_ci.append({key: {"std": float(np.std(v)), "ci95": [float(np.percentile(v, 2.5)),
                                                                     float(np.percentile(v, 97.5))]}
                             for key, v in samples[i].items()})
    fit.keep_freq = [float(x / len(boots)) for x in keep]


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
            nb_ = _options_around(prep, m, 1)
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
