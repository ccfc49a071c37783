"""The selected set's fit: members, their joint per-block sufficient statistics, blocked cross-validation, each
member's share of the gap (Shapley value of the held-out reduction, with a block-bootstrap interval) and its
physical parameters with how often it stays worth its BIC penalty (px4mix.gap.multi.forward_select selects it).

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
from px4mix.gap.select import Prepared, folds, solve_signed

GRID_NEIGHBOURS = 2  # grid effects (lag, delay) try their best single candidate and this many on each side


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


def options_around(prep: Prepared, m: Member, k: int = GRID_NEIGHBOURS) -> list[int]:
    """A grid member's candidate and its ``k`` neighbours on each side (sorted by the grid parameter)."""
    cands = prep.cands[m.name]
    key = cands[m.cand].grid
    order = np.argsort([c.fixed[key] for c in cands])
    j = int(np.flatnonzero(order == m.cand)[0])
    return [int(i) for i in order[max(j - k, 0):j + k + 1]]


def shares(prep: Prepared, fit: SetFit, boots: list[np.ndarray]) -> None:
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


def member_params(prep: Prepared, fit: SetFit, boots: list[np.ndarray], n_eff: float, n: float) -> None:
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
