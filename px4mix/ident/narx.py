"""NARX models: polynomial with FROLS term selection (SysIdentPy) and a small neural net (torch), as in the study.

Both expose ``start``, ``one_step(u, y)`` and ``simulate(u, y)`` aligned with ``y[start:]`` like the linear models.
Polynomial: SysIdentPy's FROLS (error-reduction-ratio forward selection, AIC for the number of terms) on degree-2
terms of y(k-1..k-ny) and u(k-nk..k-nk-nu+1), the field's reference implementation of NARMAX structure
selection. SysIdentPy takes one contiguous record, so the training blocks are concatenated: the few rows whose lags
straddle a junction (max lag per junction) are wrong, a known, small contamination (< 1 % of rows here).
Net: one hidden layer of 5 tanh units on [y(k-1), y(k-2), y(k-3), u(k-nk)] (1 input lag, 3 output lags:
REFERENCE.md section 2), trained series-parallel (one-step) by full-batch L-BFGS on standardised data.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from px4mix.ident.data import Block

log = logging.getLogger(__name__)


class PolyNarx:
    kind = "narx_poly"

    def __init__(self, ny: int = 3, nu: int = 2, nk: int = 1, degree: int = 2, n_info_values: int = 12):
        self.ny, self.nu, self.nk, self.degree, self.n_info = ny, nu, nk, degree, n_info_values
        self.model = None
        self.start = max(ny, nk + nu)  # SysIdentPy's max lag with the one-sample input advance

    def _x(self, u: np.ndarray) -> np.ndarray:
        """SysIdentPy lags start at 1; x(k) = u(k + 1) so that lag j of x is u(k - j + 1) (allows nk = 0)."""
        return np.concatenate([u[1:], u[-1:]])[:, None]

    def fit(self, blocks: list[Block]) -> "PolyNarx":
        from sysidentpy.basis_function import Polynomial
        from sysidentpy.model_structure_selection import FROLS
        from sysidentpy.parameter_estimation import LeastSquares

        xlag = list(range(self.nk + 1, self.nk + 1 + self.nu))
        self.model = FROLS(order_selection=True, n_info_values=self.n_info, ylag=self.ny,
                           xlag=xlag if len(xlag) > 1 else xlag[0], info_criteria="aic", estimator=LeastSquares(),
                           basis_function=Polynomial(degree=self.degree), model_type="NARMAX")
        x = np.concatenate([self._x(b.u) for b in blocks])
        y = np.concatenate([b.y for b in blocks])[:, None]
        self.model.fit(X=x, y=y)
        self.start = int(self.model.max_lag)
        return self

    def one_step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.model.predict(X=self._x(u), y=y[:, None], steps_ahead=1).ravel()[self.start:]

    def simulate(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return self.model.predict(X=self._x(u), y=y[:, None]).ravel()[self.start:]

    def residuals(self, u, y):
        return y[self.start:] - self.one_step(u, y)

    def terms(self) -> list[dict]:
        """Selected terms in readable form with their parameters and error-reduction ratios."""
        from sysidentpy.utils.display_results import results

        rows = results(self.model.final_model, self.model.theta, self.model.err, self.model.n_terms,
                       err_precision=6, dtype="sci")
        out = []
        for r in rows:
            name = str(r[0]).replace("x1", "u+1")
            out.append({"term": name, "theta": float(r[1]), "err": float(r[2])})
        return out


@dataclass
class _Scaler:
    mu: np.ndarray
    sd: np.ndarray


class NetNarx:
    kind = "narx_net"

    def __init__(self, ny: int = 3, nk: int = 1, hidden: int = 5, seed: int = 0, max_iter: int = 150):
        self.ny, self.nk, self.hidden, self.seed, self.max_iter = ny, nk, hidden, seed, max_iter
        self.start = max(ny, nk)
        self.W1 = self.b1 = self.W2 = self.b2 = None

    def _features(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, n = self.start, y.size
        cols = [y[m - i: n - i] for i in range(1, self.ny + 1)] + [u[m - self.nk: n - self.nk]]
        return np.stack(cols, axis=1), y[m:]

    def fit(self, blocks: list[Block]) -> "NetNarx":
        import torch

        parts = [self._features(b.u, b.y) for b in blocks if b.y.size > self.start + 2]
        X = np.concatenate([p[0] for p in parts])
        Y = np.concatenate([p[1] for p in parts])
        self.sx = _Scaler(X.mean(axis=0), X.std(axis=0) + 1e-12)
        self.sy = _Scaler(Y.mean(), Y.std() + 1e-12)
        g = torch.Generator().manual_seed(self.seed)
        Xt = torch.tensor((X - self.sx.mu) / self.sx.sd, dtype=torch.float64)
        Yt = torch.tensor((Y - self.sy.mu) / self.sy.sd, dtype=torch.float64)
        net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], self.hidden), torch.nn.Tanh(),
                                  torch.nn.Linear(self.hidden, 1)).double()
        with torch.no_grad():
            for p in net.parameters():
                p.copy_(torch.randn(p.shape, generator=g, dtype=torch.float64) * 0.3)
        opt = torch.optim.LBFGS(net.parameters(), lr=1.0, max_iter=self.max_iter, tolerance_grad=1e-9,
                                tolerance_change=1e-12, history_size=20, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = torch.mean((net(Xt).squeeze(1) - Yt) ** 2)
            loss.backward()
            return loss

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # 26 parameters: threads only contend (25x slower with 2 on a loaded machine)
        try:
            opt.step(closure)
        finally:
            torch.set_num_threads(threads)
        self.W1 = net[0].weight.detach().numpy().copy()
        self.b1 = net[0].bias.detach().numpy().copy()
        self.W2 = net[2].weight.detach().numpy().reshape(-1).copy()
        self.b2 = float(net[2].bias.detach().numpy()[0])
        return self

    def _f(self, X: np.ndarray) -> np.ndarray:
        h = np.tanh(((X - self.sx.mu) / self.sx.sd) @ self.W1.T + self.b1)
        return (h @ self.W2 + self.b2) * self.sy.sd + self.sy.mu

    def one_step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._f(self._features(u, y)[0])

    def simulate(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        m, n = self.start, y.size
        ys = y.astype(float).copy()
        A = (self.W1 / self.sx.sd[None, :])
        c = self.b1 - A @ self.sx.mu
        ay, au = A[:, : self.ny], A[:, self.ny]
        w2, b2, sd, mu = self.W2 * self.sy.sd, self.b2 * self.sy.sd + self.sy.mu, self.sy.sd, self.sy.mu
        lim = 1e6 * (abs(mu) + sd)
        for k in range(m, n):
            h = np.tanh(ay @ ys[k - self.ny: k][::-1] + au * u[k - self.nk] + c)
            v = float(h @ w2 + b2)
            if not abs(v) < lim:
                ys[k:] = np.nan
                break
            ys[k] = v
        return ys[m:]

    def residuals(self, u, y):
        return y[self.start:] - self.one_step(u, y)
