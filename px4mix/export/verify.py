"""`px4mix verify EXPORT_DIR`: host bit-exactness (strict + sanitizer builds), accuracy vs the float model, and
Cortex-M4/M7 runs under unicorn (``px4mix.export.target``). Returns a JSON-able report; ``ok`` is False when any
check fails."""

from __future__ import annotations

import logging
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from px4mix.errors import LogFormatError, VerificationError
from px4mix.export import build
from px4mix.export.exporter import ExportDir, load_export
from px4mix.export.intref import (dequantize_outputs, fixed_point_forward, int_forward, motor_term, quantize_inputs,
                                  state_term)
from px4mix.export.quantize import EXPORTABLE_KINDS, INT16_MAX, INT16_MIN, QuantPlan
from px4mix.models.artifact import feature_bounds, forward

log = logging.getLogger(__name__)
DEFAULT_VECTORS = 1_000_000
DEFAULT_BUDGET_FRACTION = 0.001  # 0.1 % of the command range
SANITIZER_VECTORS = 200_000
CHUNK = 100_000


@dataclass(frozen=True)
class VerifyOptions:
    n_vectors: int = DEFAULT_VECTORS
    seed: int = 0
    budget_fraction: float = DEFAULT_BUDGET_FRACTION
    rate_hz: float = 1000.0
    cpu_mhz: float = 168.0
    max_cpu_percent: float | None = None
    targets: tuple[str, ...] = ("cortex-m4", "cortex-m7")
    target_vectors: int = 300
    sanitizer_vectors: int = SANITIZER_VECTORS


# --- the export directory as it enters ------------------------------------------------------------------------

MAX_MOTORS = 64
MAX_INPUTS = 64
MAX_WEIGHTS = 1_000_000  # entries of one layer (the models px4mix exports have a few thousand)


def _check_layer(d, where: str, n_in: int | None = None) -> int:
    W, b = np.asarray(d.W), np.asarray(d.b)
    if W.ndim != 2 or W.size > MAX_WEIGHTS or W.shape[0] != b.size or W.shape[0] == 0:
        raise ValueError(f"{where}: weights of shape {W.shape} for {b.size} biases")
    if n_in is not None and W.shape[1] != n_in:
        raise ValueError(f"{where}: takes {W.shape[1]} inputs, the previous stage gives {n_in}")
    if W.size and (W.min() < INT16_MIN or W.max() > INT16_MAX):
        raise ValueError(f"{where}: weights outside int16")
    if b.size and (b.min() < -(2**31) or b.max() > 2**31 - 1):
        raise ValueError(f"{where}: biases outside int32")
    for name, v in (("frac_acc", d.frac_acc), ("frac_out", d.frac_out)):
        v = np.asarray(v)
        if v.shape != b.shape or (v.size and (v.min() < 0 or v.max() > 62)):
            raise ValueError(f"{where}: {name} must be one value in 0..62 per output")
    shift = np.asarray(d.frac_acc) - np.asarray(d.frac_out)
    if shift.size and (shift.min() < 0 or shift.max() > 62):
        raise ValueError(f"{where}: shifts must be in 0..62")
    return int(W.shape[0])


