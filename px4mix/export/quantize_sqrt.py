"""Fixed-point plan of the sqrt models: raw = k0 + sqrt(relu(k1 + A u_n + Wf phi(x_n))) (paper eq. 10, 12, 14).

The sqrt argument is one int32 row per motor over the integer inputs [u_q, x_q, p_q]: the linear feature terms
fold into it like the wrench (normalisation folded into the weights); the quadratic terms need the normalised
features themselves, so the kernel first computes n_j = x_n_j as int16 (an elementwise affine layer), then the
products n_i n_j (exact in int32, requantised to int16 with round half up). Then exact isqrt, and
cmd = (offset + scale k0) + scale * sqrt, clamped to the command range.
"""

from __future__ import annotations

import numpy as np

from px4mix.export.quantize import (MAX_FRAC_ACC, Activation, QDense, QuantPlan, check_out_frac, dense,
                                    frac_for_abs_max, quantize_row)
from px4mix.models.artifact import MixerArtifact, normalise_inputs


def build_sqrt_plan(art: MixerArtifact, inputs_u, inputs_x, u_cal, x_cal, A_raw, bias_extra, out_frac, out_lo, out_hi,
                    scale, offset, opts) -> QuantPlan:
    w, n = art.weights, art.n_motors
    fm = art.meta.get("feature_map", "none")
    nx = len(inputs_x)
    frac_u = np.array([s.frac for s in inputs_u])
    cols = [A_raw]
    fracs = [frac_u]
    bias = w["k1"] + bias_extra
    norm, pairs, prod_shift = None, np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    if fm != "none" and nx:
        nm = art.meta["normalisation"]
        mu_x, sd_x = np.asarray(nm["feature_mean"], float), np.asarray(nm["feature_std"], float)
        off_x = np.array([s.offset for s in inputs_x])
        frac_x = np.array([s.frac for s in inputs_x])
        Wf = w["Wf"]
        W_lin = Wf[:, :nx] / sd_x  # linear terms over raw (offset) features
        cols.append(W_lin)
        fracs.append(frac_x)
        bias = bias + W_lin @ (off_x - mu_x)
        if fm == "quadratic":
            _, x_n = normalise_inputs(art, u_cal, x_cal)
            fn = np.array([frac_for_abs_max(v * (1 + opts.margin)) for v in np.abs(x_n).max(axis=0)], dtype=np.int64)
            rows = [quantize_row(np.array([1.0 / sd_x[j]]), np.array([frac_x[j]]), np.array([1 << 15]),
                                 float((off_x[j] - mu_x[j]) / sd_x[j]), int(fn[j]), f"feature norm {j}")
                    for j in range(nx)]
            norm = QDense("norm", np.stack([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=np.int64),
                          np.array([r[2] for r in rows], dtype=np.int64), np.array([r[3] for r in rows], dtype=np.int64),
                          Activation.SAT16)
            fn = norm.frac_out
            iu, ju = np.triu_indices(nx)
            pairs = np.column_stack([iu, ju]).astype(np.int64)
            pmax = np.abs(x_n[:, iu] * x_n[:, ju]).max(axis=0) * (1 + opts.margin) ** 2
            fp = np.array([min(frac_for_abs_max(v), int(fn[i] + fn[j] - 1)) for v, i, j in zip(pmax, iu, ju)],
                          dtype=np.int64)
            prod_shift = fn[iu] + fn[ju] - fp
            cols.append(Wf[:, nx:])
            fracs.append(fp)
    W_all = np.concatenate(cols, axis=1)
    in_frac = np.concatenate(fracs).astype(np.int64)
    box = np.full(W_all.shape[1], 1 << 15, dtype=np.int64)
    alloc = dense("alloc", W_all, bias, in_frac, box, np.full(n, MAX_FRAC_ACC), Activation.NONE)
    # the sqrt argument is not requantised: drop the rounding half quantize_row folded into the bias
    alloc = QDense(alloc.name, alloc.W, np.array([round(float(bk) * 2.0**int(fa)) for bk, fa in
                                                  zip(bias, alloc.frac_acc)], dtype=np.int64),
                   alloc.frac_acc, alloc.frac_acc, Activation.NONE)
    pre = (alloc.frac_acc & 1).astype(np.int64)
    frac_r = (alloc.frac_acc + pre) // 2
    # cmd = offset + scale * k0 + scale * r, r = isqrt(v) in [0, 65535] with frac_r
    rows = [quantize_row(np.array([scale]), np.array([frac_r[i]]), np.array([65535]),
                         offset + scale * float(w["k0"][i]), out_frac, f"output row {i}") for i in range(n)]
    outl = QDense("out", np.stack([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=np.int64),
                  np.array([r[2] for r in rows], dtype=np.int64), np.array([r[3] for r in rows], dtype=np.int64),
                  Activation.CLAMP)
    check_out_frac(outl, out_frac)
    return QuantPlan(art.kind, n, inputs_u, inputs_x, alloc, (outl,), pre, out_frac, out_lo, out_hi,
                     art.weights_sha256(), fm if nx else "none", norm, pairs, prod_shift)
