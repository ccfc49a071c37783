"""Fixed-point plan for a mixer artifact: calibrated input ranges, power-of-two Q formats, int32 headroom proof.

Number format: a value v is stored as an integer q with v = q * 2**-frac (``frac`` fractional bits, may be < 0).
Inputs enter as int16 offset-and-scaled physical values, q_j = sat(round_half_up((v_j - offset_j) * 2**frac_j)),
saturated at the calibrated range [lo_j, hi_j]; a state feature of an artifact with an input range
(``meta["input_range"]``) saturates at that range instead, so the C holds the features where the float model
(``artifact.forward``, ONNX) holds them. Normalisation (mean, std) is folded into the first layer, so the
kernel never divides.

Every dense row is ``acc = bias + sum_j W[j] * in[j]`` with int16 weights and inputs in an int32 accumulator; the
row's accumulator exponent ``frac_acc`` is chosen per row: as large as the int16 weights allow, then lowered one
bit at a time until ``|bias| + sum_j |W[j]| * max|in[j]|`` over the layer's whole integer input box fits int32
(a bound on every partial sum, so it holds in any summation order, SMLAD included). The rounding half of the
requantising shift is folded into the bias, so the kernel requantises with a floor shift: out = acc >> shift.
"""

from __future__ import annotations

import enum
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from px4mix.errors import ConfigError, ExportError
from px4mix.models.artifact import (WRENCH_INPUTS, WRENCH_UNITS, MixerArtifact, feature_bounds, first_layer_per_motor,
                                    mlp_layers, normalise_inputs, range_bounds)

INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
INT32_MAX = (1 << 31) - 1
EXPORTABLE_KINDS = ("nn", "baseline", "baseline_subset", "baseline_features")  # the sqrt models use an exact isqrt
MIN_WEIGHT_BITS = 8  # below this many bits for a row's largest weight the exporter refuses (precision gone)
MAX_FRAC_ACC = 30  # keeps every shift < 31 and 2**frac representable


class Activation(str, enum.Enum):
    RELU = "relu"  # saturating ReLU to [0, 32767] (USAT #15)
    SAT16 = "sat16"  # signed saturation to int16 (SSAT #16)
    CLAMP = "clamp"  # clamp to the command range
    NONE = "none"  # accumulator kept (baseline sqrt argument)


@dataclass(frozen=True)
class QDense:
    """One integer dense layer: acc = b + W @ in (int32, per-row frac_acc); out = act(acc >> shift)."""

    name: str
    W: np.ndarray  # (rows, cols) int64 holding int16 values
    b: np.ndarray  # (rows,) int64 holding int32 values, rounding half included
    frac_acc: np.ndarray  # (rows,) int
    frac_out: np.ndarray  # (rows,) int
    act: Activation

    @property
    def shift(self) -> np.ndarray:
        return self.frac_acc - self.frac_out

    def to_json(self) -> dict:
        return {"name": self.name, "W": self.W.tolist(), "b": self.b.tolist(), "frac_acc": self.frac_acc.tolist(),
                "frac_out": self.frac_out.tolist(), "act": self.act.value}

    @staticmethod
    def from_json(d: dict) -> "QDense":
        return QDense(d["name"], np.asarray(d["W"], dtype=np.int64).reshape(len(d["b"]), -1),
                      np.asarray(d["b"], dtype=np.int64), np.asarray(d["frac_acc"], dtype=np.int64),
                      np.asarray(d["frac_out"], dtype=np.int64), Activation(d["act"]))


@dataclass(frozen=True)
class InputSpec:
    """How one physical input becomes an int16: q = sat(round_half_up((v - offset) * 2**frac), q_lo, q_hi)."""

    name: str
    units: str
    offset: float
    frac: int
    lo: float  # calibrated range incl. margin, or the artifact's input range (features), physical units
    hi: float

    @property
    def q_lo(self) -> int:
        return max(INT16_MIN, math.ceil((self.lo - self.offset) * 2.0**self.frac))

    @property
    def q_hi(self) -> int:
        return min(INT16_MAX, math.floor((self.hi - self.offset) * 2.0**self.frac))


