"""Mixer model artifact: the contract between fitting, export, the simulator's mixer slot and MAVLink serving.

A directory with ``model.json`` (metadata) and ``weights.npz`` (arrays, loaded with ``allow_pickle=False``).
No pickle anywhere. ``forward`` is the float64 numpy reference of every model kind; torch training code and
the fixed-point exporter must agree with it.

Inputs (per sample):
  u: desired wrench [F_z, M_x, M_y, M_z]: F_z the collective thrust along -z of FRD (up), N; M body FRD moments, N m.
  x: feature vector, names in ``meta["features"]`` (units in ``meta["feature_units"]``); empty for the baseline.
Math, with u_n = (u - wrench_mean) / wrench_std and x_n = (x - feature_mean) / feature_std:
  baseline             raw = k0 + sqrt(relu(k1 + A u_n))                        (paper eq. 10)
  baseline_subset      raw = k0 + sqrt(relu(k1 + A u_n + Wf phi(x_n)))          (eq. 12, phi quadratic)
  baseline_features    raw = k0 + sqrt(relu(k1 + A u_n + Wf phi(x_n)))          (eq. 14, phi per feature_map)
  nn                   o = A u_n + b; raw_i = f([o_i, x_n, d_i]) for each motor i (eq. 15-16), f an MLP shared
                       by all motors: h = relu(W1 z + b1) ... raw = W_L h + b_L
  per-motor inputs     (format_version 2, nn only; ``meta["motor_inputs"]`` names them, px4mix.features.MOTOR_INPUTS)
                       d_i = (Cm[i] x - motor_input_mean) / motor_input_std with x the physical features and Cm
                       (n, n_motor_inputs, n_features) fixed by the rotor geometry (not trained); W1's columns are
                       [o, x, d]. Without them d is empty and the artifact is format_version 1 as before.
  output               w = output_offset + output_scale * raw, motor command in ``meta["output"]["range"]``.
Input range (nn, optional ``meta["input_range"]``; absent in artifacts before session 6, which behave as before):
  each state feature's min / max over the training rows and the margin; every inference path (``forward``, the
  ONNX graph, the fixed-point C's input saturation) holds x to [min - margin * span, max + margin * span] before
  the network (``feature_bounds``), so outside the training flights the network answers as at the bound instead
  of extrapolating its ReLU pieces. The per-motor inputs d_i = Cm[i] x are computed from the held x (the clip
  acts on the shared inputs, before the linear map: the C folds the map into its first layer, so there is no d_i
  to saturate). Features listed in ``input_range["free"]`` (battery voltage, ``NOT_HELD_FEATURES``) are recorded,
  not held. The wrench is not held (it is the demand; the C saturates it at its calibration range + 25 %).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import numbers
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.io import atomic_output_dir

FORMAT = "px4mix-mixer"
FORMAT_VERSION = 2  # 2: per-motor inputs (nn); an artifact without them is still written as 1
KINDS = ("baseline", "baseline_subset", "baseline_features", "nn")
FEATURE_MAPS = ("none", "linear", "quadratic")
WRENCH_INPUTS = ("F_z", "M_x", "M_y", "M_z")
WRENCH_UNITS = ("N", "N m", "N m", "N m")
# margin of the nn's input range, a fraction of each feature's training span on each side (ReLU extrapolation
# over 5 % of the span is mild; the full span's 25 % the C used for its calibration let the worn-motor flight's
# rates through: BENCHMARKS.md "## fitting (session 6)")
INPUT_RANGE_MARGIN = 0.05
# features the fit does not hold (``input_range["free"]``): battery voltage is the supply, not a flight state; its
# effect on thrust per command is monotone and near-linear, and a new flight that runs the pack lower than any
# training flight is the case the input exists for. Held, RotorPy battery-sag folds lost 0.016 -> 0.043 of the
# baseline's MSE on the flight with the lowest voltage (BENCHMARKS.md "## fitting (session 6)")
NOT_HELD_FEATURES = ("battery_v",)


@dataclass
class MixerArtifact:
    meta: dict
    weights: dict[str, np.ndarray]

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    @property
    def n_motors(self) -> int:
        return int(self.meta["n_motors"])

    @property
    def features(self) -> list[str]:
        return list(self.meta.get("features", []))

    @property
    def motor_inputs(self) -> list[str]:
        return list(self.meta.get("motor_inputs", []))

    @property
    def n_layers(self) -> int:
        return sum(1 for k in self.weights if k.startswith("W") and k[1:].isdigit())

    def weights_sha256(self) -> str:
        h = hashlib.sha256()
        for k in sorted(self.weights):
            a = np.ascontiguousarray(self.weights[k], dtype=np.float64)
            h.update(k.encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        return h.hexdigest()


def quadratic_features(x_n: np.ndarray) -> np.ndarray:
    """phi(x) = [x_1..x_d, x_i x_j for i <= j] (paper eq. 12: all second-order products and squares)."""
    d = x_n.shape[-1]
    iu, ju = np.triu_indices(d)
    return np.concatenate([x_n, x_n[..., iu] * x_n[..., ju]], axis=-1)


def quadratic_term(x_n: np.ndarray, Wf: np.ndarray) -> np.ndarray:
    """quadratic_features(x_n) @ Wf.T without forming phi: x W_lin^T + x^T U_k x, U_k upper-triangular (n, d, d)
    holding motor k's weights of x_i x_j (i <= j). Same sum, no (N, d^2/2) temporary."""
    d = x_n.shape[-1]
    n = Wf.shape[0]
    iu, ju = np.triu_indices(d)
    U = np.zeros((n, d, d))
    U[:, iu, ju] = Wf[:, d:]
    M = (x_n @ U.transpose(1, 0, 2).reshape(d, n * d)).reshape(-1, n, d)  # (N, n, d): x^T U_k
    return x_n @ Wf[:, :d].T + np.einsum("bkd,bd->bk", M, x_n)


