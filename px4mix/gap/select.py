"""Which effect: fit every candidate on training blocks, score on held-out blocks, weigh by BIC with an effective
sample size, count bootstrap selections, and turn the evidence into a verdict.

All fits use per-block sufficient statistics of the low-passed, noise-weighted residual (G = X'X, h = X'z,
s = z'z per 2 s block), so blocked cross-validation and the block bootstrap refit every candidate exactly at the
cost of a few small solves.
"""

from __future__ import annotations

import enum
import itertools
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from px4mix.gap.effects import Candidate, EffectName
from px4mix.gap.residuals import GapData

log = logging.getLogger(__name__)


class Verdict(str, enum.Enum):
    EFFECT = "effect"
    AMBIGUOUS = "ambiguous"
    NONE = "none"


# manoeuvres that separate the known confounders (REFERENCE.md section 6)
SEPARATING_MANOEUVRES = {
    frozenset({"thrust_scale", "battery_sag"}): "hover at constant throttle early and late in the pack (voltage range "
                                                "> 5 %): a thrust-coefficient error is constant, sag tracks voltage",
    frozenset({"wind", "rotor_drag"}): "hover, then constant-speed legs in opposite directions: wind is a world-frame "
                                       "bias present in hover, drag scales with airspeed and vanishes in hover",
    frozenset({"ground_effect", "thrust_scale"}): "hover at 1, 2 and 5 rotor radii and above 10 R: ground effect "
                                                  "depends on height, a thrust error does not",
    frozenset({"ground_effect", "battery_sag"}): "hover low and high at the same battery voltage",
    frozenset({"motor_weak", "com_offset"}): "yaw steps and a slow yaw rotation in hover: a weak motor adds a yaw "
                                             "signature and a higher command on that motor, a CoM offset does not",
    frozenset({"motor_lag", "actuator_delay"}): "throttle and attitude steps or a chirp above 1/(2 pi tau): delay "
                                                "shifts phase without attenuation, lag attenuates",
    frozenset({"motor_weak", "thrust_scale"}): "roll/pitch/yaw doublets: a weak motor unbalances one arm",
    frozenset({"mass_change", "thrust_scale"}): "roll/pitch doublets: a thrust error scales the moments too, a "
                                                "mass change only the specific force",
    frozenset({"mass_change", "battery_sag"}): "hover early and late in the pack: sag tracks voltage, a mass "
                                               "change does not",
    frozenset({"blade_flapping", "com_offset"}): "hover, then constant-speed legs forward, backward and sideways: "
                                                 "a CoM offset needs the same motor split in hover, the flapping "
                                                 "moment grows with airspeed and reverses with direction",
    frozenset({"blade_flapping", "motor_weak"}): "hover, then legs in opposite directions: a weak motor's split is "
                                                 "there in hover, the flapping moment reverses with direction",
    frozenset({"rotor_drag", "frame_drag"}): "constant-speed legs at 2, 5 and 10 m/s: rotor drag grows linearly "
                                             "with airspeed, frame drag with its square",
    frozenset({"translational_lift", "thrust_scale"}): "hover, then constant-speed legs at 2, 5 and 10 m/s: the lift "
                                                        "grows with the square of speed, a thrust error does not",
    frozenset({"translational_lift", "frame_drag"}): "level legs at several speeds: lift pushes along the thrust "
                                                     "axis, frame drag against the velocity",
    frozenset({"wind", "frame_drag"}): "hover, then constant-speed legs in opposite directions: wind is a "
                                       "world-frame bias present in hover",
}


def separating_manoeuvre(a: str, b: str) -> str:
    return SEPARATING_MANOEUVRES.get(frozenset({a, b}),
                                     f"a manoeuvre that excites the {a} and {b} regressors independently")


@dataclass
class BlockStats:
    G: np.ndarray  # (nb, k, k)
    h: np.ndarray  # (nb, k)
    s: np.ndarray  # (nb,)

    def sse(self, theta: np.ndarray) -> np.ndarray:
        """Per-block SSE for parameters theta."""
        if theta.size == 0:
            return self.s.copy()
        return self.s - 2 * self.h @ theta + np.einsum("bij,i,j->b", self.G, theta, theta)


