"""float32 C of the same nn mixer (normalisation folded, state term shared by all motors): the cost baseline the
fixed-point kernel is compared against on a Cortex-M4F (benchmarks only; never exported)."""

from __future__ import annotations

import numpy as np

from px4mix.errors import ExportError
from px4mix.export.harness import FLOAT_KERNEL
from px4mix.models.artifact import MixerArtifact, mlp_layers


def _f(v) -> str:
    t = f"{float(v):.9g}"
    return (t if any(c in t for c in ".en") else t + ".0") + "f"


def _tab(name: str, a: np.ndarray) -> str:
    a = np.atleast_1d(a)
    dims = "".join(f"[{d}]" for d in a.shape)
    if a.ndim == 2:
        body = ",\n    ".join("{" + ", ".join(_f(v) for v in row) + "}" for row in a)
    else:
        body = ", ".join(_f(v) for v in a)
    return f"static const float {name}{dims} = {{\n    {body}\n}};\n"


def float_kernel_source(art: MixerArtifact, prefix: str) -> str:
    if art.kind != "nn" or art.n_layers != 2 or not art.features or art.motor_inputs:
        raise ExportError("the float32 comparison kernel covers the one-hidden-layer nn with shared features only")
    nm, w, out = art.meta["normalisation"], art.weights, art.meta["output"]
    mu_u, sd_u = np.asarray(nm["wrench_mean"]), np.asarray(nm["wrench_std"])
    mu_x, sd_x = np.asarray(nm["feature_mean"]), np.asarray(nm["feature_std"])
    (W1, b1), (W2, b2) = mlp_layers(art)
    A = w["A"] / sd_u
    tables = (_tab("faw", A) + _tab("fab", w["b"] - A @ mu_u) + _tab("fw1x", W1[:, 1:] / sd_x)
              + _tab("fb1", b1 - (W1[:, 1:] / sd_x) @ mu_x) + _tab("fw1o", W1[:, 0])
              + _tab("fw2", W2[0] * out.get("scale", 1.0))
              + f"static const float fb2 = {_f(b2[0] * out.get('scale', 1.0) + out.get('offset', 0.0))};\n")
    lo, hi = out.get("range", [0.0, 1.0])
    return (FLOAT_KERNEL.replace("@TABLES@", tables).replace("@P@", prefix).replace("@H1@", str(W1.shape[0]))
            .replace("@NX@", str(len(art.features))).replace("@NM@", str(art.n_motors))
            .replace("@LO@", _f(lo)).replace("@HI@", _f(hi)))
