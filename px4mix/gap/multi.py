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


def joint_stats(prep: Prepared, members: list[Member]) -> JointStats:
    starts = np.flatnonzero(np.r_[True, np.diff(prep.block_of_row) != 0])
    parts, cols, fixed, sign = [], [], [], []
    k = 0
    for m in members:
        c = prep.cands[m.name][m.cand]
        Xf, of = prep.filtered[m.name][m.cand]
        nk = c.X.shape[2]
        if nk:
            parts.append(Xf)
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
        for f, th in zip(folds(prep.n_blocks, len(self.fold_thetas)), self.fold_thetas):
            rows = np.isin(data.block, blocks[f])
            pred = np.zeros((data.n, 6))
            for i, m in enumerate(self.members):
                pred += prep.cands[m.name][m.cand].predict(self.member_theta(i, th))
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

    def bic(js_, p):
        sse = float(js_.sse_blocks(js_.fit(np.ones(nb))).sum())
        return n_eff * math.log(max(sse, 1e-300) / n) + p * math.log(n_eff)

    def n_params(ms):
        return sum(prep.cands[m.name][m.cand].n_params for m in ms)

    while len(members) < rule.max_effects:
        have = {m.name for m in members}
        best = None
        for name, sc in by_name.items():
            if name in have or any(name in NESTS.get(h, ()) for h in have):
                continue
            for ci in _options(prep, sc):
                trial = _with(members, Member(name, ci))
                jt = joint_stats(prep, trial)
                t, fits = cv_sse(prep, jt)
                gain = cur.sum() - t.sum()
                if best is None or gain > best[0]:
                    best = (gain, trial, jt, t, fits)
        if best is None:
            break
        gain, trial, jt, t, fits = best
        d = cur - t
        pos = float(np.mean([w @ d > 0 for w in boots]))
        over_noise = gain / (n * noise_floor ** 2) if noise_floor else float("inf")
        excess = cur.sum() - n * noise_floor ** 2 if noise_floor else cur.sum()
        share_excess = gain / excess if excess > 0 else float("inf")
        ok = (gain >= rule.min_gain_of_gap * s0 and gain >= rule.min_gain_of_rest * cur.sum()
              and pos >= rule.min_boot_positive
              and (over_noise >= rule.min_gain_over_noise or share_excess >= rule.min_share_of_excess)
              and bic(jt, n_params(trial)) < bic(js, n_params(members)))
        history.append({"candidate": trial[-1].name.value, "gain_of_gap": gain / s0,
                        "gain_of_rest": gain / max(cur.sum(), 1e-300), "boot_positive": pos,
                        "gain_over_noise_power": over_noise if noise_floor else None,
                        "rest_over_noise_power": cur.sum() / (n * noise_floor ** 2) if noise_floor else None,
                        "share_of_excess_over_noise": share_excess if np.isfinite(share_excess) else None,
                        "accepted": bool(ok)})
        if not ok:
            break
        members, js, cur, cur_fits = trial, jt, t, fits
    out = SetFit(js, js.fit(np.ones(nb)), cur_fits, cur, history=history)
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
    for w in boots:
        th = js.fit(w)
        nw = float(w @ prep.rows_per_block) * prep.y.shape[1]
        full = n_eff * math.log(max(float(w @ js.sse_blocks(th)), 1e-300) / nw)
        for i, m in enumerate(fit.members):
            c = prep.cands[m.name][m.cand]
            for key, v in (c.physical(fit.member_theta(i, th)) if c.physical else {}).items():
                samples[i].setdefault(key, []).append(float(v))
            if k > 1:
                sub = tuple(j != i for j in range(k))
                red = n_eff * math.log(max(float(w @ js.sse_blocks(js.fit(w, sub))), 1e-300) / nw)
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