def solve_signed(G: np.ndarray, h: np.ndarray, sign: tuple[int, ...]) -> np.ndarray:
    """min theta' G theta - 2 h' theta subject to the column signs (+1 >= 0, -1 <= 0, 0 free); k <= ~4."""
    k = h.shape[0]
    if k == 0:
        return np.zeros(0)
    ridge = 1e-12 * (np.trace(G) / k + 1e-300)
    best, best_val = np.zeros(k), 0.0
    for r in range(k, 0, -1):
        for S in itertools.combinations(range(k), r):
            S = list(S)
            try:
                th_s = np.linalg.solve(G[np.ix_(S, S)] + ridge * np.eye(r), h[S])
            except np.linalg.LinAlgError:
                continue
            if any(sign[j] * th_s[i] < 0 for i, j in enumerate(S)):
                continue
            th = np.zeros(k)
            th[S] = th_s
            val = th @ G @ th - 2 * h @ th
            if val < best_val:
                best, best_val = th, val
        if best_val < 0 and all(s == 0 for s in sign):
            break
    return best


# A grid effect's low-passed offsets are kept at the best grid point of its profile and this many on each side
# (the neighbourhood setfit.GRID_NEIGHBOURS re-profiles, and one more); the others (~27 of 37 on a 3-minute log,
# 2 MB each) are remade on first use, which set fits walking the grid rarely need.
KEEP_AROUND_BEST = 3


class GridOffsets(Sequence):
    """An effect's (Xf, offset) per candidate, as Prepared.filtered holds them, with some offsets released and
    remade (Candidate.scored_offset_of, the builder's own arithmetic) and kept once read."""

    def __init__(self, items: list[tuple[None, np.ndarray | None]], cands: list[Candidate]):
        self._items, self._cands = items, cands

    def __getitem__(self, i):
        if self._items[i][1] is None:
            self._items[i] = (None, self._cands[i].scored_offset_of())
        return self._items[i]

    def __len__(self) -> int:
        return len(self._items)

    def stored(self) -> list[tuple[None, np.ndarray]]:
        """The items held now (kept near the best, or remade since)."""
        return [item for item in self._items if item[1] is not None]


@dataclass
class Prepared:
    """Candidates reduced to block statistics of the filtered, weighted residual."""

    data: GapData
    rows: np.ndarray  # indices of usable rows
    block_of_row: np.ndarray  # compact block index per usable row
    n_blocks: int
    rows_per_block: np.ndarray
    y: np.ndarray  # (n_rows, 6) weighted filtered residual
    s0: np.ndarray  # (nb,) nominal SSE per block
    cands: dict[EffectName, list[Candidate]]
    stats: dict[EffectName, list[BlockStats]] = field(default_factory=dict)
    filtered: dict[EffectName, Sequence[tuple[np.ndarray | None, np.ndarray | None]]] = field(default_factory=dict)
    n_eff: float | None = None  # set by score_effects: candidates of one effect with more parameters pay BIC


