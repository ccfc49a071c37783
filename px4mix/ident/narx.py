"""NARX models: polynomial with FROLS term selection (SysIdentPy) and the study's small neural net (net.py).

Both expose ``start``, ``one_step(u, y)`` and ``simulate(u, y)`` aligned with ``y[start:]`` like the linear models.
Polynomial: SysIdentPy's FROLS (error-reduction-ratio forward selection, AIC for the number of terms) on degree-2
terms of y(k-1..k-ny) and u(k-nk..k-nk-nu+1), the field's reference implementation of NARMAX structure
selection. SysIdentPy takes one contiguous record, so the training blocks are concatenated: the few rows whose lags
straddle a junction (max lag per junction) are wrong, a known, small contamination (< 1 % of rows here).
Net: one hidden layer of 5 tanh units on [y(k-1), y(k-2), y(k-3), u(k-nk)] (1 input lag, 3 output lags:
REFERENCE.md section 2), trained for free run (restarts, multi-step training, early stopping on the validation
free-run fit): px4mix/ident/net.py.
"""

from __future__ import annotations

import logging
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