def check_plan(plan: QuantPlan) -> None:
    """Sizes and ranges of a loaded plan, so verification never allocates or shifts by what a damaged
    export.json says (a plan px4mix wrote always passes)."""
    if plan.kind not in EXPORTABLE_KINDS:
        raise ValueError(f"kind must be one of {', '.join(EXPORTABLE_KINDS)}, got {plan.kind!r:.40}")
    if not 1 <= plan.n_motors <= MAX_MOTORS:
        raise ValueError(f"n_motors {plan.n_motors} not in 1..{MAX_MOTORS}")
    if not (1 <= len(plan.inputs_u) <= MAX_INPUTS and len(plan.inputs_x) <= MAX_INPUTS):
        raise ValueError(f"{len(plan.inputs_u)} wrench and {len(plan.inputs_x)} state inputs (1..{MAX_INPUTS})")
    for s in plan.inputs_u + plan.inputs_x:
        if not (-64 <= s.frac <= 64 and all(np.isfinite([s.offset, s.lo, s.hi])) and s.lo <= s.hi
                and np.isfinite((s.lo - s.offset) * 2.0**s.frac) and np.isfinite((s.hi - s.offset) * 2.0**s.frac)):
            raise ValueError(f"input {s.name!r:.40}: needs frac in -64..64, finite lo <= hi and finite codes")
        if not INT16_MIN <= s.q_lo <= s.q_hi <= INT16_MAX:
            raise ValueError(f"input {s.name!r:.40}: its code range {s.q_lo}..{s.q_hi} is not within int16")
    if not (0 <= plan.out_frac <= 62 and np.isfinite(plan.out_lo) and np.isfinite(plan.out_hi)
            and plan.out_lo < plan.out_hi and np.isfinite(plan.out_lo * 2.0**plan.out_frac)
            and np.isfinite(plan.out_hi * 2.0**plan.out_frac)):
        raise ValueError("output: needs out_frac in 0..62 and finite out_lo < out_hi")
    if len(plan.inputs_u) != 4:  # the kernel's wrench is [F, Mx, My, Mz]
        raise ValueError(f"{len(plan.inputs_u)} wrench inputs, the kernel takes 4")
    if not plan.layers:
        raise ValueError("no layers")
    # the integer reference's shapes (px4mix.export.intref): sqrt models' alloc takes [u, x, feature products]
    features = plan.feature_map != "none" and plan.n_x > 0
    n_alloc_in = 4 if plan.kind == "nn" else 4 + plan.n_x * features + len(plan.prod_pairs) * (plan.norm is not None)
    if _check_layer(plan.alloc, "alloc", n_alloc_in) != plan.n_motors:
        raise ValueError(f"alloc: {plan.alloc.W.shape[0]} outputs for {plan.n_motors} motors")
    n_in = plan.n_x + 1 if plan.kind == "nn" else 1  # nn layer 1 takes the state columns and one motor column;
    for i, layer in enumerate(plan.layers):       # a sqrt model's output layer one sqrt per motor
        n_in = _check_layer(layer, f"layers[{i}]", n_in)
    if plan.kind != "nn" and (len(plan.layers) != 1 or n_in != plan.n_motors):
        raise ValueError(f"a {plan.kind} plan has one output layer of {plan.n_motors} rows")
    if plan.norm is not None:
        if not features or _check_layer(plan.norm, "norm", 1) != plan.n_x:
            raise ValueError(f"norm: one row per state input ({plan.n_x}), with a feature map")
    pairs, shift = np.asarray(plan.prod_pairs), np.asarray(plan.prod_shift)
    n_norm = plan.n_x if plan.norm is not None else 0
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n_norm or len(shift) != len(pairs)
                       or shift.min() < 1 or shift.max() > 62):
        raise ValueError("prod_pairs/prod_shift: pairs must index the normalised state inputs, one shift in 1..62 each")
    sps = np.asarray(plan.sqrt_pre_shift)
    if sps.size and (sps.min() < 0 or sps.max() > 31):
        raise ValueError("sqrt_pre_shift must be in 0..31")
    if plan.kind != "nn" and sps.size not in (1, plan.n_motors):
        raise ValueError(f"sqrt_pre_shift: one per motor ({plan.n_motors}), got {sps.size}")


def load_checked_export(export_dir: str | Path) -> ExportDir:
    """``load_export`` plus what verification reads from it: the plan's sizes and ranges, the held-out inputs
    and the model artifact. Damage is one LogFormatError naming the file."""
    import zipfile

    exp = load_export(export_dir)
    meta_path = exp.directory / "export.json"
    try:
        check_plan(exp.plan)
    except (ValueError, TypeError, OverflowError) as e:
        raise LogFormatError(f"{meta_path}: bad plan: {e}") from None
    try:
        u, x = exp.heldout()
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise LogFormatError(f"{exp.directory / 'heldout.npz'}: unreadable held-out inputs: {e}") from None
    if u.ndim != 2 or x.ndim != 2 or len(u) != len(x) or u.shape[1] != len(exp.plan.inputs_u) \
            or x.shape[1] != exp.plan.n_x:
        raise LogFormatError(f"{exp.directory / 'heldout.npz'}: held-out inputs of shapes {u.shape}, {x.shape} do "
                             f"not match the plan ({len(exp.plan.inputs_u)} wrench, {exp.plan.n_x} state inputs)")
    try:
        art = exp.artifact()
    except (zipfile.BadZipFile, KeyError) as e:
        raise LogFormatError(f"{exp.directory / 'model'}: unreadable model artifact: {e}") from None
    del art
    return exp


# --- test vectors ----------------------------------------------------------------------------------------------