def feature_map(x_n: np.ndarray, kind: str) -> np.ndarray:
    if kind == "none":
        return x_n[..., :0]
    if kind == "linear":
        return x_n
    if kind == "quadratic":
        return quadratic_features(x_n)
    raise ConfigError(f"unknown feature_map '{kind}' (one of {FEATURE_MAPS})")


def n_phi(n_features: int, kind: str) -> int:
    return {"none": 0, "linear": n_features, "quadratic": n_features + n_features * (n_features + 1) // 2}[kind]


def training_input_range(x_min: np.ndarray, x_max: np.ndarray, std: np.ndarray, margin: float = INPUT_RANGE_MARGIN,
                         wrench_min=None, wrench_max=None, free: tuple[str, ...] = ()) -> dict:
    """``meta["input_range"]`` from the training rows' per-feature min / max (physical units); ``free``: names of
    features recorded but not held."""
    d = {"feature_min": np.asarray(x_min, float).tolist(), "feature_max": np.asarray(x_max, float).tolist(),
         "feature_std": np.asarray(std, float).tolist(), "margin": float(margin), "source": "training rows",
         "free": list(free)}
    if wrench_min is not None:
        d["wrench_min"], d["wrench_max"] = np.asarray(wrench_min, float).tolist(), np.asarray(wrench_max, float).tolist()
    return d


def range_bounds(vmin, vmax, std, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """[min - margin * span, max + margin * span] per column; a constant column gets its std as span (the export's
    calibration too, px4mix.export.quantize.calibrated_range)."""
    vmin, vmax = np.asarray(vmin, float), np.asarray(vmax, float)
    span = np.where(vmax - vmin > 1e-9 * np.maximum(1.0, np.abs(vmax)), vmax - vmin, np.asarray(std, float))
    return vmin - margin * span, vmax + margin * span


def held_bounds(input_range: dict, features) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per feature of a stored ``input_range`` in physical units: -inf / inf for a feature not held
    (``input_range["free"]``)."""
    r = input_range
    lo, hi = range_bounds(r["feature_min"], r["feature_max"], r["feature_std"], float(r["margin"]))
    free = np.isin(list(features), r.get("free", []))
    return np.where(free, -np.inf, lo), np.where(free, np.inf, hi)


def feature_bounds(art: MixerArtifact) -> tuple[np.ndarray, np.ndarray] | None:
    """The state features' held range (held_bounds) of an artifact, or None (no range stored: inputs not held)."""
    r = art.meta.get("input_range")
    if not r or not art.features:
        return None
    return held_bounds(r, art.features)


def hold_features(art: MixerArtifact, x: np.ndarray) -> np.ndarray:
    """x (N, n_features) held to the artifact's input range (unchanged without one); NaN stays NaN."""
    b = feature_bounds(art)
    return x if b is None else np.clip(x, b[0], b[1])


def normalise_inputs(art: MixerArtifact, u: np.ndarray, x: np.ndarray | None,
                     hold: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (u_n, x_n); with ``hold`` the features are first held to the artifact's input range."""
    nm = art.meta["normalisation"]
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    u_n = (u - np.asarray(nm["wrench_mean"])) / np.asarray(nm["wrench_std"])
    nx = len(art.features)
    if nx:
        if x is None:
            raise ConfigError(f"model needs {nx} features ({', '.join(art.features)}), none given")
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if hold:
            x = hold_features(art, x)
        x_n = (x - np.asarray(nm["feature_mean"])) / np.asarray(nm["feature_std"])
    else:
        x_n = np.zeros((u.shape[0], 0))
    return u_n, x_n


def motor_inputs_n(art: MixerArtifact, x_n: np.ndarray) -> np.ndarray:
    """Normalised per-motor inputs (N, n_motors, n_motor_inputs) from normalised features x_n (N, n_features)."""
    names = art.motor_inputs
    if not names:
        return np.zeros((x_n.shape[0], art.n_motors, 0))
    nm = art.meta["normalisation"]
    x = x_n * np.asarray(nm["feature_std"]) + np.asarray(nm["feature_mean"])
    d = np.einsum("bj,imj->bim", x, art.weights["Cm"])
    return (d - np.asarray(nm["motor_input_mean"])) / np.asarray(nm["motor_input_std"])


def first_layer_per_motor(art: MixerArtifact) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nn's first layer with the per-motor inputs folded in: (W1o (H,), Wx (n, H, n_features), b (n, H)), so
    pre-activation_i = W1o o_i + Wx[i] x_n + b[i]. Without per-motor inputs every motor gets the same Wx and b.
    This is what the exporters (C, ONNX) compute; ``forward`` computes d_i explicitly (tests check they agree)."""
    W1, b1 = art.weights["W1"], art.weights["b1"]
    n, nx, npm = art.n_motors, len(art.features), len(art.motor_inputs)
    Wx = np.repeat(W1[None, :, 1:1 + nx], n, axis=0)
    b = np.repeat(b1[None, :], n, axis=0)
    if npm:
        nm = art.meta["normalisation"]
        sd_x, mu_x = np.asarray(nm["feature_std"]), np.asarray(nm["feature_mean"])
        mu_d, sd_d = np.asarray(nm["motor_input_mean"]), np.asarray(nm["motor_input_std"])
        Cm, Wd = art.weights["Cm"], W1[:, 1 + nx:]
        E = Cm * sd_x[None, None, :] / sd_d[None, :, None]  # (n, npm, nx): d_n = E x_n + f
        f = (Cm @ mu_x - mu_d[None, :]) / sd_d[None, :]  # (n, npm)
        Wx = Wx + np.einsum("hm,imj->ihj", Wd, E)
        b = b + f @ Wd.T
    return W1[:, 0].copy(), Wx, b


def required_format_version(meta: dict) -> int:
    return 2 if meta.get("motor_inputs") else 1


def mlp_layers(art: MixerArtifact) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(art.weights[f"W{i}"], art.weights[f"b{i}"]) for i in range(1, art.n_layers + 1)]


def forward(art: MixerArtifact, u: np.ndarray, x: np.ndarray | None = None, *, clip: bool = False,
            hold: bool = True) -> np.ndarray:
    """Float64 reference: motor commands (N, n_motors) for wrenches u (N, 4) and features x (N, n_features).
    ``clip``: commands clamped to the output range. ``hold`` (default): features held to the artifact's input
    range when it has one (``feature_bounds``); False only to measure what the hold changes."""
    u_n, x_n = normalise_inputs(art, u, x, hold)
    w = art.weights
    if art.kind == "nn":
        o = u_n @ w["A"].T + w["b"]  # (N, n)
        N, n = o.shape
        layers = mlp_layers(art)
        W1, b1 = layers[0]
        # first layer on [o_i, x]: the state term x W1x^T + b1 once per sample, the o_i column per motor
        z = o[:, :, None] * W1[:, 0]  # (N, n, H1); the same sums in place (no temporaries of that size)
        nx = x_n.shape[1]
        z += (x_n @ W1[:, 1:1 + nx].T + b1)[:, None, :]
        if art.motor_inputs:  # each motor's own inputs d_i (format_version 2)
            z += motor_inputs_n(art, x_n) @ W1[:, 1 + nx:].T
        z = z.reshape(N * n, -1)
        for W, b in layers[1:]:
            np.maximum(z, 0.0, out=z)
            z = z @ W.T  # 2-D products (a stack of N tiny matmuls is slow)
            z += b
        raw = z.reshape(N, n)
    else:
        s = w["k1"] + u_n @ w["A"].T
        fm = art.meta.get("feature_map", "none")
        if fm == "quadratic":
            s = s + quadratic_term(x_n, w["Wf"])
        elif fm != "none":
            s = s + feature_map(x_n, fm) @ w["Wf"].T
        raw = w["k0"] + np.sqrt(np.maximum(s, 0.0))
    out = art.meta["output"]
    cmd = out.get("offset", 0.0) + out.get("scale", 1.0) * raw
    if clip:
        lo, hi = out.get("range", [0.0, 1.0])
        cmd = np.clip(cmd, lo, hi)
    return cmd


# --- validation, save, load ------------------------------------------------------------------------------------

def expected_shapes(meta: dict, weights: dict[str, np.ndarray]) -> dict[str, tuple[int, ...]]:
    n = int(meta["n_motors"])
    nx = len(meta.get("features", []))
    kind = meta["kind"]
    shapes: dict[str, tuple[int, ...]] = {"A": (n, 4)}
    npm = len(meta.get("motor_inputs", []))
    if kind == "nn":
        shapes["b"] = (n,)
        fan_in = 1 + nx + npm
        if npm:
            shapes["Cm"] = (n, npm, nx)
        i = 1
        while f"W{i}" in weights:
            W = weights[f"W{i}"]
            last = f"W{i + 1}" not in weights
            rows = 1 if last else W.shape[0]
            shapes[f"W{i}"] = (rows, fan_in)
            shapes[f"b{i}"] = (rows,)
            fan_in = rows
            i += 1
        if i < 3:
            shapes["W2"] = (1, fan_in)  # at least one hidden layer: reported missing below
    else:
        shapes.update({"k0": (n,), "k1": (n,)})
        fm = meta.get("feature_map", "none")
        if fm != "none":
            shapes["Wf"] = (n, n_phi(nx, fm))
    return shapes


def _check_output(out, where: str) -> None:
    """model.json 'output' as ``forward`` reads it (issue 15: a damaged range reached its unpacking)."""
    def finite(v) -> bool:
        try:
            return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)  # numpy scalars too
        except OverflowError:  # an int beyond float range
            return False

    rng = out.get("range", [0.0, 1.0]) if isinstance(out, dict) else None
    if not isinstance(out, dict) or not all(finite(out.get(k, 0.0)) for k in ("offset", "scale")) \
            or not (isinstance(rng, (list, tuple)) and len(rng) == 2 and all(map(finite, rng)) and rng[0] <= rng[1]):
        raise LogFormatError(f"{where}: model.json 'output' needs finite offset and scale and a range [lo, hi]")


def _check_input_range(m: dict, nx: int, where: str) -> None:
    r = m.get("input_range")
    if r is None:
        return
    if not isinstance(r, dict):
        raise LogFormatError(f"{where}: model.json 'input_range' must be an object")
    try:
        arrs = {k: np.asarray(r[k], dtype=float) for k in ("feature_min", "feature_max", "feature_std")}
        margin = float(r["margin"])
    except (KeyError, TypeError, ValueError) as e:
        raise LogFormatError(f"{where}: model.json 'input_range' needs feature_min, feature_max, feature_std and "
                             f"margin ({type(e).__name__}: {e})") from None
    try:
        arrs.update({k: np.asarray(r[k], dtype=float) for k in ("wrench_min", "wrench_max") if k in r})
    except (TypeError, ValueError) as e:
        raise LogFormatError(f"{where}: input_range wrench_min/wrench_max: {e}") from None
    for k, a in arrs.items():
        size = 4 if k.startswith("wrench") else nx
        if a.shape != (size,) or not np.all(np.isfinite(a)):
            raise LogFormatError(f"{where}: input_range.{k} must be {size} finite numbers, got shape {a.shape}")
    if np.any(arrs["feature_min"] > arrs["feature_max"]) or not (math.isfinite(margin) and margin >= 0):
        raise LogFormatError(f"{where}: input_range needs feature_min <= feature_max and a margin >= 0")
    free = r.get("free", [])
    if not isinstance(free, list) or not all(isinstance(f, str) and f in m.get("features", []) for f in free):
        raise LogFormatError(f"{where}: input_range.free must list some of the model's features, got {free!r:.80}")


def validate(art: MixerArtifact, where: str = "model") -> None:
    m = art.meta
    if m.get("format") != FORMAT:
        raise LogFormatError(f"{where}: not a px4mix mixer artifact (format={m.get('format')!r})")
    if int(m.get("format_version", -1)) > FORMAT_VERSION:
        raise LogFormatError(
            f"{where}: artifact format_version {m.get('format_version')} is newer than this px4mix "
            f"understands ({FORMAT_VERSION}); upgrade px4mix"
        )
    if m.get("kind") not in KINDS:
        raise LogFormatError(f"{where}: unknown model kind {m.get('kind')!r} (one of {KINDS})")
    for key in ("n_motors", "normalisation", "output"):
        if key not in m:
            raise LogFormatError(f"{where}: model.json lacks '{key}'")
    if m.get("feature_map", "none") not in FEATURE_MAPS:
        raise LogFormatError(f"{where}: unknown feature_map {m.get('feature_map')!r}")
    _check_output(m["output"], where)
    nx = len(m.get("features", []))
    nm = m["normalisation"]
    mi = m.get("motor_inputs", [])
    if not isinstance(mi, list) or not all(isinstance(v, str) for v in mi):
        raise LogFormatError(f"{where}: model.json 'motor_inputs' must be a list of names")
    if mi and m["kind"] != "nn":
        raise LogFormatError(f"{where}: per-motor inputs are an nn feature, not of kind {m['kind']!r}")
    if mi and int(m.get("format_version", 1)) < 2:
        raise LogFormatError(f"{where}: per-motor inputs need format_version 2, the file says {m.get('format_version')}")
    _check_input_range(m, nx, where)
    npm = len(mi)
    sizes = [("wrench_mean", 4), ("wrench_std", 4), ("feature_mean", nx), ("feature_std", nx)]
    if npm:
        sizes += [("motor_input_mean", npm), ("motor_input_std", npm)]
    for key, size in sizes:
        arr = np.asarray(nm.get(key, []), dtype=float)
        if arr.shape != (size,):
            raise LogFormatError(f"{where}: normalisation.{key} has shape {arr.shape}, expected ({size},)")
        if key.endswith("std") and np.any(arr <= 0):
            raise LogFormatError(f"{where}: normalisation.{key} must be > 0")
    for key, shape in expected_shapes(m, art.weights).items():
        if key not in art.weights:
            raise LogFormatError(f"{where}: weights lack '{key}' (kind {m['kind']})")
        if art.weights[key].shape != shape:
            raise LogFormatError(f"{where}: weight '{key}' has shape {art.weights[key].shape}, expected {shape}")
    for key, arr in art.weights.items():
        if not np.all(np.isfinite(arr)):
            raise LogFormatError(f"{where}: weight '{key}' contains NaN or Inf")
    if "weights_sha256" in m and m["weights_sha256"] != art.weights_sha256():
        raise LogFormatError(f"{where}: weights.npz does not match the hash in model.json (file changed or mixed up)")


def save_artifact(directory: str | Path, art: MixerArtifact) -> Path:
    """Write model.json + weights.npz atomically (the directory appears complete or not at all)."""
    art.meta.setdefault("format", FORMAT)
    art.meta.setdefault("format_version", required_format_version(art.meta))
    art.meta["weights_sha256"] = art.weights_sha256()
    validate(art, str(directory))
    directory = Path(directory)
    with atomic_output_dir(directory) as tmp:
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v, dtype=np.float64) for k, v in art.weights.items()})
        (tmp / "weights.npz").write_bytes(buf.getvalue())
        (tmp / "model.json").write_text(json.dumps(art.meta, indent=2, sort_keys=True, default=_json_default) + "\n")
    return directory


def resolve_model_dir(path: str | Path) -> tuple[Path, str | None]:
    """A model directory as is, or a ``px4mix fit`` output directory (fit.json + models/): the model fit.json
    recommends. Returns (model directory, a sentence saying which model was taken, or None)."""
    path = Path(path)
    if (path / "model.json").exists() or not (path / "fit.json").exists():
        return path, None
    try:
        summary = json.loads((path / "fit.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LogFormatError(f"{path / 'fit.json'}: invalid JSON: {e}") from None
    rec = summary.get("recommended")
    have = sorted(p.name for p in (path / "models").glob("*") if (p / "model.json").exists())
    if not rec:
        raise InputFileError(f"{path}: fit.json recommends no model ({'; '.join(summary.get('notes', [])[:1]) or 'see fit.json'}); "
                             f"pass one of {path / 'models'}/{{{','.join(have)}}} to export it anyway")
    model = path / "models" / str(rec)
    if not (model / "model.json").exists():
        raise InputFileError(f"{path}: fit.json recommends '{rec}' but {model} holds no model.json "
                             f"(models present: {', '.join(have) or 'none'})")
    return model, f"took '{rec}', the model {path / 'fit.json'} recommends"


def load_artifact(directory: str | Path) -> MixerArtifact:
    directory = Path(directory)
    meta_path, weights_path = directory / "model.json", directory / "weights.npz"
    if not directory.is_dir():
        raise InputFileError(f"{directory}: not a model directory")
    for p in (meta_path, weights_path):
        if not p.exists():
            raise InputFileError(f"{directory}: missing {p.name}")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LogFormatError(f"{meta_path}: invalid JSON: {e}") from None
    try:
        with np.load(weights_path, allow_pickle=False) as npz:
            weights = {k: np.asarray(npz[k], dtype=np.float64) for k in npz.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise LogFormatError(f"{weights_path}: unreadable weights: {e}") from None
    art = MixerArtifact(meta, weights)
    validate(art, str(directory))
    return art


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
