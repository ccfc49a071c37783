"""ARX and ARMAX models with an optional constant input disturbance, estimated over blocks of data.

  A(q) y(k) = B(q) (u(k - nk) + d) + C(q) e(k),   A = 1 + a1 q^-1 + ..., B = b0 + b1 q^-1 + ..., C = 1 + c1 q^-1 + ...
ARX: C = 1, linear least squares. ARMAX: extended least squares (pseudo-linear regression on the previous
iteration's residuals, C kept minimum-phase), the textbook estimator that SysIdentPy also uses for its NARMAX
noise terms; written here because the data comes in blocks (regressors never straddle two blocks).
``d`` is a constant input disturbance (input units): a centre-of-mass offset or steady wind adds a constant torque.
Orders and delay are chosen on validation blocks: candidates ranked by AIC on the training data, the best held-out
(validation) free-run fit among the AIC shortlist wins.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.ident.data import AxisData, Block
from px4mix.ident.validate import nrmse_fit

log = logging.getLogger(__name__)

ELS_ITERATIONS = 8
AIC_SHORTLIST = 10


@dataclass(frozen=True)
class Orders:
    na: int
    nb: int
    nk: int
    nc: int = 0

    @property
    def start(self) -> int:
        """First sample index with all regressors inside the block."""
        return max(self.na, self.nk + self.nb - 1, self.nc, 1)

    def to_dict(self) -> dict:
        return {"na": self.na, "nb": self.nb, "nk": self.nk, "nc": self.nc}


@dataclass
class LinearModel:
    kind: str  # "arx" or "armax"
    orders: Orders
    dt_s: float
    a: np.ndarray  # [1, a1, ..., a_na]
    b: np.ndarray  # [b0, ..., b_{nb-1}], b0 multiplies u(k - nk)
    c: np.ndarray  # [1, c1, ..., c_nc]
    offset: float = 0.0  # constant input disturbance d (input units)
    has_offset: bool = False
    sigma2: float = float("nan")  # training one-step residual variance
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    aic: float = float("nan")
    n_train: int = 0

    @property
    def b_full(self) -> np.ndarray:
        return np.concatenate([np.zeros(self.orders.nk), self.b])

    @property
    def n_params(self) -> int:
        return self.orders.na + self.orders.nb + self.orders.nc + int(self.has_offset)

    def one_step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions y_hat(k | k-1) for k >= start (aligned with y[start:])."""
        from scipy.signal import lfilter

        e = lfilter(self.a, self.c, y) - lfilter(self.b_full, self.c, u + self.offset)
        m = self.orders.start
        return (y - e)[m:]

    def simulate(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Free-run simulation from the measured first ``start`` samples (aligned with y[start:])."""
        from scipy.signal import lfilter, lfiltic

        m = self.orders.start
        bf = self.b_full
        uu = u + self.offset
        zi = lfiltic(bf, self.a, y[:m][::-1], uu[:m][::-1])
        with np.errstate(over="ignore", invalid="ignore"):
            ys, _ = lfilter(bf, self.a, uu[m:], zi=zi)
        return ys

    def residuals(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        return y[self.orders.start:] - self.one_step(u, y)

    def poles_z(self) -> np.ndarray:
        return np.roots(self.a) if self.orders.na else np.zeros(0)


def _regressors(blk: Block, o: Orders, offset: bool, e: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    u, y = blk.u, blk.y
    m = o.start
    n = y.size
    if n <= m + 2:
        return np.zeros((0, o.na + o.nb + o.nc + int(offset))), np.zeros(0)
    cols = [-y[m - i: n - i] for i in range(1, o.na + 1)]
    cols += [u[m - o.nk - j: n - o.nk - j] for j in range(o.nb)]
    if o.nc:
        cols += [e[m - i: n - i] for i in range(1, o.nc + 1)]
    if offset:
        cols.append(np.ones(n - m))
    return np.stack(cols, axis=1), y[m:]


def _unpack(kind: str, o: Orders, theta: np.ndarray, offset: bool, dt: float) -> LinearModel:
    a = np.concatenate([[1.0], theta[: o.na]])
    b = theta[o.na: o.na + o.nb]
    c = np.concatenate([[1.0], theta[o.na + o.nb: o.na + o.nb + o.nc]])
    d = 0.0
    if offset:
        c0 = float(theta[-1])
        sb = float(np.sum(b))
        d = c0 / sb if abs(sb) > 1e-12 else 0.0
    return LinearModel(kind, o, dt, a, b, c, d, offset, theta=theta)


def _lstsq(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Least squares through the normal equations with einsum Gram sums: numpy's lstsq/matmul go through threaded
    BLAS, which contends badly on a loaded machine (60 ms vs ~3 ms per ARX fit at load 12 on 2 cores)."""
    G = np.einsum("ij,ik->jk", X, X)
    h = np.einsum("ij,i->j", X, Y)
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = G / d[:, None] / d[None, :]  # equilibrated for conditioning
    try:
        return np.linalg.solve(Gs + 1e-12 * np.eye(G.shape[0]), h / d) / d
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(X, Y, rcond=None)[0]


def _stable_c(c: np.ndarray) -> np.ndarray:
    """Reflect roots of C outside the unit circle inside (same spectrum, invertible predictor)."""
    if c.size <= 1:
        return c
    r = np.roots(c)
    bad = np.abs(r) >= 0.99
    if not bad.any():
        return c
    r[bad] = 0.98 / np.conj(r[bad])
    return np.real(np.poly(r))


def fit_linear(blocks: list[Block], orders: Orders, dt_s: float, *, offset: bool = False) -> LinearModel:
    """ARX (orders.nc = 0) or ARMAX (nc > 0, extended least squares) on the given (training) blocks."""
    from scipy.signal import lfilter

    o_arx = Orders(orders.na, orders.nb, orders.nk, 0)
    parts = [_regressors(b, o_arx, offset) for b in blocks]
    X = np.concatenate([p[0] for p in parts])
    Y = np.concatenate([p[1] for p in parts])
    if X.shape[0] < 5 * X.shape[1] + 10:
        raise InsufficientDataError(f"{X.shape[0]} training samples for {X.shape[1]} parameters")
    theta = _lstsq(X, Y)
    kind = "arx"
    if orders.nc:
        kind = "armax"
        model = _unpack("arx", o_arx, theta, offset, dt_s)
        for _ in range(ELS_ITERATIONS):
            es = []
            for b in blocks:  # residuals of the current full predictor, the pseudo-regressors of the next step
                e = lfilter(model.a, model.c, b.y) - lfilter(model.b_full, model.c, b.u + model.offset)
                e[: orders.start] = 0.0
                es.append(e)
            parts = [_regressors(b, orders, offset, e) for b, e in zip(blocks, es)]
            X = np.concatenate([p[0] for p in parts])
            Y = np.concatenate([p[1] for p in parts])
            theta = _lstsq(X, Y)
            model = _unpack("armax", orders, theta, offset, dt_s)
            model.c = _stable_c(model.c)
            theta[orders.na + orders.nb: orders.na + orders.nb + orders.nc] = model.c[1:]
    model = _unpack(kind, orders, theta, offset, dt_s)
    model.c = _stable_c(model.c)
    res = np.concatenate([model.residuals(b.u, b.y) for b in blocks])
    n = res.size
    model.sigma2 = float(np.mean(res ** 2))
    model.n_train = n
    model.aic = float(n * math.log(max(model.sigma2, 1e-300)) + 2 * model.n_params)
    try:
        model.theta_cov = model.sigma2 * np.linalg.inv(np.einsum("ij,ik->jk", X, X))
    except np.linalg.LinAlgError:
        model.theta_cov = np.full((X.shape[1], X.shape[1]), np.nan)
    return model


def evaluate(model, blocks: list[Block]) -> dict:
    """One-step and free-run fit % over blocks (model needs one_step/simulate(u, y) aligned with y[start:])."""
    m = model.orders.start if hasattr(model, "orders") else model.start
    ys = [b.y[m:] for b in blocks if b.y.size > m + 2]
    good = [b for b in blocks if b.y.size > m + 2]
    one = nrmse_fit(ys, [model.one_step(b.u, b.y) for b in good])
    free = nrmse_fit(ys, [model.simulate(b.u, b.y) for b in good])
    return {"one_step": one, "free_run": free}


def candidate_delays(rate_hz: float, max_delay_s: float = 0.06) -> range:
    return range(0, max(min(int(math.ceil(max_delay_s * rate_hz)), 16), 1) + 1)


def _aic_table(train: list[Block], na_max: int, nb_max: int, delays, offset: bool) -> list[tuple[float, Orders]]:
    """AIC of every (na, nb, nk) on the same training samples, from one Gram matrix per delay."""
    m0 = max(na_max, max(delays) + nb_max - 1, 1)
    out = []
    for nk in delays:
        G, h, yy, n = 0.0, 0.0, 0.0, 0
        for b in train:
            u, y, N = b.u, b.y, b.y.size
            if N <= m0 + 2:
                continue
            cols = [-y[m0 - i: N - i] for i in range(1, na_max + 1)]
            cols += [u[m0 - nk - j: N - nk - j] for j in range(nb_max)]
            if offset:
                cols.append(np.ones(N - m0))
            X = np.stack(cols, axis=1)
            Y = y[m0:]
            G = G + np.einsum("ij,ik->jk", X, X)
            h = h + np.einsum("ij,i->j", X, Y)
            yy += float(np.einsum("i,i->", Y, Y))
            n += Y.size
        if n == 0:
            continue
        for na, nb in itertools.product(range(1, na_max + 1), range(1, nb_max + 1)):
            idx = list(range(na)) + [na_max + j for j in range(nb)] + ([na_max + nb_max] if offset else [])
            try:
                th = np.linalg.solve(G[np.ix_(idx, idx)], h[idx])
            except np.linalg.LinAlgError:
                continue
            sse = max(yy - float(th @ h[idx]), 1e-300)
            out.append((n * math.log(sse / n) + 2 * len(idx), Orders(na, nb, nk)))
    return sorted(out, key=lambda r: r[0])


def select_arx(data: AxisData, *, offset: bool = False, na_max: int = 3, nb_max: int = 3,
               max_delay_s: float = 0.06) -> tuple[LinearModel, list[dict]]:
    """Orders and delay of an ARX model: AIC shortlist on training data, best validation free-run fit."""
    dt = 1.0 / data.rate_hz
    train, val = data.role("train"), data.role("val")
    ranked = _aic_table(train, na_max, nb_max, list(candidate_delays(data.rate_hz, max_delay_s)), offset)
    if not ranked:
        raise InsufficientDataError(f"{data.axis}: no ARX candidate could be estimated")
    table = []
    best, best_score = None, -math.inf
    stable_only = data.loop.value == "attitude"  # the closed attitude loop is stable (yaw: marginally)
    for aic, o in ranked[:AIC_SHORTLIST] if not stable_only else ranked[:3 * AIC_SHORTLIST]:
        try:
            m = fit_linear(train, o, dt, offset=offset)
        except (InsufficientDataError, np.linalg.LinAlgError):
            continue
        if stable_only and np.any(np.abs(m.poles_z()) > 1.002):
            continue  # an unstable candidate fits noise, not the loop
        ev = evaluate(m, val)
        score = ev["free_run"] if math.isfinite(ev["free_run"]) else ev["one_step"] - 1000.0
        table.append({"orders": o.to_dict(), "aic": aic, "val_one_step": ev["one_step"],
                      "val_free_run": ev["free_run"]})
        if score > best_score:
            best, best_score = m, score
    if best is None and stable_only:
        log.warning("%s: every ARX candidate is unstable; keeping the best of them", data.axis)
        return select_arx(replace(data, loop=type(data.loop)("rate")), offset=offset, na_max=na_max, nb_max=nb_max,
                          max_delay_s=max_delay_s)
    if best is None:
        raise InsufficientDataError(f"{data.axis}: no ARX candidate could be estimated")
    return best, table


def select_armax(data: AxisData, arx: LinearModel, *, offset: bool = False,
                 nc_max: int = 2) -> tuple[LinearModel, list[dict]]:
    """ARMAX on the ARX's (na, nb, nk) with nc = 1..nc_max chosen by validation one-step fit."""
    dt = 1.0 / data.rate_hz
    best, best_score, table = None, -math.inf, []
    for nc in range(1, nc_max + 1):
        o = Orders(arx.orders.na, arx.orders.nb, arx.orders.nk, nc)
        m = fit_linear(data.role("train"), o, dt, offset=offset)
        ev = evaluate(m, data.role("val"))
        table.append({"orders": o.to_dict(), "aic": m.aic, "val_one_step": ev["one_step"],
                      "val_free_run": ev["free_run"]})
        if ev["one_step"] > best_score:
            best, best_score = m, ev["one_step"]
    return best, table