def _block_sum(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return np.add.reduceat(x, starts, axis=0)


def prepare_stats(data: GapData, cands: dict[EffectName, list[Candidate]] | Iterable[tuple[EffectName, list[Candidate]]]
                  ) -> Prepared:
    """Block statistics of every candidate. ``cands`` may be an iterator (effects.iter_candidates): each effect is
    then reduced before the next is built. Only the low-passed regressors are kept (Candidate.columns remakes a raw
    one), and a grid effect's low-passed offsets only near its best (GridOffsets). On a 3-minute log the peak fell
    from 352 to 164 MB, and with it a cold process's first-touch page faults."""
    rows = data.scored_rows
    blocks = data.block[rows]
    uniq, block_of_row = np.unique(blocks, return_inverse=True)
    starts = np.flatnonzero(np.r_[True, np.diff(block_of_row) != 0])
    w = 1.0 / data.noise_sigma
    y = data.resid[rows] * w
    s0 = _block_sum(np.sum(y * y, axis=1), starts)
    prep = Prepared(data, rows, block_of_row, len(uniq), np.diff(np.r_[starts, len(rows)]), y, s0, {})
    for name, clist in (cands.items() if isinstance(cands, dict) else cands):
        st, fl = [], []
        for c in clist:
            k = c.n_linear
            Xf = data.lowpass(c.X.reshape(data.n, -1)).reshape(c.X.shape)[rows] * w[None, :, None] if k else None
            if k and c.remake is not None:
                c.X = None  # only the low-passed copy is kept (Candidate.columns remakes the raw one on demand)
            of = None
            if c.offset_of is not None:  # the builder's hand-over, or its own arithmetic again
                of = c.scored_offset if c.scored_offset is not None else c.scored_offset_of()
                c.scored_offset = None  # handed over
            z = y - of if of is not None else y
            if k:
                G = _block_sum(np.einsum("nci,ncj->nij", Xf, Xf), starts)
                h = _block_sum(np.einsum("nci,nc->ni", Xf, z), starts)
            else:
                G = np.zeros((len(starts), 0, 0))
                h = np.zeros((len(starts), 0))
            s = _block_sum(np.sum(z * z, axis=1), starts)
            st.append(BlockStats(G, h, s))
            fl.append((Xf, of))
        if clist and clist[0].grid is not None and all(c.scored_offset_of is not None for c in clist):
            fl = _release_far_grid_points(clist, st, fl)
        prep.cands[name] = clist
        prep.stats[name] = st
        prep.filtered[name] = fl
    return prep


def _release_far_grid_points(clist: list[Candidate], st: list[BlockStats], fl: list) -> GridOffsets:
    key = clist[0].grid
    order = np.argsort([c.fixed[key] for c in clist])
    best = int(np.argmin([s.s.sum() for s in st]))  # the profile's best: all grid points have one parameter
    j = int(np.flatnonzero(order == best)[0])
    near = set(order[max(j - KEEP_AROUND_BEST, 0):j + KEEP_AROUND_BEST + 1].tolist())
    return GridOffsets([item if i in near else (None, None) for i, item in enumerate(fl)], clist)


def fit_effect(prep: Prepared, name: EffectName, weights: np.ndarray) -> tuple[int, np.ndarray, float]:
    """Best candidate (index, theta, weighted SSE) of an effect on blocks weighted by ``weights`` (nb,). Once
    ``prep.n_eff`` is known, candidates with more parameters (an onset) must pay their BIC penalty."""
    best, best_crit = (0, np.zeros(0), np.inf), np.inf
    for i, (c, st) in enumerate(zip(prep.cands[name], prep.stats[name])):
        G = np.einsum("b,bij->ij", weights, st.G)
        h = weights @ st.h if st.h.shape[1] else np.zeros(0)
        th = solve_signed(G, h, c.sign)
        sse = float(weights @ st.sse(th))
        crit = sse if prep.n_eff is None else \
            prep.n_eff * np.log(max(sse, 1e-300)) + c.n_params * np.log(prep.n_eff)
        if crit < best_crit:
            best, best_crit = (i, th, sse), crit
    return best


def folds(n_blocks: int, k: int = 5) -> list[np.ndarray]:
    """Blocked CV: whole 2 s blocks (longer than the residual's autocorrelation, so samples of one block never
    straddle train and test), dealt to the folds in turn. Interleaved rather than contiguous groups: an effect
    with an onset (a motor fault 3 s before the end, a payload dropped early) has all its evidence in one fifth
    of the flight, which a contiguous fold would hold out entirely."""
    k = min(k, n_blocks)
    return [f for f in (np.arange(i, n_blocks, k) for i in range(k)) if f.size]


def effective_sample_size(e: np.ndarray, max_lag: int) -> tuple[float, float]:
    """(n_eff, tau_int) for residual channels e (n, c): tau = 1 + 2 sum_k rho_k, summed until rho first drops
    below zero (Geyer's initial positive sequence, simplified), averaged over channels."""
    n = e.shape[0]
    taus = []
    for j in range(e.shape[1]):
        x = e[:, j] - e[:, j].mean()
        var = float(x @ x)
        if var <= 0:
            continue
        f = np.fft.rfft(x, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[: max_lag + 1] / var
        neg = np.flatnonzero(acf[1:] <= 0)
        last = neg[0] if neg.size else max_lag
        taus.append(1.0 + 2.0 * float(np.sum(acf[1:last + 1])))
    tau = float(np.mean(taus)) if taus else 1.0
    tau = max(tau, 1.0)
    return n * e.shape[1] / tau, tau


@dataclass
class EffectScore:
    name: EffectName
    heldout_reduction: float
    ci: tuple[float, float]
    sse_full: float
    bic: float
    n_params: int
    candidate: int
    theta: np.ndarray
    fold_fits: list  # per fold (candidate index, theta)
    bic_weight: float = 0.0
    selection_freq: float = 0.0
    params: dict = field(default_factory=dict)
    param_ci: dict = field(default_factory=dict)
    test_sse_blocks: np.ndarray | None = None
    boot_heldout: np.ndarray | None = None  # held-out reduction on each block-bootstrap resample (shared resamples)


def score_effects(prep: Prepared, *, n_boot: int = 200, n_folds: int = 5, seed: int = 0) -> tuple[list[EffectScore], dict]:
    rng = np.random.default_rng(seed)
    nb = prep.n_blocks
    ones = np.ones(nb)
    fl = folds(nb, n_folds)
    max_lag = int(min(len(prep.rows) // 4, round(3.0 / prep.data.dt_s)))
    if prep.cands:  # effective sample size after the best plain fit, so candidates can be compared by BIC
        prep.n_eff = None
        fits = {name: fit_effect(prep, name, ones) for name in prep.cands}
        name0 = min(fits, key=lambda k: fits[k][2])
        e0 = _residual_of(prep, name0, fits[name0][0], fits[name0][1])
        prep.n_eff = effective_sample_size(e0, max_lag)[0]
    boot_idx = [rng.integers(0, nb, nb) for _ in range(n_boot)]
    boot_w = [np.bincount(b, minlength=nb).astype(float) for b in boot_idx]
    scores = []
    for name in prep.cands:
        test_sse = np.zeros(nb)
        fold_fits = []
        for f in fl:
            wtrain = ones.copy()
            wtrain[f] = 0.0
            ci, th, _ = fit_effect(prep, name, wtrain)
            test_sse[f] = prep.stats[name][ci].sse(th)[f]
            fold_fits.append((ci, th))
        red = 1.0 - test_sse.sum() / prep.s0.sum()
        reds = [1.0 - test_sse[b].sum() / prep.s0[b].sum() for b in boot_idx]
        ci_full, th_full, sse_full = fit_effect(prep, name, ones)
        c = prep.cands[name][ci_full]
        scores.append(EffectScore(name, float(red), (float(np.percentile(reds, 2.5)), float(np.percentile(reds, 97.5))),
                                  sse_full, np.nan, c.n_params, ci_full, th_full, fold_fits, test_sse_blocks=test_sse,
                                  boot_heldout=np.asarray(reds)))
    n = float(len(prep.rows) * prep.y.shape[1])
    s0 = float(prep.s0.sum())
    # effective sample size from the best model's residual (its remaining autocorrelation is noise + filter)
    best = min(scores, key=lambda s: s.sse_full) if scores else None
    e = prep.y if best is None else residual_after(prep, best)
    n_eff, tau = effective_sample_size(e, max_lag)
    bic_none = n_eff * np.log(s0 / n)
    for s in scores:
        s.bic = float(n_eff * np.log(s.sse_full / n) + s.n_params * np.log(n_eff))
    allbic = np.array([bic_none] + [s.bic for s in scores])
    wts = np.exp(-0.5 * (allbic - allbic.min()))
    wts /= wts.sum()
    for s, wgt in zip(scores, wts[1:]):
        s.bic_weight = float(wgt)
    # bootstrap: refit everything on each resample, pick the BIC winner, collect parameters
    wins = {"none": 0}
    wins.update({s.name.value: 0 for s in scores})
    theta_boot = {s.name: [] for s in scores}
    for w in boot_w:
        n_b = float(w @ prep.rows_per_block) * prep.y.shape[1]
        best_name, best_bic = "none", n_eff * np.log(float(w @ prep.s0) / n_b)
        for s in scores:
            ci, th, sse = fit_effect(prep, s.name, w)
            theta_boot[s.name].append((ci, th))
            b = n_eff * np.log(max(sse, 1e-300) / n_b) + prep.cands[s.name][ci].n_params * np.log(n_eff)
            if b < best_bic:
                best_name, best_bic = s.name.value, b
        wins[best_name] += 1
    for s in scores:
        s.selection_freq = wins[s.name.value] / n_boot
        s.params, s.param_ci = physical_params(prep, s, theta_boot[s.name])
        refine_grid(prep, s, n_eff, n)
    info = {"n_samples": int(n), "n_eff": float(n_eff), "autocorr_time_samples": tau, "n_blocks": nb,
            "n_folds": len(fl), "n_boot": n_boot, "bic_none": float(bic_none), "bic_weight_none": float(wts[0]),
            "selection_freq_none": wins["none"] / n_boot}
    return sorted(scores, key=lambda s: -s.heldout_reduction), info


def physical_params(prep: Prepared, s: EffectScore, boot: list) -> tuple[dict, dict]:
    c = prep.cands[s.name][s.candidate]
    est = c.physical(s.theta) if c.physical else {}
    samples = {}
    for ci, th in boot:
        cb = prep.cands[s.name][ci]
        for k, v in (cb.physical(th) if cb.physical else {}).items():
            samples.setdefault(k, []).append(float(v))
    ci_out = {}
    for k, vals in samples.items():
        vals = np.asarray(vals)
        ci_out[k] = {"std": float(np.std(vals)), "ci95": [float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))]}
    return {k: float(v) for k, v in est.items()}, ci_out


def refine_grid(prep: Prepared, s: EffectScore, n_eff: float, n: float) -> None:
    """For a 1-D grid effect (time constant, delay): parabola through the profile of n_eff ln(SSE/n) at the best
    grid point and its neighbours; the estimate is the vertex and the std the profile-likelihood curvature
    (a change of 1 in 2 log-likelihood)."""
    cands = prep.cands[s.name]
    key = cands[s.candidate].grid
    if key is None:
        return
    xs = np.array([c.fixed[key] for c in cands])
    order = np.argsort(xs)
    prof = np.array([n_eff * np.log(max(float(prep.stats[s.name][i].s.sum()), 1e-300) / n) for i in order])
    j = int(np.flatnonzero(order == s.candidate)[0])
    if 0 < j < len(xs) - 1:
        x3, y3 = xs[order][j - 1:j + 2], prof[j - 1:j + 2]
        a, b, _ = np.polyfit(x3, y3, 2)
        if a > 0:
            x0 = float(np.clip(-b / (2 * a), x3[0], x3[2]))
            std = float(1.0 / np.sqrt(a))  # prof ~ -2 log L: a change of 1 at one std
            s.params[key] = x0
            s.param_ci[key] = {"std": std, "ci95": [x0 - 1.96 * std, x0 + 1.96 * std], "method": "profile likelihood"}
            return
    s.param_ci[key] = {"std": float(np.ptp(xs[order][max(j - 1, 0):j + 2]) / 2), "method": "grid half-step (edge)",
                       "ci95": [float(xs[order][max(j - 1, 0)]), float(xs[order][min(j + 1, len(xs) - 1)])]}


def residual_after(prep: Prepared, s: EffectScore) -> np.ndarray:
    return _residual_of(prep, s.name, s.candidate, s.theta)


def _residual_of(prep: Prepared, name: EffectName, cand: int, theta: np.ndarray) -> np.ndarray:
    Xf, of = prep.filtered[name][cand]
    e = prep.y.copy()
    if of is not None:
        e -= of
    if Xf is not None and theta.size:
        e -= np.einsum("nck,k->nc", Xf, theta)
    return e


def residual_checks(prep: Prepared, winner: EffectScore, others: list[EffectScore]) -> dict:
    """Whiteness of the remaining residual (block-scale ACF against the 95 % band) and its correlation with the
    remaining regressors' fitted predictions."""
    e = residual_after(prep, winner)
    step = max(1, int(round(0.5 / (prep.data.fc_hz * prep.data.dt_s))))  # decimate to ~2 fc: filter memory removed
    ed = e[::step]
    n = ed.shape[0]
    band = 1.96 / np.sqrt(n)
    lags = range(1, min(21, n // 4))
    acf = []
    for j in range(ed.shape[1]):
        x = ed[:, j] - ed[:, j].mean()
        v = float(x @ x) or 1.0
        acf.append([float(x[:-k] @ x[k:] / v) for k in lags])
    acf = np.array(acf)
    cross = {}
    for o in others:
        Xf, of = prep.filtered[o.name][o.candidate]
        p = np.zeros_like(e) if of is None else of.copy()
        if Xf is not None and o.theta.size:
            p += np.einsum("nck,k->nc", Xf, o.theta)
        denom = np.sqrt(np.sum(p * p) * np.sum(e * e))
        cross[o.name.value] = float(np.sum(p * e) / denom) if denom > 0 else 0.0
    return {"decimation": step, "acf_band": float(band), "acf_lag1_by_channel": acf[:, 0].tolist() if acf.size else [],
            "acf_outside_band_fraction": float(np.mean(np.abs(acf) > band)) if acf.size else 0.0,
            "white": bool(acf.size and np.mean(np.abs(acf) > band) < 0.2),
            "cross_correlation_with_other_effects": cross}


@dataclass(frozen=True)
class VerdictRule:
    min_reduction: float = 0.05  # held-out residual reduction an effect must reach to beat noise
    min_ci_lo: float = 0.01
    ambiguous_freq: float = 0.6  # winner picked in fewer bootstraps than this, runner-up in > 0.2: ambiguous
    ambiguous_reduction_gap: float = 0.1  # relative held-out gap below which the two are also compared


def decide(scores: list[EffectScore], info: dict, rule: VerdictRule = VerdictRule()) -> dict:
    """Verdict from held-out reduction (does it generalise), BIC (is it the simplest that does) and the bootstrap
    selection frequency (is the choice stable)."""
    if not scores:
        return {"effect": "none", "motor": None, "confidence": 0.0, "ambiguous_with": [], "kind": Verdict.NONE.value,
                "reason": "no effect is testable on this log"}
    top = scores[0]
    beats = (top.heldout_reduction >= rule.min_reduction and top.ci[0] > rule.min_ci_lo
             and top.bic < info["bic_none"])
    if not beats:
        # how often a block resample would also say none by this rule (no effect reaching the held-out threshold)
        boots = [s.boot_heldout for s in scores if s.boot_heldout is not None and s.boot_heldout.size]
        freq = float(np.mean(np.max(np.vstack(boots), axis=0) < rule.min_reduction)) if boots else \
            float(max(info["selection_freq_none"], 1.0 - top.selection_freq))
        return {"effect": "none", "motor": None, "kind": Verdict.NONE.value,
                "confidence": freq,
                "ambiguous_with": [],
                "reason": f"best effect {top.name.value} reduces the held-out residual by "
                          f"{100 * top.heldout_reduction:.1f} % (CI {100 * top.ci[0]:.1f}..{100 * top.ci[1]:.1f} %), "
                          + (f"below the {100 * rule.min_reduction:.0f} % needed to beat noise"
                             if top.heldout_reduction < rule.min_reduction else
                             f"but its CI's lower bound is under the {100 * rule.min_ci_lo:.0f} % needed to beat noise"
                             if top.ci[0] <= rule.min_ci_lo else "but BIC prefers no effect")}
    # effects that generalise about as well as the best; among them the simplest by BIC wins (a nesting effect,
    # wind over rotor_drag or battery_sag over thrust_scale, must earn its extra parameters)
    margin = max(0.01, rule.ambiguous_reduction_gap * top.heldout_reduction)
    near = [s for s in scores if top.heldout_reduction - s.heldout_reduction <= margin]
    a = min(near, key=lambda s: s.bic)
    motor = int(round(a.params["motor"])) if a.name == EffectName.MOTOR_WEAK else None  # PX4's 1-based Motor N
    rivals = [b for b in near if b is not a and (a.selection_freq < rule.ambiguous_freq and b.selection_freq > 0.2)]
    if rivals:
        b = rivals[0]
        return {"effect": "ambiguous", "motor": motor, "kind": Verdict.AMBIGUOUS.value,
                "confidence": float(a.selection_freq + b.selection_freq),
                "ambiguous_with": [a.name.value] + [r.name.value for r in rivals],
                "leading": a.name.value,
                "separating_manoeuvre": separating_manoeuvre(a.name.value, b.name.value),
                "reason": f"{a.name.value} and {b.name.value} explain the residual about equally "
                          f"({100 * a.heldout_reduction:.1f} % vs {100 * b.heldout_reduction:.1f} % held out; "
                          f"bootstrap picks {100 * a.selection_freq:.0f} % vs {100 * b.selection_freq:.0f} %)"}
    return {"effect": a.name.value, "motor": motor, "kind": Verdict.EFFECT.value,
            "confidence": float(a.selection_freq), "ambiguous_with": [],
            "reason": f"{a.name.value} reduces the held-out residual by {100 * a.heldout_reduction:.1f} % "
                      f"(CI {100 * a.ci[0]:.1f}..{100 * a.ci[1]:.1f} %), picked in {100 * a.selection_freq:.0f} % of "
                      f"bootstrap resamples"}
