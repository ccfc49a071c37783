"""Integer reference (numpy int64): exactly the arithmetic of the generated C, the golden model for verification.

Every accumulator is checked against the int32 range the C uses; a violation means the headroom proof in
``quantize`` is wrong and raises AssertionError (a bug, never a user error).
"""

from __future__ import annotations

import numpy as np

from px4mix.export.quantize import INT16_MAX, INT16_MIN, INT32_MAX, Activation, QDense, QuantPlan, quantize_input_values


def _check32(acc: np.ndarray, where: str) -> np.ndarray:
    if acc.size and (acc.max() > INT32_MAX or acc.min() < -INT32_MAX - 1):
        raise AssertionError(f"int32 overflow in {where}: headroom proof violated")
    return acc


def activate(layer: QDense, acc: np.ndarray, plan: QuantPlan) -> np.ndarray:
    """Floor shift (the rounding half is in the bias), then the layer's saturation."""
    y = acc >> layer.shift  # numpy >> on int64 is an arithmetic (floor) shift, as the C's asr helper
    if layer.act is Activation.RELU:
        return np.clip(y, 0, INT16_MAX)
    if layer.act is Activation.SAT16:
        return np.clip(y, INT16_MIN, INT16_MAX)
    if layer.act is Activation.CLAMP:
        return np.clip(y, plan.out_q_lo, plan.out_q_hi)
    return acc


def isqrt_u32(v: np.ndarray) -> np.ndarray:
    """Exact floor(sqrt(v)) for 0 <= v < 2**32 (float64 guess, then integer correction)."""
    v = np.asarray(v, dtype=np.int64)
    r = np.floor(np.sqrt(v.astype(np.float64))).astype(np.int64)
    r = np.where(r * r > v, r - 1, r)
    r = np.where((r + 1) * (r + 1) <= v, r + 1, r)
    return r


def _as_codes(a: np.ndarray, cols: int, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.int64)
    a = a.reshape(len(a) if a.ndim else 1, cols) if cols == 0 else a.reshape(-1, cols)
    if a.size and (a.min() < INT16_MIN or a.max() > INT16_MAX):
        raise ValueError(f"{what} codes must be int16")
    return a


def motor_inputs(plan: QuantPlan, u_q: np.ndarray) -> np.ndarray:
    """nn: o_q (N, n_motors) int16 codes in Q(frac_o) from the wrench codes u_q (N, 4)."""
    u_q = _as_codes(u_q, 4, "wrench")
    acc = _check32(u_q @ plan.alloc.W.T + plan.alloc.b, "alloc")
    return activate(plan.alloc, acc, plan)


def state_term(plan: QuantPlan, x_q: np.ndarray, motor: int = 0) -> np.ndarray:
    """nn: first-layer accumulators without the motor term, (N, H1): computed once per control cycle (with
    per-motor inputs once per motor: ``motor`` picks whose; the C's s_acc holds them motor after motor)."""
    l1 = plan.layer1_motors[motor] if plan.per_motor_state else plan.layers[0]
    x_q = _as_codes(x_q, plan.n_x, "feature")
    return _check32(x_q @ l1.W[:, : plan.n_x].T + l1.b, "state term")


def motor_term(plan: QuantPlan, s_acc: np.ndarray, o_q: np.ndarray) -> np.ndarray:
    """nn: command codes (N,) for state accumulators (N, H1) and one motor input code per row (N,)."""
    l1 = plan.layers[0]
    o_q = np.asarray(o_q, dtype=np.int64).reshape(-1)
    acc = _check32(s_acc + o_q[:, None] * l1.W[:, plan.n_x][None, :], "layer1")
    h = activate(l1, acc, plan)
    for layer in plan.layers[1:]:
        acc = _check32(h @ layer.W.T + layer.b, layer.name)
        h = activate(layer, acc, plan)
    return h[:, 0]


def sqrt_inputs(plan: QuantPlan, u_q: np.ndarray, x_q: np.ndarray | None) -> np.ndarray:
    """sqrt models: the integer inputs of the sqrt-argument rows, [u_q, x_q, p_q] (per the feature map)."""
    parts = [u_q]
    if plan.feature_map != "none" and plan.n_x:
        x_q = _as_codes(x_q, plan.n_x, "feature")
        parts.append(x_q)
        if plan.norm is not None:
            nacc = _check32(x_q * plan.norm.W[:, 0][None, :] + plan.norm.b[None, :], "feature norm")
            n_q = activate(plan.norm, nacc, plan)
            i, j = plan.prod_pairs.T
            prod = _check32(n_q[:, i] * n_q[:, j] + (1 << (plan.prod_shift - 1))[None, :], "feature products")
            parts.append(np.clip(prod >> plan.prod_shift[None, :], INT16_MIN, INT16_MAX))
    return np.concatenate(parts, axis=1)


def int_forward(plan: QuantPlan, u_q: np.ndarray, x_q: np.ndarray | None = None) -> np.ndarray:
    """Command codes (N, n_motors) in Q(out_frac), bit-exact with the C kernel ``<prefix>_mix``."""
    u_q = _as_codes(u_q, 4, "wrench")
    N, n = len(u_q), plan.n_motors
    if plan.kind != "nn":
        z = sqrt_inputs(plan, u_q, x_q)
        s = _check32(z @ plan.alloc.W.T + plan.alloc.b, "sqrt argument")
        v = np.maximum(s, 0) << plan.sqrt_pre_shift
        r = isqrt_u32(v)
        out = plan.layers[0]
        acc = _check32(r * out.W[:, 0] + out.b, "output")
        return activate(out, acc, plan)
    x_q = np.zeros((N, 0), dtype=np.int64) if x_q is None else x_q
    s = state_term(plan, x_q)
    o = motor_inputs(plan, u_q)
    cmd = np.empty((N, n), dtype=np.int64)
    for i in range(n):
        cmd[:, i] = motor_term(plan, state_term(plan, x_q, i) if plan.per_motor_state else s, o[:, i])
    return cmd


def quantize_inputs(plan: QuantPlan, u: np.ndarray, x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Physical wrench (N, 4) and features (N, n_x) -> int16 codes, saturated at the calibrated ranges."""
    u_q = quantize_input_values(plan.inputs_u, u)
    if plan.n_x:
        x_q = quantize_input_values(plan.inputs_x, x)
    else:
        x_q = np.zeros((len(u_q), 0), dtype=np.int64)
    return u_q, x_q


def dequantize_outputs(plan: QuantPlan, cmd_q: np.ndarray) -> np.ndarray:
    return np.asarray(cmd_q, dtype=np.float64) * 2.0 ** -plan.out_frac


def fixed_point_forward(plan: QuantPlan, u: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
    """Physical in, physical out through the integer model (what the exported C computes)."""
    u_q, x_q = quantize_inputs(plan, u, x)
    return dequantize_outputs(plan, int_forward(plan, u_q, x_q))