@dataclass(frozen=True)
class QuantPlan:
    """Everything the C generator, the integer reference, CMixer and verify need (serialised as export.json)."""

    kind: str  # one of EXPORTABLE_KINDS: "nn", or a sqrt model
    n_motors: int
    inputs_u: tuple[InputSpec, ...]
    inputs_x: tuple[InputSpec, ...]
    alloc: QDense  # u -> o (nn: SAT16 to frac_o) or the sqrt argument (baseline: NONE)
    layers: tuple[QDense, ...]  # nn: first layer over [x..., o] (state cols first, motor col last), hidden, output
    sqrt_pre_shift: np.ndarray  # baseline: v = s << pre_shift (uint32) so frac_acc + pre_shift is even
    out_frac: int
    out_lo: float
    out_hi: float
    model_sha256: str
    # sqrt models with features (baseline_subset / baseline_features): alloc columns are [u, x, products]
    feature_map: str = "none"
    norm: QDense | None = None  # quadratic map: x_n codes, elementwise n_j = sat16((b_j + W_j x_q_j) >> shift_j)
    prod_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))  # (i, j), i <= j
    prod_shift: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # p = sat16((n_i n_j + half) >> s)
    # nn with per-motor inputs: motor i's first layer (its own state columns and bias; the motor column, frac_acc
    # and frac_out are the same for every motor, so layer 2 on stays shared); layers[0] is motor 0's. Empty: one
    # first layer shared by all motors (format 1 artifacts)
    layer1_motors: tuple[QDense, ...] = ()

    @property
    def per_motor_state(self) -> bool:
        return bool(self.layer1_motors)

    @property
    def n_state(self) -> int:
        """Number of first-layer state accumulators per control cycle (H1, or n_motors * H1 per motor)."""
        h1 = self.layers[0].W.shape[0] if self.kind == "nn" else 0
        return h1 * (self.n_motors if self.per_motor_state else 1)

    @property
    def out_q_lo(self) -> int:
        return math.ceil(self.out_lo * 2.0**self.out_frac)

    @property
    def out_q_hi(self) -> int:
        return math.floor(self.out_hi * 2.0**self.out_frac)

    @property
    def n_x(self) -> int:
        return len(self.inputs_x)

    def to_json(self) -> dict:
        spec = lambda s: {"name": s.name, "units": s.units, "offset": s.offset, "frac": s.frac, "lo": s.lo, "hi": s.hi}
        return {"kind": self.kind, "n_motors": self.n_motors, "inputs_u": [spec(s) for s in self.inputs_u],
                "inputs_x": [spec(s) for s in self.inputs_x], "alloc": self.alloc.to_json(),
                "layers": [l.to_json() for l in self.layers], "sqrt_pre_shift": self.sqrt_pre_shift.tolist(),
                "out_frac": self.out_frac, "out_lo": self.out_lo, "out_hi": self.out_hi,
                "model_sha256": self.model_sha256, "feature_map": self.feature_map,
                "norm": self.norm.to_json() if self.norm else None, "prod_pairs": self.prod_pairs.tolist(),
                "prod_shift": self.prod_shift.tolist(), "layer1_motors": [l.to_json() for l in self.layer1_motors]}

    @staticmethod
    def from_json(d: dict) -> "QuantPlan":
        spec = lambda s: InputSpec(s["name"], s["units"], float(s["offset"]), int(s["frac"]), float(s["lo"]),
                                   float(s["hi"]))
        return QuantPlan(d["kind"], int(d["n_motors"]), tuple(spec(s) for s in d["inputs_u"]),
                         tuple(spec(s) for s in d["inputs_x"]), QDense.from_json(d["alloc"]),
                         tuple(QDense.from_json(l) for l in d["layers"]),
                         np.asarray(d["sqrt_pre_shift"], dtype=np.int64), int(d["out_frac"]), float(d["out_lo"]),
                         float(d["out_hi"]), d["model_sha256"], d.get("feature_map", "none"),
                         QDense.from_json(d["norm"]) if d.get("norm") else None,
                         np.asarray(d.get("prod_pairs", []), dtype=np.int64).reshape(-1, 2),
                         np.asarray(d.get("prod_shift", []), dtype=np.int64),
                         tuple(QDense.from_json(l) for l in d.get("layer1_motors", [])))


# --- calibration -----------------------------------------------------------------------------------------------

