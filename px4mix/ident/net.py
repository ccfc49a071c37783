"""The study's NARX net (one hidden layer of 5 tanh units, 1 input lag, 3 output lags), trained for free run.

    z_y(k) = w2 . tanh(W1 [z_y(k-1), z_y(k-2), z_y(k-3), z_u(k-nk)] + b1) + b2,
    z_y = (y - mean_y) / sd_y,  z_u = (u - mean_u) / sd_u   (training-block statistics; the lags and the target
                                                             share one scaling, so the recursion is closed)
A net trained only series-parallel (one step ahead, the true past outputs as regressors) learns y(k) ~ y(k-1) on
a slowly varying, integrating plant and drifts in free run (issue 16: -187 % held-out free-run fit with 97 % one
step). Training here, all on the training blocks:
  1. ``restarts`` random initialisations, each trained one step ahead (full-batch L-BFGS, float64);
  2. the ``refine`` best of them by VALIDATION free-run fit are trained parallel (multi-step: simulated from the
     true initial lags over windows of ``horizons_s`` seconds, a curriculum from short to long; back-propagation
     through time, L-BFGS) in chunks of ``chunk_iter`` iterations;
  3. early stopping: every candidate (after step 1 and after each chunk of step 2) is scored by its free-run fit
     on the validation blocks; the best is kept. The held-out test blocks are never looked at.
Restart 0 starts as the least-squares linear model of the same regressors (``linear_init``), so the chosen net
is never worse on validation data than the linear ARX(3, 1, nk) it contains. The single input lag nk is chosen
by that linear model's validation free-run fit (``select_input_lag``).
The output is a tanh layer's linear image, so a free-run simulation stays bounded (|z_y| <= |w2|_1 + |b2|).
Losses and gradients (one step, and back-propagation through time for the multi-step windows) are written out in
numpy for this one-layer net, and minimised by a small L-BFGS (``_lbfgs``): no torch import (seconds per process
on this machine) and no threaded BLAS for a 26-parameter problem.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

import numpy as np

from px4mix.ident.data import Block

log = logging.getLogger(__name__)

LINEAR_RANGE = 0.02  # |pre-activation| of the linear start's unit: tanh(z) = z (1 - z^2 / 3 ...), 1e-4 relative


@dataclass(frozen=True)
class NetTraining:
    restarts: int = 4
    refine: int = 2  # restarts trained multi-step (the best by validation free-run fit after one-step training)
    one_step_iter: int = 60
    horizons_s: tuple[float, ...] = (0.3, 1.5)  # multi-step windows, short to long
    chunk_iter: int = 20  # L-BFGS iterations between two validation checks
    chunks: int = 2  # per horizon (these defaults: the best mean VALIDATION free-run fit of 4 variants over 8
    #                  axis/loop cases of px4mix sim and two real logs, 2026-12-21)
    max_windows: int = 160  # windows per horizon (evenly spread over the training blocks)
    seed: int = 0
    linear_init: bool = True  # restart 0 starts as the least-squares linear model of the same regressors


def _sim_batch(params: dict, zy0: np.ndarray, zu: np.ndarray, lens: np.ndarray, ny: int) -> np.ndarray:
    """Free run of several blocks at once: zy0 (B, ny) initial lags (oldest first), zu (B, n) the input acting at
    each predicted sample, lens (B,) valid lengths. Returns (B, n) predictions (NaN past each block's length)."""
    W1, b1, w2, b2 = params["W1"], params["b1"], params["w2"], params["b2"]
    Wy, wu = W1[:, :ny], W1[:, ny]
    B, n = zu.shape
    lags = [zy0[:, ny - 1 - i].copy() for i in range(ny)]  # lags[i] = z_y(k-1-i)
    out = np.full((B, n), np.nan)
    for k in range(n):
        pre = b1[None, :] + zu[:, k:k + 1] * wu[None, :]
        for i in range(ny):
            pre = pre + lags[i][:, None] * Wy[None, :, i]
        v = np.tanh(pre) @ w2 + b2
        out[:, k] = v
        lags = [v] + lags[:-1]
    out[np.arange(n)[None, :] >= lens[:, None]] = np.nan
    return out


def _lbfgs(f, x0: np.ndarray, iters: int, memory: int = 10) -> tuple[np.ndarray, float]:
    """Minimise f (x -> (value, gradient)) by L-BFGS (two-loop recursion, Armijo backtracking), ``iters``
    iterations at most. Own ~30 lines instead of torch.optim.LBFGS (its first use imports torch._dynamo: seconds
    per process) or scipy's L-BFGS-B (its Fortran core calls threaded BLAS: 13 ms per iteration for 26 parameters
    at load 18 on 2 cores)."""
    x = np.array(x0, dtype=float)
    fx, g = f(x)
    S: list[np.ndarray] = []
    Yd: list[np.ndarray] = []
    for _ in range(iters):
        q, alphas = g.copy(), []
        for s, y in zip(reversed(S), reversed(Yd)):
            rho = 1.0 / float(y @ s)
            a = rho * float(s @ q)
            q -= a * y
            alphas.append((rho, a, s, y))
        gamma = float(S[-1] @ Yd[-1]) / float(Yd[-1] @ Yd[-1]) if S else 1.0 / max(float(np.sqrt(g @ g)), 1e-12)
        r = gamma * q
        for rho, a, s, y in reversed(alphas):
            r += s * (a - rho * float(y @ r))
        d = -r
        gd = float(g @ d)
        if not gd < 0:  # not a descent direction: restart from steepest descent
            S.clear(), Yd.clear()
            d, gd = -g * gamma, -float(g @ g) * gamma
        t = 1.0
        for _ in range(25):
            xn = x + t * d
            fn, gn = f(xn)
            if math.isfinite(fn) and fn <= fx + 1e-4 * t * gd:
                break
            t *= 0.5
        else:
            break
        s, y = xn - x, gn - g
        if float(s @ y) > 1e-12 * max(float(s @ s), 1e-300):
            S.append(s), Yd.append(y)
            if len(S) > memory:
                S.pop(0), Yd.pop(0)
        done = abs(fx - fn) <= 1e-13 * max(abs(fx), 1.0)
        x, fx, g = xn, fn, gn
        if done or float(g @ g) < 1e-20:
            break
    return x, fx


def select_input_lag(train: list[Block], val: list[Block], ny: int, delays, dt_s: float) -> tuple[int, list]:
    """The net's one input lag nk: the delay whose affine ARX(ny, 1, nk) (with the constant the net's biases give
    it) of the same regressors has the best validation free-run fit (an ARX with several input lags may prefer another delay: its b-polynomial spreads
    the response over lags the net does not have)."""
    from px4mix.ident.linear import Orders, evaluate, fit_linear

    rows = []
    for nk in delays:
        try:
            f = evaluate(fit_linear(train, Orders(ny, 1, nk), dt_s, offset=True), val)["free_run"]
        except Exception as e:  # noqa: BLE001 (a singular candidate is skipped, with its reason)
            log.debug("input lag %d skipped: %s", nk, e)
            continue
        rows.append({"nk": int(nk), "val_free_run": float(f) if math.isfinite(f) else None})
    ok = [r for r in rows if r["val_free_run"] is not None]
    return (max(ok, key=lambda r: r["val_free_run"])["nk"] if ok else 1), rows


class NetNarx:
    kind = "narx_net"

    def __init__(self, ny: int = 3, nk: int = 1, hidden: int = 5, *, rate_hz: float = 50.0,
                 training: NetTraining | None = None, seed: int | None = None):
        self.ny, self.nk, self.hidden, self.dt_s = ny, nk, hidden, 1.0 / float(rate_hz)
        tr = training or NetTraining()
        self.training = tr if seed is None else NetTraining(**{**asdict(tr), "seed": seed})
        self.start = max(ny, nk)
        self.params: dict | None = None
        self.selection: dict = {}

    # --- scaling and features
    def _zu(self, u: np.ndarray) -> np.ndarray:
        return (np.asarray(u, float) - self.mu_u) / self.sd_u

    def _zy(self, y: np.ndarray) -> np.ndarray:
        return (np.asarray(y, float) - self.mu_y) / self.sd_y

    def _features(self, zu: np.ndarray, zy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, n = self.start, zy.size
        cols = [zy[m - i: n - i] for i in range(1, self.ny + 1)] + [zu[m - self.nk: n - self.nk]]
        return np.stack(cols, axis=1), zy[m:]

    def _windows(self, blocks: list[Block], H: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(zy0 (W, ny), zu (W, H), target (W, H)) windows of H predicted samples spread over the blocks."""
        m = self.start
        starts = [(bi, s) for bi, b in enumerate(blocks) for s in range(m, b.y.size - H + 1, max(H // 2, 1))]
        if len(starts) > self.training.max_windows:
            pick = np.linspace(0, len(starts) - 1, self.training.max_windows).round().astype(int)
            starts = [starts[i] for i in pick]
        zy0, zu, tgt = [], [], []
        for bi, s in starts:
            b = blocks[bi]
            zyb, zub = self._zy(b.y), self._zu(b.u)
            zy0.append(zyb[s - self.ny: s])
            zu.append(zub[s - self.nk: s - self.nk + H])
            tgt.append(zyb[s: s + H])
        return np.array(zy0), np.array(zu), np.array(tgt)

    def _val_fit(self, params: dict, blocks: list[Block]) -> float:
        from px4mix.ident.validate import nrmse_fit

        good = [b for b in blocks if b.y.size > self.start + 2]
        if not good:
            return -math.inf
        sims = self._simulate_blocks(params, good)
        f = nrmse_fit([b.y[self.start:] for b in good], sims)
        return f if math.isfinite(f) else -math.inf

    def _simulate_blocks(self, params: dict, blocks: list[Block]) -> list[np.ndarray]:
        m = self.start
        n = max(b.y.size for b in blocks) - m
        zy0 = np.array([self._zy(b.y[m - self.ny: m]) for b in blocks])
        zu = np.zeros((len(blocks), n))
        for i, b in enumerate(blocks):
            z = self._zu(b.u)
            zu[i, : b.y.size - m] = z[m - self.nk: b.y.size - self.nk]
        lens = np.array([b.y.size - m for b in blocks])
        out = _sim_batch(params, zy0, zu, lens, self.ny)
        return [out[i, : lens[i]] * self.sd_y + self.mu_y for i in range(len(blocks))]

    # --- training
    def _unpack(self, x: np.ndarray) -> dict:
        h, nin = self.hidden, self.ny + 1
        W1 = x[: h * nin].reshape(h, nin)
        return {"W1": W1, "b1": x[h * nin: h * nin + h], "w2": x[h * nin + h: h * nin + 2 * h],
                "b2": float(x[-1])}

    def _pack(self, p: dict) -> np.ndarray:
        return np.concatenate([p["W1"].ravel(), p["b1"], p["w2"], [p["b2"]]])

    def _one_step_loss(self, X: np.ndarray, Y: np.ndarray):
        """Mean squared one-step error and its gradient (flat parameter vector); einsum, not threaded BLAS."""
        def f(x):
            p = self._unpack(x)
            Hh = np.tanh(np.einsum("ni,hi->nh", X, p["W1"]) + p["b1"])
            r = np.einsum("nh,h->n", Hh, p["w2"]) + p["b2"] - Y
            dv = 2.0 * r / r.size
            dpre = dv[:, None] * p["w2"][None, :] * (1.0 - Hh * Hh)
            g = np.concatenate([np.einsum("nh,ni->hi", dpre, X).ravel(), dpre.sum(axis=0),
                                np.einsum("nh,n->h", Hh, dv), [dv.sum()]])
            return float(np.mean(r * r)), g
        return f

    def _multi_step_loss(self, zy0: np.ndarray, zu: np.ndarray, tgt: np.ndarray):
        """Mean squared free-run error over windows (simulated from their true initial lags) and its gradient by
        back-propagation through time, written out for this one-layer net."""
        ny = self.ny
        B, Hn = zu.shape

        def f(x):
            p = self._unpack(x)
            Wy, wu, b1, w2, b2 = p["W1"][:, :ny], p["W1"][:, ny], p["b1"], p["w2"], p["b2"]
            Hs = np.empty((B, Hn, self.hidden))
            Xl = np.empty((B, Hn, ny))  # Xl[:, k, i] = z_y(k - 1 - i)
            V = np.empty((B, Hn))
            lags = zy0[:, ::-1].copy()  # newest first
            u_pre = zu[:, :, None] * wu[None, None, :] + b1
            for k in range(Hn):
                Xl[:, k] = lags
                hk = np.tanh(lags @ Wy.T + u_pre[:, k])
                Hs[:, k] = hk
                v = hk @ w2 + b2
                V[:, k] = v
                lags = np.concatenate([v[:, None], lags[:, :-1]], axis=1)
            r = V - tgt
            G = 2.0 * r / r.size  # dL/dv_k, direct part; the lag paths are added below
            D = np.zeros_like(Hs)  # dL/dpre_k
            for k in range(Hn - 1, -1, -1):
                gk = G[:, k].copy()
                for i in range(ny):
                    if k + 1 + i < Hn:
                        gk += D[:, k + 1 + i] @ Wy[:, i]
                G[:, k] = gk
                D[:, k] = gk[:, None] * w2[None, :] * (1.0 - Hs[:, k] ** 2)
            gW1 = np.concatenate([np.einsum("bkh,bki->hi", D, Xl), np.einsum("bkh,bk->h", D, zu)[:, None]], axis=1)
            g = np.concatenate([gW1.ravel(), D.sum(axis=(0, 1)), np.einsum("bkh,bk->h", Hs, G), [G.sum()]])
            return float(np.mean(r * r)), g
        return f

    def _init_random(self, rng: np.random.Generator) -> np.ndarray:
        h, nin = self.hidden, self.ny + 1
        return self._pack({"W1": rng.normal(size=(h, nin)) / math.sqrt(nin), "b1": 0.1 * rng.normal(size=h),
                           "w2": rng.normal(size=h) / math.sqrt(h), "b2": 0.0})

    def _init_linear(self, X: np.ndarray, Y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The net as the linear ARX(ny, 1, nk) of its own regressors: unit 0 in tanh's linear range
        (|pre-activation| <= LINEAR_RANGE on the training data) carries the least-squares fit, the others start silent."""
        from px4mix.ident.linear import _lstsq

        A = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
        theta = _lstsq(A, Y)
        eps = LINEAR_RANGE / max(float(np.abs(np.einsum("ij,j->i", A, theta)).max()), 1e-9)
        p = self._unpack(self._init_random(rng).copy())
        p["W1"][0], p["b1"][0] = eps * theta[:-1], eps * theta[-1]
        p["w2"][:] = 0.0  # silent: their output weights get gradients, so training can switch them on
        p["w2"][0] = 1.0 / eps
        return self._pack(p)

    def fit(self, blocks: list[Block], val_blocks: list[Block] | None = None) -> "NetNarx":
        tr = self.training
        blocks = [b for b in blocks if b.y.size > self.start + 2]
        u_all = np.concatenate([b.u for b in blocks])
        y_all = np.concatenate([b.y for b in blocks])
        self.mu_u, self.sd_u = float(u_all.mean()), float(u_all.std() + 1e-12)
        self.mu_y, self.sd_y = float(y_all.mean()), float(y_all.std() + 1e-12)
        parts = [self._features(self._zu(b.u), self._zy(b.y)) for b in blocks]
        X = np.concatenate([p[0] for p in parts])
        Y = np.concatenate([p[1] for p in parts])
        val = [b for b in (val_blocks or []) if b.y.size > self.start + 2]
        rng = np.random.default_rng(int(tr.seed))
        one_step = self._one_step_loss(X, Y)

        def score(x, train_loss):
            return self._val_fit(self._unpack(x), val) if val else -train_loss

        history, cands = [], []
        best = (-math.inf, None, {})
        for r in range(tr.restarts):
            linear = r == 0 and tr.linear_init
            x = self._init_linear(X, Y, rng) if linear else self._init_random(rng)
            if linear:
                s = score(x, one_step(x)[0])
                history.append({"restart": r, "init": "linear", "stage": "init", "val_free_run": s if val else None})
                best = (s, x.copy(), {"restart": r, "stage": "init"})
            x, loss = _lbfgs(one_step, x, tr.one_step_iter)
            s = score(x, loss)
            history.append({"restart": r, "init": "linear" if linear else "random", "stage": "one_step",
                            "val_free_run": s if val else None})
            cands.append((s, r, x))
            if s > best[0] or best[1] is None:
                best = (s, x.copy(), {"restart": r, "stage": "one_step"})
        cands.sort(key=lambda c: -c[0])
        for _, r, x in cands[: tr.refine]:
            for H_s in tr.horizons_s:
                H = max(int(round(H_s / self.dt_s)), 2)
                wins = self._windows(blocks, H)
                if wins[0].shape[0] == 0:
                    continue
                loss_fn = self._multi_step_loss(*wins)
                for c in range(tr.chunks):
                    x, loss = _lbfgs(loss_fn, x, tr.chunk_iter)
                    s = score(x, loss)
                    history.append({"restart": r, "stage": f"multi_step_{H_s:g}s", "chunk": c,
                                    "val_free_run": s if val else None})
                    if s > best[0]:
                        best = (s, x.copy(), {"restart": r, "stage": f"multi_step_{H_s:g}s", "chunk": c})
        self.params = self._unpack(best[1].copy())
        self.selection = {"rule": "highest validation free-run fit over restarts and training checkpoints"
                          if val else "lowest training loss (no validation blocks)",
                          "chosen": best[2], "val_free_run": best[0] if val else None,
                          "training": asdict(tr), "history": history}
        return self

    # --- prediction
    def one_step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        X, _ = self._features(self._zu(u), self._zy(y))
        p = self.params
        return (np.tanh(X @ p["W1"].T + p["b1"]) @ p["w2"] + p["b2"]) * self.sd_y + self.mu_y

    def simulate(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._simulate_blocks(self.params, [Block(0, 0.0, np.asarray(u, float), np.asarray(y, float))])[0]

    def residuals(self, u, y):
        return y[self.start:] - self.one_step(u, y)