def _codes_box(plan: QuantPlan) -> tuple[np.ndarray, np.ndarray]:
    specs = plan.inputs_u + plan.inputs_x
    return np.array([s.q_lo for s in specs]), np.array([s.q_hi for s in specs])


def corner_vectors(plan: QuantPlan, n_random: int = 2000, seed: int = 1) -> np.ndarray:
    """Zeros; all inputs at their calibrated limits and at the int16 limits; each input alone at each limit;
    random corners of both boxes. Rows of 4 + n_x codes."""
    lo, hi = _codes_box(plan)
    k = len(lo)
    rng = np.random.default_rng(seed)
    rows = [np.zeros(k), lo, hi, np.full(k, INT16_MIN), np.full(k, INT16_MAX)]
    for j in range(k):
        for v in (lo[j], hi[j], INT16_MIN, INT16_MAX):
            r = np.zeros(k)
            r[j] = v
            rows.append(r)
    rows += list(np.where(rng.random((n_random, k)) < 0.5, lo, hi))
    rows += list(np.where(rng.random((n_random, k)) < 0.5, INT16_MIN, INT16_MAX))
    return np.array(rows, dtype=np.int64)


def random_vectors(plan: QuantPlan, n: int, seed: int) -> np.ndarray:
    """Half uniform over the full int16 box (the kernel's domain), half uniform over the calibrated code box."""
    lo, hi = _codes_box(plan)
    rng = np.random.default_rng(seed)
    k = len(lo)
    a = rng.integers(INT16_MIN, INT16_MAX + 1, size=(n // 2, k))
    b = rng.integers(lo, hi + 1, size=(n - n // 2, k))
    return np.concatenate([a, b]).astype(np.int64)


def far_outside_inputs(plan: QuantPlan, u: np.ndarray, x: np.ndarray, n: int = 512, seed: int = 3,
                       wrench: bool = True, features: np.ndarray | None = None) -> tuple:
    """Physical inputs far outside the saturation range: held-out samples with each state feature (and, with
    ``wrench``, in a quarter of the rows each wrench input) pushed 1x, 10x or 1000x its range's span beyond a bound,
    at random sides; and rows with every feature (and wrench input) at +-1e6. Returns (u, x, x at the bound the
    saturation should give). ``features``: a mask of the features to push (default all)."""
    rng = np.random.default_rng(seed)
    m = len(u)
    if m == 0:
        return np.zeros((0, 4)), np.zeros((0, plan.n_x)), np.zeros((0, plan.n_x))
    rows = rng.integers(0, m, n)
    uo, xo = u[rows].copy(), x[rows].copy()

    def push(specs, v, frac_rows, mask):
        """Push entries of v (the rows' 70 %, in a frac_rows share of the rows; columns in mask) out; the last two
        rows to +-1e6."""
        lo, hi = np.array([s.lo for s in specs]), np.array([s.hi for s in specs])
        span = np.maximum(hi - lo, 1e-6)
        side = rng.random(v.shape) < 0.5
        far = span * rng.choice([1.0, 10.0, 1000.0], size=v.shape)
        pushed = np.where(side, lo - far, hi + far)
        sel = (rng.random(v.shape) < 0.7) & (rng.random(len(v)) < frac_rows)[:, None] & mask[None, :]
        v[sel] = pushed[sel]
        v[-2:, mask] = 1e6 * np.array([[1.0], [-1.0]])

    uo = np.concatenate([uo, u[rows[:2]]])
    xo = np.concatenate([xo, x[rows[:2]]])
    if plan.n_x:
        push(plan.inputs_x, xo, 1.0, np.ones(plan.n_x, bool) if features is None else np.asarray(features, bool))
    if wrench:
        push(plan.inputs_u, uo, 0.25, np.ones(4, bool))
    xb = np.clip(xo, [s.lo for s in plan.inputs_x], [s.hi for s in plan.inputs_x]) if plan.n_x else xo
    return uo, xo, xb


def _split(plan: QuantPlan, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return v[:, :4], v[:, 4:]


# --- host ------------------------------------------------------------------------------------------------------

def check_batch(lib: build.KernelLib, plan: QuantPlan, v: np.ndarray) -> int:
    """Number of mismatching vectors between the C build and the integer reference."""
    bad = 0
    for i in range(0, len(v), CHUNK):
        u_q, x_q = _split(plan, v[i:i + CHUNK])
        got = lib.mix(u_q, x_q).astype(np.int64)
        bad += int(np.any(got != int_forward(plan, u_q, x_q), axis=1).sum())
    return bad


def motor_sweep_states(plan: QuantPlan, seed: int) -> np.ndarray:
    lo, hi = _codes_box(plan)
    rng = np.random.default_rng(seed)
    rows = [np.zeros(len(lo)), lo, hi] + list(rng.integers(lo, hi + 1, size=(3, len(lo))))
    return np.array(rows, dtype=np.int64)


def exhaustive_motor_sweep(lib: build.KernelLib, plan: QuantPlan, seed: int) -> tuple[int, int]:
    """Every int16 motor-input code for a few states: (n evaluated, n mismatching).
    nn: the per-motor net input o_q; baseline: the thrust code F_z with the moments fixed."""
    codes = np.arange(INT16_MIN, INT16_MAX + 1, dtype=np.int64)
    n = bad = 0
    for st in motor_sweep_states(plan, seed):
        if plan.kind == "nn":
            x_q = st[4:]
            for m in range(plan.n_motors if plan.per_motor_state else 1):  # per-motor inputs: every motor's net
                got = lib.motor_sweep(x_q, codes, m).astype(np.int64)
                s = state_term(plan, np.repeat(x_q[None, :], len(codes), axis=0), m)
                ref = motor_term(plan, s, codes)
                bad += int((got != ref).sum())
                n += len(codes)
            continue
        else:
            v = np.repeat(st[None, :], len(codes), axis=0)
            v[:, 0] = codes
            u_q, x_q = _split(plan, v)
            got = lib.mix(u_q, x_q).astype(np.int64)
            bad += int(np.any(got != int_forward(plan, u_q, x_q), axis=1).sum())
        n += len(codes)
    return n, bad


def verify_host(exp: ExportDir, opts: VerifyOptions) -> dict:
    plan = exp.plan
    work = Path(tempfile.mkdtemp(prefix="px4mix-verify-"))
    res: dict = {"compiler": build.CC, "strict_flags": " ".join(build.STRICT_FLAGS)}
    try:
        build.strict_compile(exp, work)
        build.strict_compile(exp, work, [f"-D{exp.prefix.upper()}_EMULATE_DSP"])
        res["strict_compile"] = True
        corners = corner_vectors(plan)
        mism = {}
        for label, emulate in (("portable", False), ("dsp_emulated", True)):
            lib = build.KernelLib(build.shared_library(exp, emulate_dsp=emulate), exp)
            bad_rand = 0
            for ci, start in enumerate(range(0, opts.n_vectors, CHUNK)):  # chunks: memory stays ~100 MB
                bad_rand += check_batch(lib, plan, random_vectors(plan, min(CHUNK, opts.n_vectors - start),
                                                                  opts.seed + 1000 * ci))
            bad_corner = check_batch(lib, plan, corners)
            n_sweep, bad_sweep = exhaustive_motor_sweep(lib, plan, opts.seed)
            mism[label] = {"random": bad_rand, "corners": bad_corner, "motor_sweep": bad_sweep}
            if lib.has_quantizer:  # far outside the range: the C float helper + kernel against the Python reference
                uo, xo, _ = far_outside_inputs(plan, *exp.heldout())
                uq_c, xq_c = lib.quantize(uo, xo)
                uq_p, xq_p = quantize_inputs(plan, uo.astype(np.float32), xo.astype(np.float32))
                specs = plan.inputs_u + plan.inputs_x
                v = np.concatenate([uo, xo], axis=1)
                out = (v < [s_.lo for s_ in specs]) | (v > [s_.hi for s_ in specs])  # saturated: codes must agree
                # exactly (inside, float32 C and float64 Python may round a half-way value apart)
                diff = np.concatenate([uq_c, xq_c], axis=1).astype(np.int64) != np.concatenate([uq_p, xq_p], axis=1)
                bad_q = int(np.any(diff & out, axis=1).sum())
                bad_far = int(np.any(lib.mix(uq_c, xq_c).astype(np.int64) != int_forward(plan, uq_c, xq_c), axis=1).sum())
                mism[label].update({"far_outside_quantize": bad_q, "far_outside": bad_far})
                res["n_far_outside"] = int(len(uo))
        res["mismatches"] = mism
        res["n_vectors"] = int(opts.n_vectors)
        res["n_corner_vectors"] = int(len(corners))
        res["n_motor_sweep"] = int(n_sweep)
        exe = build.sanitizer_binary(exp, work)
        san_v = np.concatenate([corners, random_vectors(plan, min(opts.sanitizer_vectors, opts.n_vectors), opts.seed)])
        got, err = build.run_sanitized(exe, san_v[:, :4], san_v[:, 4:], plan.n_motors)
        san_bad = -1 if err else int(np.any(got.astype(np.int64) != int_forward(plan, *_split(plan, san_v)),
                                            axis=1).sum())
        res["sanitizers_clean"] = not err
        res["sanitizer_error"] = err or None
        res["n_sanitized"] = int(len(san_v))
        res["bit_exact"] = all(v == 0 for m in mism.values() for v in m.values()) and san_bad == 0
    except VerificationError as e:
        res.update({"bit_exact": False, "sanitizers_clean": False, "error": str(e), "n_vectors": 0})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return res


def verify_accuracy(exp: ExportDir, budget_fraction: float = DEFAULT_BUDGET_FRACTION) -> dict:
    """Fixed point (integer reference == C) vs the float model on held-out inputs, in command units."""
    plan = exp.plan
    art = exp.artifact()
    u, x = exp.heldout()
    ref = forward(art, u, x if plan.n_x else None, clip=True)
    got = dequantize_outputs(plan, int_forward(plan, *quantize_inputs(plan, u, x)))
    err = got - ref
    span = plan.out_hi - plan.out_lo
    max_err = float(np.abs(err).max(initial=0.0))
    # far outside the range: the C's saturation must answer as at the bound, and as the float model (which holds
    # the features at the artifact's input range: the same place when the artifact has one)
    # (features only: the float model does not hold the wrench, the C saturates it at its calibration range)
    uo, xo, xb = far_outside_inputs(plan, u, x, wrench=False)
    q_far = int_forward(plan, *quantize_inputs(plan, uo, xo))
    q_bound = int_forward(plan, *quantize_inputs(plan, uo, xb))
    bounds = feature_bounds(art) if plan.n_x else None
    held = bounds is not None and bool(np.isfinite(bounds[0]).any())
    if held:  # against the float model: only the features it holds pushed out (a free one it extrapolates)
        uf, xf, _ = far_outside_inputs(plan, u, x, wrench=False, features=np.isfinite(bounds[0]))
        far_err = np.abs(fixed_point_forward(plan, uf, xf) - forward(art, uf, xf, clip=True))
    else:
        far_err = np.abs(dequantize_outputs(plan, q_far) - forward(art, uo, xo if plan.n_x else None, clip=True))
    far = {"n": int(len(uo)), "same_as_at_bound": bool(np.array_equal(q_far, q_bound)),
           "float_held": held, "max_err_vs_float": float(far_err.max(initial=0.0))}
    ok_far = far["same_as_at_bound"] and (not held or far["max_err_vs_float"] <= budget_fraction * span)
    far["ok"] = ok_far
    return {"n_samples": int(len(u)), "max_err": max_err, "rms_err": float(np.sqrt(np.mean(err**2))) if len(u) else 0.0,
            "max_err_percent_of_range": 100 * max_err / span, "budget": budget_fraction * span,
            "far_outside": far,
            "units": (exp.meta.get("output") if isinstance(exp.meta.get("output"), dict) else {}).get("units", "command"),
            "ok": bool(len(u)) and max_err <= budget_fraction * span and ok_far}


def verify(export_dir: str | Path, opts: VerifyOptions = VerifyOptions(), progress=None) -> dict:
    exp = load_checked_export(export_dir)
    step = progress or (lambda msg: None)
    step("host build and bit-exactness")
    host = verify_host(exp, opts)
    step("accuracy vs float model")
    acc = verify_accuracy(exp, opts.budget_fraction)
    report = {"export_dir": str(export_dir), "prefix": exp.prefix, "kind": exp.plan.kind, "host": host,
              "accuracy": acc, "targets": {}}
    from px4mix.export import target

    for name in opts.targets:
        step(f"{name} build under unicorn")
        report["targets"][name] = target.verify_target(exp, name, opts)
    checks = [host.get("bit_exact", False), host.get("sanitizers_clean", False), acc["ok"]]
    for t in report["targets"].values():
        if t.get("available", False):
            checks.append(t.get("bit_exact", False))
            if opts.max_cpu_percent is not None:
                t["within_cpu_budget"] = t.get("cpu_percent", float("inf")) <= opts.max_cpu_percent
                checks.append(t["within_cpu_budget"])
    report["ok"] = all(checks)
    return report