def calibrated_range(values: np.ndarray, std: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-column [min - margin*span, max + margin*span] of calibration values; a constant column gets the
    normalisation std as span (artifact.range_bounds, the nn's held input range, is the same rule)."""
    return range_bounds(values.min(axis=0), values.max(axis=0), std, margin)


def frac_for_abs_max(abs_max: float, limit: int = INT16_MAX) -> int:
    """Largest frac with abs_max * 2**frac <= limit."""
    if not np.isfinite(abs_max) or abs_max <= 0:
        return 14
    return int(math.floor(math.log2(limit / abs_max)))


def input_specs(names, units, lo, hi) -> tuple[InputSpec, ...]:
    specs = []
    for n, un, a, b in zip(names, units, lo, hi):
        frac = frac_for_abs_max(0.5 * (b - a) * (1 + 2.0**-14))  # room for the offset rounding below
        # the range centre on the code grid: exact in float32 too, so a float32 quantiser (the PX4 module)
        # subtracts the same offset as float64 Python
        offset = round(0.5 * (a + b) * 2.0**frac) * 2.0**-frac
        specs.append(InputSpec(n, un, float(offset), frac, float(a), float(b)))
    return tuple(specs)


def quantize_input_values(specs: tuple[InputSpec, ...], v: np.ndarray) -> np.ndarray:
    """Physical values (N, k) -> int16 codes as ``<prefix>_quant.h`` does (round half up, saturate, NaN -> 0)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, len(specs))
    off = np.array([s.offset for s in specs])
    scale = np.array([2.0**s.frac for s in specs])
    q = np.floor((v - off) * scale + 0.5)
    q = np.clip(np.where(np.isnan(q), 0.0, q), [s.q_lo for s in specs], [s.q_hi for s in specs])  # NaN: centre
    return q.astype(np.int64)


def input_box(specs: tuple[InputSpec, ...]) -> np.ndarray:
    """Worst-case |q| per input over the kernel's integer domain: any int16 (the kernel accepts any int16)."""
    return np.full(len(specs), 1 << 15, dtype=np.int64)


# --- one row: exponent, quantisation, headroom proof -----------------------------------------------------------

def quantize_row(w: np.ndarray, in_frac: np.ndarray, box_abs: np.ndarray, bias: float, frac_out: int,
                 where: str, fa_cap: int = MAX_FRAC_ACC) -> tuple[np.ndarray, int, int, int]:
    """(W_q, b_q incl. rounding half, frac_acc, frac_out) for one row, with the int32 headroom proven.

    ``frac_out`` is lowered when the accumulator cannot hold at least one bit more than the output; ``frac_acc``
    is at most ``fa_cap`` (rows that must share an exponent: ``dense_per_motor``).
    """
    w = np.asarray(w, dtype=np.float64)
    nz = np.abs(w) > 0
    if nz.any():
        fa = int(np.min(in_frac[nz] + np.floor(np.log2(INT16_MAX / np.abs(w[nz])))))
    else:
        fa = MAX_FRAC_ACC
    fa = min(fa, MAX_FRAC_ACC, int(fa_cap))
    while True:
        wq = np.round(w * 2.0 ** (fa - in_frac)).astype(np.int64)
        fo = min(frac_out, fa - 1)
        half = 1 << (fa - fo - 1)
        bq_f = round(bias * 2.0**fa) + half
        if abs(bq_f) <= INT32_MAX:
            bound = abs(bq_f) + int(np.sum(np.abs(wq) * box_abs))
            if bound <= INT32_MAX:
                break
        fa -= 1
        if nz.any() and np.max(np.abs(w[nz]) * 2.0 ** (fa - in_frac[nz])) < 2 ** (MIN_WEIGHT_BITS - 1):
            raise ExportError(
                f"{where}: cannot prove int32 headroom without dropping the largest weight below "
                f"{MIN_WEIGHT_BITS} bits (weights or bias too large for the input ranges)")
        if fa < -60:
            raise ExportError(f"{where}: cannot prove int32 headroom (bias {bias:g} too large)")
    if np.any(np.abs(wq) > INT16_MAX):
        raise ExportError(f"{where}: weight does not fit int16")
    return wq, int(bq_f), fa, fo


def dense(name: str, W: np.ndarray, b: np.ndarray, in_frac: np.ndarray, box_abs: np.ndarray,
          frac_out: np.ndarray, act: Activation) -> QDense:
    rows = [quantize_row(W[k], in_frac, box_abs, float(b[k]), int(frac_out[k]), f"{name} row {k}")
            for k in range(W.shape[0])]
    return QDense(name, np.stack([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=np.int64),
                  np.array([r[2] for r in rows], dtype=np.int64), np.array([r[3] for r in rows], dtype=np.int64),
                  act)


def dense_per_motor(name: str, Ws: np.ndarray, bs: np.ndarray, in_frac: np.ndarray, box_abs: np.ndarray,
                    frac_out: np.ndarray, act: Activation) -> tuple[QDense, ...]:
    """One QDense per motor (Ws (n, rows, cols), bs (n, rows)) whose rows share frac_acc and frac_out across the
    motors: each row's exponent is the lowest any motor's headroom proof needs, so columns equal in float (the motor
    column) are equal as integers and the layers after stay shared."""
    n, rows = Ws.shape[:2]
    cap = np.full(rows, MAX_FRAC_ACC, dtype=np.int64)
    while True:
        res = [[quantize_row(Ws[i, k], in_frac, box_abs, float(bs[i, k]), int(frac_out[k]),
                             f"{name} motor {i} row {k}", fa_cap=int(cap[k])) for k in range(rows)] for i in range(n)]
        fa = np.array([[r[2] for r in ri] for ri in res], dtype=np.int64)
        if np.all(fa == fa.min(axis=0)):
            break
        cap = fa.min(axis=0)
    return tuple(QDense(name, np.stack([r[0] for r in ri]), np.array([r[1] for r in ri], dtype=np.int64),
                        np.array([r[2] for r in ri], dtype=np.int64), np.array([r[3] for r in ri], dtype=np.int64), act)
                 for ri in res)


# --- whole model -----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class QuantOptions:
    margin: float = 0.25  # calibrated range widened by this fraction of its span on each side
    hidden_margin: float = 0.25  # hidden activation headroom above the calibrated maximum (fraction)


def default_calibration(art: MixerArtifact, n: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """No data given: sample mean +- 3 std of the artifact's normalisation (a weaker calibration; warns)."""
    warnings.warn("no calibration data: ranges from the model's normalisation (mean +- 3 std); pass real data",
                  stacklevel=2)
    nm = art.meta["normalisation"]
    rng = np.random.default_rng(seed)
    u = np.asarray(nm["wrench_mean"]) + np.asarray(nm["wrench_std"]) * rng.uniform(-3, 3, (n, 4))
    nx = len(art.features)
    x = np.asarray(nm["feature_mean"]) + np.asarray(nm["feature_std"]) * rng.uniform(-3, 3, (n, nx))
    return u, x.reshape(n, nx)


def build_plan(art: MixerArtifact, u_cal: np.ndarray, x_cal: np.ndarray | None,
               opts: QuantOptions = QuantOptions()) -> QuantPlan:
    """Quantise ``art`` with ranges calibrated on (u_cal, x_cal)."""
    if art.kind not in EXPORTABLE_KINDS:
        raise ExportError(f"model kind '{art.kind}' is not exportable to fixed point")
    act = art.meta.get("activation", "relu")
    if art.kind == "nn" and act != "relu":
        raise ExportError(f"activation '{act}' is not supported (only relu)")
    u_cal = np.asarray(u_cal, dtype=np.float64)
    if u_cal.ndim != 2 or u_cal.shape[1] != 4 or len(u_cal) < 2:
        raise ConfigError(f"calibration wrench must have shape (N>=2, 4), got {u_cal.shape}")
    nx = len(art.features)
    x_cal = np.zeros((len(u_cal), 0)) if x_cal is None else np.asarray(x_cal, dtype=np.float64).reshape(len(u_cal), -1)
    if x_cal.shape[1] != nx:
        raise ConfigError(f"calibration features have {x_cal.shape[1]} columns, model needs {nx}")
    for label, a in (("wrench", u_cal), ("features", x_cal)):
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"calibration {label} contain NaN or Inf (row {int(np.argmax(~np.isfinite(a).all(1)))})")
    nm = art.meta["normalisation"]
    mu_u, sd_u = np.asarray(nm["wrench_mean"], float), np.asarray(nm["wrench_std"], float)
    rng = art.meta.get("input_range") or {}
    u_span = u_cal
    if "wrench_min" in rng:  # never saturate the wrench inside the training flights' range (the float model does not
        # hold it): the calibration range joined with the training range, + margin
        u_span = np.vstack([u_cal, np.asarray(rng["wrench_min"], float)[None], np.asarray(rng["wrench_max"], float)[None]])
    lo_u, hi_u = calibrated_range(u_span, sd_u, opts.margin)
    inputs_u = input_specs(WRENCH_INPUTS, WRENCH_UNITS, lo_u, hi_u)
    if nx:
        mu_x, sd_x = np.asarray(nm["feature_mean"], float), np.asarray(nm["feature_std"], float)
        held = feature_bounds(art)  # the artifact's training range: float and fixed point saturate alike
        x_span = x_cal
        if held is not None:  # free features: the calibration range joined with the training range, as the wrench
            x_span = np.vstack([x_cal, np.asarray(rng["feature_min"], float)[None], np.asarray(rng["feature_max"], float)[None]])
        lo_x, hi_x = calibrated_range(x_span, sd_x, opts.margin)
        if held is not None:  # a feature the model does not hold (input_range free) keeps the calibrated range
            lo_x, hi_x = np.where(np.isfinite(held[0]), held[0], lo_x), np.where(np.isfinite(held[1]), held[1], hi_x)
        units = art.meta.get("feature_units") or ["?"] * nx
        inputs_x = input_specs(art.features, units, lo_x, hi_x)
    else:
        mu_x = sd_x = np.zeros(0)
        inputs_x = ()
    frac_u = np.array([s.frac for s in inputs_u])
    off_u = np.array([s.offset for s in inputs_u])
    w = art.weights
    out = art.meta["output"]
    out_lo, out_hi = (float(v) for v in out.get("range", [0.0, 1.0]))
    scale, offset = float(out.get("scale", 1.0)), float(out.get("offset", 0.0))
    out_frac = frac_for_abs_max(max(abs(out_lo), abs(out_hi)))
    # allocation rows in terms of raw (offset) inputs: A u_n = (A / sd) (u - off) + (A / sd) (off - mu)
    A_raw = w["A"] / sd_u
    bias_extra = A_raw @ (off_u - mu_u)
    n = art.n_motors
    if art.kind != "nn":
        from px4mix.export.quantize_sqrt import build_sqrt_plan

        return build_sqrt_plan(art, inputs_u, inputs_x, u_cal, x_cal, A_raw, bias_extra, out_frac, out_lo, out_hi,
                               scale, offset, opts)
    # --- nn ---
    if nx and held is not None:
        wbox = (np.asarray(rng["wrench_min"], float), np.asarray(rng["wrench_max"], float)) if "wrench_min" in rng else None
        u_cal, x_cal = with_box_corners(u_cal, x_cal, held, wbox)
    u_n, x_n = normalise_inputs(art, u_cal, x_cal)
    o_cal = u_n @ w["A"].T + w["b"]
    frac_o = frac_for_abs_max(float(np.max(np.abs(o_cal))) * (1 + opts.margin))
    alloc = dense("alloc", A_raw, w["b"] + bias_extra, frac_u, input_box(inputs_u), np.full(n, frac_o),
                  Activation.SAT16)
    frac_o = int(alloc.frac_out.min())
    if np.any(alloc.frac_out != frac_o):
        alloc = dense("alloc", A_raw, w["b"] + bias_extra, frac_u, input_box(inputs_u), np.full(n, frac_o),
                      Activation.SAT16)
    layers_f = mlp_layers(art)
    # calibration activations, all motors stacked
    N = len(u_cal)
    z = np.concatenate([np.repeat(x_n, n, axis=0), o_cal.reshape(N * n, 1)], axis=1)  # state cols first
    qlayers: list[QDense] = []
    l1_motors: tuple[QDense, ...] = ()
    in_frac = np.concatenate([[s.frac for s in inputs_x], [frac_o]]).astype(np.int64)
    box = np.full(nx + 1, 1 << 15, dtype=np.int64)
    for li, (W, b) in enumerate(layers_f):
        last = li == len(layers_f) - 1
        if li == 0 and art.motor_inputs:
            # per-motor inputs folded into per-motor state columns and bias (artifact.first_layer_per_motor)
            W1o, Wx, bm = first_layer_per_motor(art)
            off_x = np.array([s.offset for s in inputs_x])
            Ws = np.concatenate([Wx / sd_x[None, None, :], np.broadcast_to(W1o[None, :, None], (n, len(W1o), 1))], axis=2)
            bs = bm + np.einsum("ihj,j->ih", Wx / sd_x[None, None, :], off_x - mu_x)
            zf = np.concatenate([z[:, :nx] * sd_x + mu_x - off_x, z[:, nx:]], axis=1).reshape(N, n, nx + 1)
            pre = np.einsum("bij,ihj->bih", zf, Ws) + bs[None]  # (N, n, H)
            h = np.maximum(pre, 0.0).reshape(N * n, -1)
            hmax = h.max(axis=0) * (1 + opts.hidden_margin)
            fr = np.array([frac_for_abs_max(v) if v > 0 else 14 for v in hmax], dtype=np.int64)
            l1_motors = dense_per_motor("layer1", Ws, bs, in_frac, box, fr, Activation.RELU)
            ql = l1_motors[0]
            assert all(np.array_equal(q.W[:, nx], ql.W[:, nx]) and np.array_equal(q.shift, ql.shift) for q in l1_motors)
            in_frac = ql.frac_out.copy()
            box = np.full(W.shape[0], INT16_MAX, dtype=np.int64)
            z = h
            qlayers.append(ql)
            continue
        if li == 0:
            W_raw = np.concatenate([W[:, 1:] / sd_x, W[:, :1]], axis=1) if nx else W[:, :1].copy()
            b_raw = b + (W[:, 1:] / sd_x) @ (np.array([s.offset for s in inputs_x]) - mu_x) if nx else b.copy()
            off_x = np.array([s.offset for s in inputs_x])
            z_f = np.concatenate([z[:, :nx] * sd_x + mu_x - off_x, z[:, nx:]], axis=1) if nx else z
            pre = z_f @ W_raw.T + b_raw
            pre_chk = z @ np.concatenate([W[:, 1:], W[:, :1]], axis=1).T + b
            assert np.allclose(pre, pre_chk, atol=1e-6 * (1 + np.abs(pre_chk).max()))
            W_use, b_use = W_raw, b_raw
        else:
            W_use, b_use = W, b
            pre = z @ W.T + b
        if last:
            W_use, b_use = W_use * scale, b_use * scale + offset
            ql = dense(f"layer{li + 1}", W_use, b_use, in_frac, box, np.full(W.shape[0], out_frac), Activation.CLAMP)
            check_out_frac(ql, out_frac)
        else:
            h = np.maximum(pre, 0.0)
            hmax = h.max(axis=0) * (1 + opts.hidden_margin)
            fr = np.array([frac_for_abs_max(v) if v > 0 else 14 for v in hmax], dtype=np.int64)
            ql = dense(f"layer{li + 1}", W_use, b_use, in_frac, box, fr, Activation.RELU)
            in_frac = ql.frac_out.copy()
            box = np.full(W.shape[0], INT16_MAX, dtype=np.int64)
            z = h
        qlayers.append(ql)
    return QuantPlan("nn", n, inputs_u, inputs_x, alloc, tuple(qlayers), np.zeros(0, dtype=np.int64), out_frac,
                     out_lo, out_hi, art.weights_sha256(), layer1_motors=l1_motors)


def with_box_corners(u_cal: np.ndarray, x_cal: np.ndarray, held: tuple[np.ndarray, np.ndarray],
                     wrench_box: tuple[np.ndarray, np.ndarray] | None = None, n: int = 2048,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Calibration rows plus ``n`` rows whose held features sit at random corners of the held box (free features
    from random calibration rows; the wrench from them too, or in half the rows at random corners of
    ``wrench_box``, the training wrench range): the C saturates any far-off state to that box, and a
    pre-activation linear in x takes its extremes at the box's corners, so the hidden activations' formats must
    cover them (else a flight outside the calibration data but inside the training range saturates a hidden unit)."""
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, len(u_cal), n)
    lo, hi = held
    corner = np.where(rng.random((n, len(lo))) < 0.5, lo, hi)
    x_c = np.where(np.isfinite(corner), corner, x_cal[rows])
    u_c = u_cal[rows].copy()
    if wrench_box is not None:
        half = np.arange(n) % 2 == 1
        u_c[half] = np.where(rng.random((int(half.sum()), 4)) < 0.5, wrench_box[0], wrench_box[1])
    return np.vstack([u_cal, u_c]), np.vstack([x_cal, x_c])


def check_out_frac(layer: QDense, out_frac: int) -> None:
    if np.any(layer.frac_out != out_frac):
        raise ExportError(f"{layer.name}: accumulator too small for the output format Q{out_frac} "
                          f"(output weights or offset too large to prove int32 headroom)")
