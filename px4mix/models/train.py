"""Training: physics-informed initialisation, mini-batch SGD with per-epoch decay (baselines) or Adam with a
cosine schedule (network), K ensemble members in one batched pass, each member's best-by-validation weights kept,
early stopping once no member has improved on the validation split (whole held-out flights where there are >= 3
flights: ``dataset.split_indices``) for ``patience`` epochs. Deterministic for a given seed (torch generator for init and shuffling; single-process data path)."""

from __future__ import annotations

import enum
import logging
import sys
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from tqdm import tqdm

from px4mix import __version__
from px4mix.errors import ConfigError
from px4mix.models.artifact import (INPUT_RANGE_MARGIN, NOT_HELD_FEATURES, MixerArtifact, held_bounds,
                                    training_input_range)
from px4mix.models.dataset import MixerDataset
from px4mix.models.px4_params import ThrustCurveFit
from px4mix.models.torch_models import EnsembleMixer, ModelKind, ModelSpec
from px4mix.vehicle import VehicleDescription

log = logging.getLogger(__name__)


class Optimiser(str, enum.Enum):
    SGD = "sgd"
    ADAM = "adam"


@dataclass(frozen=True)
class TrainConfig:
    optimiser: Optimiser = Optimiser.SGD
    epochs: int = 30
    lr: float = 0.01
    lr_decay: float = 0.9  # SGD: multiply the learning rate by this after every epoch
    lr_final_ratio: float = 0.01  # Adam: cosine schedule from lr to lr * this
    momentum: float = 0.9
    batch_size: int = 256
    max_steps_per_epoch: int = 200  # the batch grows on big data so an epoch stays ~this many steps
    max_batch_size: int | None = None  # cap on that growth: an "epoch" is then max_steps_per_epoch batches of a
    # fresh random permutation (a sample of the data, not all of it); the cost of a step is its batch
    max_val_samples: int | None = None  # per-epoch member selection on every k-th validation row (all flights
    # stay represented) when the validation split is larger; None: all of it
    ensemble: int = 4
    seed: int = 0
    init_spread: float = 0.05  # relative spread of the physics initialisation across members
    weight_decay: float = 0.0
    lr_spread: float = 2.0  # SGD: member learning rates spread geometrically over [lr / spread, lr * spread]
    patience: int | None = None  # stop after this many epochs in which no member's validation loss fell below
    # its best by more than min_rel_improvement; None: run every epoch
    min_rel_improvement: float = 1e-3
    threads: int | None = 1  # torch intra-op threads; 1 by default: on the shared 2-core machine 2 threads ran
    # the NN 9x slower (tools/bench_fit.py, BENCHMARKS.md); None: 1 for small batches, else torch's default

    def __post_init__(self):
        object.__setattr__(self, "optimiser", Optimiser(self.optimiser))
        if self.epochs < 1 or self.ensemble < 1 or self.batch_size < 1:
            raise ConfigError(f"epochs, ensemble and batch_size must be >= 1, got {self.epochs}, {self.ensemble}, "
                              f"{self.batch_size}")
        if not (self.lr > 0):
            raise ConfigError(f"learning rate must be > 0, got {self.lr}")
        if self.patience is not None and self.patience < 1:
            raise ConfigError(f"patience must be >= 1 epoch (or None: no early stopping), got {self.patience}")


def default_train_config(kind: ModelKind | str, **overrides) -> TrainConfig:
    if ModelKind(kind) is ModelKind.NN:
        # batches of at most 512: the cost of an Adam step is its batch, and on 600k training samples batches of
        # 512 reached the held-out MSE of batches of 3000 in a sixth of the CPU time (BENCHMARKS.md, session 3)
        # early stopping after 10 epochs without a validation gain (the cosine schedule still decays over `epochs`)
        base = TrainConfig(optimiser=Optimiser.ADAM, epochs=60, lr=1e-2, weight_decay=0.0, max_batch_size=512,
                           max_val_samples=100_000, patience=10)
    else:
        base = TrainConfig(optimiser=Optimiser.SGD, epochs=30, lr=0.04, lr_decay=0.93, max_val_samples=100_000,
                           patience=8)
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})


@dataclass
class FittedModel:
    name: str
    spec: ModelSpec
    artifact: MixerArtifact
    best_member: int
    member_val_loss: list[float]
    history: list[dict] = field(default_factory=list)
    member_params: dict[str, np.ndarray] = field(default_factory=dict)  # best member, training parametrisation


ROW_CHUNK = 100_000  # rows gathered at a time when normalising (a 600k x 25 float64 gather is 120 MB per copy)


def _mean_std(get, n: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (ddof 0) over rows of get(slice) in chunks: two passes, no full-size temporary."""
    s = np.zeros(width)
    for a in range(0, n, ROW_CHUNK):
        s += get(slice(a, a + ROW_CHUNK)).sum(axis=0)
    mean = s / max(n, 1)
    ss = np.zeros(width)
    for a in range(0, n, ROW_CHUNK):
        ss += ((get(slice(a, a + ROW_CHUNK)) - mean) ** 2).sum(axis=0)
    std = np.sqrt(ss / max(n, 1))
    return mean, np.where(std > 1e-9, std, 1.0)  # a constant input gets std 1 (it then carries no signal)


def normalisation(ds: MixerDataset, idx: np.ndarray, features: tuple[str, ...]) -> dict:
    idx = np.asarray(idx)
    wm, ws = _mean_std(lambda sl: ds.u[idx[sl]], len(idx), 4)
    fm, fs = (_mean_std(lambda sl: ds.features_at(features, idx[sl]), len(idx), len(features)) if features
              else (np.zeros(0), np.zeros(0)))
    return {"wrench_mean": wm.tolist(), "wrench_std": ws.tolist(), "feature_mean": fm.tolist(),
            "feature_std": fs.tolist()}


def _min_max(get, n: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(width, np.inf), np.full(width, -np.inf)
    for a in range(0, n, ROW_CHUNK):
        v = get(slice(a, a + ROW_CHUNK))
        if len(v):
            lo, hi = np.minimum(lo, np.nanmin(v, axis=0)), np.maximum(hi, np.nanmax(v, axis=0))
    return lo, hi


def input_range(ds: MixerDataset, idx: np.ndarray, features: tuple[str, ...], norm: dict,
                margin: float = INPUT_RANGE_MARGIN) -> dict:
    """The nn's ``meta["input_range"]``: each feature's (and, for the out-of-range report, the wrench's) min / max
    over the training rows ``idx``."""
    idx = np.asarray(idx)
    fmin, fmax = _min_max(lambda sl: ds.features_at(features, idx[sl]), len(idx), len(features))
    wmin, wmax = _min_max(lambda sl: ds.u[idx[sl]], len(idx), 4)
    return training_input_range(fmin, fmax, norm["feature_std"], margin, wmin, wmax,
                                free=tuple(f for f in features if f in NOT_HELD_FEATURES))


def hold_tensor(x_n: torch.Tensor, rng: dict, norm: dict, features: tuple[str, ...]) -> torch.Tensor:
    """Normalised features held to the input range (as ``artifact.forward`` does at inference): the validation
    split then scores the network as it will run."""
    lo, hi = held_bounds(rng, features)
    mu, sd = np.asarray(norm["feature_mean"]), np.asarray(norm["feature_std"])
    return torch.clamp(x_n, torch.as_tensor((lo - mu) / sd, dtype=x_n.dtype), torch.as_tensor((hi - mu) / sd, dtype=x_n.dtype))


def motor_input_terms(spec: ModelSpec, vehicle: VehicleDescription, norm: dict,
                      x_n_train: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Per-motor inputs of an nn spec: (Cm physical coefficients, E, f with d_n = E x_n + f); adds the inputs' mean
    and std over the training rows and all motors (one scale per input, shared by the motors) to ``norm``."""
    if spec.kind is not ModelKind.NN or not spec.motor_inputs:
        return None, None, None
    from px4mix.features import motor_input_coefficients

    Cm = motor_input_coefficients(spec.motor_inputs, spec.features, vehicle.rotor_positions_frd_m,
                                  vehicle.rotor_axes_frd, vehicle.km_m)
    mu_x, sd_x = np.asarray(norm["feature_mean"]), np.asarray(norm["feature_std"])
    sub = x_n_train[:: max(1, len(x_n_train) // 200_000)] * sd_x + mu_x
    d = np.einsum("bj,imj->bim", sub, Cm).reshape(-1, len(spec.motor_inputs))
    mu_d, sd_d = d.mean(axis=0), d.std(axis=0)
    sd_d = np.where(sd_d > 1e-9, sd_d, 1.0)
    norm["motor_input_mean"], norm["motor_input_std"] = mu_d.tolist(), sd_d.tolist()
    E = Cm * sd_x[None, None, :] / sd_d[None, :, None]
    f = (Cm @ mu_x - mu_d[None, :]) / sd_d[None, :]
    return Cm, E, f


def physics_init(spec: ModelSpec, K: int, vehicle: VehicleDescription, norm: dict, u_n_train: np.ndarray,
                 y_train: np.ndarray, curve: ThrustCurveFit | None, spread: float, seed: int) -> tuple[dict, float, float]:
    """Initial weights (K leading axis) from the thrust curve x = k0 + sqrt(k0^2 + T / (f T_max)):
    k0 = -(1-f)/(2f), A = c P, c = 1 / (f T_max). Returns (init, output_offset, output_scale)."""
    n = vehicle.rotor_count
    rng = np.random.default_rng(seed)
    f_fit = None if curve is None else (curve.thr_mdl_fac.value if curve.identified
                                        else curve.diagnostics.get("unconstrained_thr_mdl_fac"))
    tmax_fit = None if curve is None else [e.value for e in curve.t_max_n]
    tmax_known = tmax_fit is not None and all(t is not None and t > 0 for t in tmax_fit)
    if f_fit is not None and 0.02 <= f_fit <= 1.0:
        f0 = float(f_fit)
    else:
        f0 = float(np.clip(vehicle.thr_mdl_fac if vehicle.thr_mdl_fac >= 0.02 else 0.5, 0.02, 1.0))
    tmax0 = np.array(tmax_fit, dtype=float) if tmax_known and curve.identified else np.array([r.ct for r in vehicle.rotors])
    P = vehicle.allocation_matrix()
    mean = np.asarray(norm["wrench_mean"])
    f = np.clip(f0 * np.exp(spread * rng.standard_normal(K)), 0.02, 1.0)
    f[0] = f0
    tmax = tmax0[None, :] * np.exp(spread * rng.standard_normal((K, n)))
    tmax[0] = tmax0
    c = 1.0 / (f[:, None] * tmax)  # (K, n)
    k0 = np.repeat((-(1 - f) / (2 * f))[:, None], n, axis=1)
    if curve is None or not curve.identified or not tmax_known:
        c = c * _calibrate_scale(k0[0], c[0], u_n_train, norm, P, y_train)[None, :]
    k1 = k0**2 + c * (P @ mean)[None, :]
    c_ref = c.mean(axis=1, keepdims=True)
    init = {"m": np.repeat(c_ref, 4, axis=1), "g": c / c_ref, "k0": k0, "k1": k1}
    if spec.kind is not ModelKind.NN:
        # in output-normalised units (see EnsembleMixer): rho = sc / sqrt(k1), z' = c P u_n / (2 sc sqrt(k1))
        off, sc = float(y_train.mean()), float(y_train.std() or 1.0)
        cz = c / (2 * sc * np.sqrt(k1))
        cz_ref = cz.mean(axis=1, keepdims=True)
        return ({"m": np.repeat(cz_ref, 4, axis=1), "g": cz / cz_ref, "w0": (k0 + np.sqrt(k1) - off) / sc,
                 "r": sc / np.sqrt(k1)}, off, sc)
    # network: o = A u_n + b standardised over the training data, the sqrt argument as its starting point
    P_n = P * np.asarray(norm["wrench_std"])[None, :]
    s = k1[0][None, :] + u_n_train @ (c[0][:, None] * P_n).T
    mu, sd = float(s.mean()), float(s.std() or 1.0)
    init = {"m": init["m"] / sd, "g": init["g"], "b": (k1 - mu) / sd}
    off, sc = float(y_train.mean()), float(y_train.std() or 1.0)
    if len(spec.hidden) == 1 and spec.hidden[0] >= 2:
        sub = u_n_train[:: max(1, len(u_n_train) // 20_000)]
        o = [((k1[k][None, :] + sub @ (c[k][:, None] * P_n).T) - mu) / sd for k in range(K)]  # (m, n) per member
        init.update(mlp_sqrt_init(o, [lambda o_, k=k: (k0[k][0] + np.sqrt(np.maximum(mu + sd * o_, 0.0)) - off) / sc
                                      for k in range(K)], spec.hidden[0], len(spec.features), rng))
    return init, off, sc


def nn_from_baseline(bp: dict, P_n: np.ndarray, u_n_train: np.ndarray, K: int, H: int, nx: int, off: float,
                     sc: float, base_out: dict, rng: np.random.Generator, spread: float) -> dict[str, np.ndarray]:
    """The network's warm start from a trained sqrt baseline (same split and normalisation). Per motor the
    baseline is t_i(z_i) = w0_i + (sqrt(1 + 2 r_i z_i) - 1) / r_i with z_i = g_i (P_i * m) . u_n. A motor-shared
    MLP holds one curve, so it takes the motors' mean curve C (mean w0, mean r) and per motor the affine map of z_i
    that brings C closest to t_i over the training rows (least squares of C^-1(t_i(z_i)) on z_i: exact when the
    motors' curvatures agree); o_i is that affine map standardised, and the MLP the ReLU spline of C. So the network
    starts where the baseline ended, not at the prior curve. Members k >= 1 are spread by ``spread`` / 5."""
    from px4mix.models.torch_models import R_MIN

    r = np.maximum(np.asarray(bp["r"], dtype=float), R_MIN)
    g, m, w0 = (np.asarray(bp[k], dtype=float) for k in ("g", "m", "w0"))
    off_b, sc_b = float(base_out.get("offset", 0.0)), float(base_out.get("scale", 1.0))
    sub = u_n_train[:: max(1, len(u_n_train) // 20_000)]
    z = sub @ (g[:, None] * P_n * m[None, :]).T  # (rows, n)
    t = w0 + (np.sqrt(np.maximum(1.0 + 2.0 * r * z, 0.0)) - 1.0) / r
    rb, wb = float(r.mean()), float(w0.mean())
    y = ((np.maximum(rb * (t - wb) + 1.0, 0.0)) ** 2 - 1.0) / (2.0 * rb)  # C^-1(t)
    alpha, beta = np.empty(len(r)), np.empty(len(r))
    for i in range(len(r)):
        alpha[i], beta[i] = np.polyfit(z[:, i], y[:, i], 1)
    yl = alpha * z + beta
    mu, sd = float(yl.mean()), float(yl.std() or 1.0)
    rep = lambda v: np.repeat(np.asarray(v, dtype=float)[None], K, axis=0)  # noqa: E731
    out = {"m": rep(m), "g": rep(alpha * g / sd), "b": rep((beta - mu) / sd)}
    for k in ("m", "g", "b"):
        out[k][1:] *= np.exp(0.2 * spread * rng.standard_normal(out[k][1:].shape))
    o = [((sub @ (out["g"][k][:, None] * P_n * out["m"][k][None, :]).T) + out["b"][k][None, :]) for k in range(K)]
    curve = lambda o_: (off_b + sc_b * (wb + (np.sqrt(np.maximum(1.0 + 2.0 * rb * (mu + sd * o_), 0.0)) - 1.0) / rb)  # noqa: E731
                        - off) / sc
    out.update(mlp_sqrt_init(o, [curve] * K, H, nx, rng))
    return out


def mlp_sqrt_init(o_by_member: list[np.ndarray], curve_by_member: list, H: int, nx: int,
                  rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The network's first layer and output as a ReLU spline of the thrust curve in its sqrt argument o, the state
    inputs' weights zero: at epoch 0 the network is the physics curve (as the baselines are), so early stopping
    and best-by-validation start from that curve instead of from a random net that must first learn the square
    root. Unit 0 is linear over the whole range of o; units 1..H-1 have their knots evenly spaced over it; the output
    weights are the least-squares fit of the curve on the training rows. Members k >= 1 get state weights of
    1e-3 (tiny, but their gradients differ)."""
    K = len(o_by_member)
    W1, b1, W2, b2 = (np.zeros((K, H, 1 + nx)), np.zeros((K, H)), np.zeros((K, 1, H)), np.zeros((K, 1)))
    for k, (o, f) in enumerate(zip(o_by_member, curve_by_member)):
        o = np.asarray(o, dtype=float).ravel()
        lo, hi = float(o.min()), float(o.max())
        # evenly spaced: quantile knots leave the steep low-thrust tail of the square root to a single segment
        knots = np.r_[lo - 0.1 * (hi - lo + 1e-9), np.linspace(lo, hi, H + 1)[1:-1]]
        grid = np.r_[o[:: max(1, len(o) // 20_000)], np.linspace(lo, hi, 200)]
        basis = np.column_stack([np.maximum(grid[:, None] - knots[None, :], 0.0), np.ones(len(grid))])
        coef = np.linalg.lstsq(basis, f(grid), rcond=None)[0]
        W1[k, :, 0], b1[k] = 1.0, -knots
        W2[k, 0], b2[k, 0] = coef[:H], coef[H]
        if k > 0 and nx:
            W1[k, :, 1:] = 1e-3 * rng.standard_normal((H, nx))
    return {"W1": W1, "b1": b1, "W2": W2, "b2": b2}


def _calibrate_scale(k0, c, u_n, norm, P, y, iters: int = 40) -> np.ndarray:
    """Per-rotor factor on c so the initial curve's mean command matches the data's (mass or T_max unknown)."""
    T = (u_n * np.asarray(norm["wrench_std"]) + np.asarray(norm["wrench_mean"])) @ P.T  # (N, n) thrust, N
    lo, hi = np.full(len(c), 1e-3), np.full(len(c), 1e3)
    target = y.mean(axis=0)
    for _ in range(iters):  # bisection in log space; the mean command grows with the factor
        mid = np.sqrt(lo * hi)
        mean = (k0 + np.sqrt(np.maximum(k0**2 + mid * c * T, 0.0))).mean(axis=0)
        lo, hi = np.where(mean < target, mid, lo), np.where(mean < target, hi, mid)
    return np.sqrt(lo * hi)


def phi_std(x_n: np.ndarray, kind: str) -> np.ndarray:
    """Standard deviation of each term of phi(x_n) (artifact.feature_map order) without forming phi: the products
    x_i x_j (i <= j) have variance E[x_i^2 x_j^2] - E[x_i x_j]^2, two (d, d) Gram matrices. Forming phi of 600k
    samples x 325 terms in chunks cost seconds."""
    N, d = x_n.shape
    mean = x_n.mean(axis=0)
    lin = np.sqrt(np.maximum((x_n**2).mean(axis=0) - mean**2, 0.0))
    if kind == "linear":
        return lin
    sq = x_n**2
    C, Q = (x_n.T @ x_n) / N, (sq.T @ sq) / N
    iu, ju = np.triu_indices(d)
    return np.concatenate([lin, np.sqrt(np.maximum(Q[iu, ju] - C[iu, ju] ** 2, 0.0))])


def _tensors(ds: MixerDataset, idx, norm, features):
    """Normalised float32 training tensors, filled chunk by chunk (no float64 copy of the whole split)."""
    idx = np.asarray(idx)
    n = len(idx)
    u_n, x_n = np.empty((n, 4), dtype=np.float32), np.empty((n, len(features)), dtype=np.float32)
    wm, wsd = np.asarray(norm["wrench_mean"]), np.asarray(norm["wrench_std"])
    fm, fsd = np.asarray(norm["feature_mean"]), np.asarray(norm["feature_std"])
    for a in range(0, n, ROW_CHUNK):
        rows = idx[a:a + ROW_CHUNK]
        u_n[a:a + ROW_CHUNK] = (ds.u[rows] - wm) / wsd
        if features:
            x_n[a:a + ROW_CHUNK] = (ds.features_at(features, rows) - fm) / fsd
    return torch.from_numpy(u_n), torch.from_numpy(x_n), torch.as_tensor(ds.y[idx], dtype=torch.float32)


@torch.no_grad()
def member_losses(model: EnsembleMixer, u, x, y, y_scale: float, chunk: int = 16384) -> torch.Tensor:
    tot = torch.zeros(model.K, dtype=torch.float64)
    for a in range(0, u.shape[0], chunk):
        pred = model(u[a:a + chunk], x[a:a + chunk])
        tot += (((pred - y[a:a + chunk][None]) / y_scale) ** 2).sum(dim=(1, 2)).double()
    return tot / (u.shape[0] * y.shape[1])


def train_ensemble(model: EnsembleMixer, train, val, cfg: TrainConfig, y_scale: float, desc: str = "",
                   progress: bool | None = None) -> list[dict]:
    """Train all K members at once; afterwards every member holds its best-by-validation weights."""
    batch = max(cfg.batch_size, -(-train[0].shape[0] // cfg.max_steps_per_epoch))
    if cfg.max_batch_size is not None:
        batch = max(1, min(batch, cfg.max_batch_size))
    width = max(model.spec.hidden) if model.spec.kind is ModelKind.NN else 1
    threads = cfg.threads or (1 if batch * model.K * model.n * width < 2_000_000 else torch.get_num_threads())
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _train(model, train, val, cfg, y_scale, desc, progress, batch)
    finally:
        torch.set_num_threads(before)


def _train(model, train, val, cfg, y_scale, desc, progress, batch) -> list[dict]:
    gen = torch.Generator().manual_seed(cfg.seed)
    if cfg.max_val_samples is not None and val[0].shape[0] > cfg.max_val_samples:
        step = -(-val[0].shape[0] // cfg.max_val_samples)
        val = tuple(t[::step] for t in val)
    params = [p for p in model.parameters()]
    if cfg.optimiser is Optimiser.SGD:
        opt = torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    else:
        opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr * cfg.lr_final_ratio)
    u, x, y = train
    N = u.shape[0]
    hooks = []
    if cfg.optimiser is Optimiser.SGD and model.K > 1 and cfg.lr_spread > 1:
        # a per-member gradient scale is a per-member learning rate for SGD (with momentum too)
        mult = torch.logspace(-1, 1, model.K, base=cfg.lr_spread)
        for p in params:
            hooks.append(p.register_hook(lambda g, m=mult: g * m.view(-1, *([1] * (g.dim() - 1)))))
    best = member_losses(model, *val, y_scale)
    best_state = {name: p.detach().clone() for name, p in model.named_parameters()}
    best_epoch = torch.zeros(model.K, dtype=torch.long)
    history = [{"epoch": 0, "val": best.tolist()}]
    since_gain, stopped = 0, None
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(range(1, cfg.epochs + 1), desc=desc or model.spec.kind.value, disable=not show, file=sys.stderr,
               leave=False)
    for epoch in bar:
        perm = torch.randperm(N, generator=gen)
        run = torch.zeros(model.K, dtype=torch.float64)
        steps = 0
        for a in range(0, min(N, batch * cfg.max_steps_per_epoch), batch):
            b = perm[a:a + batch]
            pred = model(u[b], x[b])
            loss_k = (((pred - y[b][None]) / y_scale) ** 2).mean(dim=(1, 2))
            opt.zero_grad(set_to_none=True)
            loss_k.sum().backward()
            opt.step()
            run += loss_k.detach().double()
            steps += 1
        sched.step()
        vl = member_losses(model, *val, y_scale)
        gain = bool((vl < best * (1 - cfg.min_rel_improvement)).any())
        better = vl < best
        if better.any():
            for name, p in model.named_parameters():
                best_state[name][better] = p.detach()[better]
            best = torch.where(better, vl, best)
            best_epoch[better] = epoch
        history.append({"epoch": epoch, "train": (run / max(steps, 1)).tolist(), "val": vl.tolist(),
                        "lr": opt.param_groups[0]["lr"], "steps": steps, "batch": batch, "n_val": int(val[0].shape[0])})
        bar.set_postfix(val=f"{float(torch.nan_to_num(best, nan=np.inf).min()):.4g}")
        since_gain = 0 if gain else since_gain + 1
        if cfg.patience is not None and since_gain >= cfg.patience and epoch < cfg.epochs:
            stopped = epoch
            log.info("%s: early stop at epoch %d of %d (no validation gain for %d epochs)", desc or model.spec.kind.value,
                     epoch, cfg.epochs, cfg.patience)
            break
    bar.close()
    for h in hooks:
        h.remove()
    with torch.no_grad():
        for name, p in model.named_parameters():
            p.copy_(best_state[name])
    history.append({"best_val": best.tolist(), "best_epoch": best_epoch.tolist(),
                    "epochs_run": int(history[-1]["epoch"]), "stopped_early_at": stopped})
    return history


# auto per-motor inputs: a member with them is chosen only if its validation loss is this much below the best
# shared-input member's (the simpler network wins ties, as the recommendation's 5 % rule; BENCHMARKS.md session 5)
MOTOR_INPUTS_MIN_GAIN = 0.05


def pick_member(val_loss, model: EnsembleMixer) -> int:
    """The member with the lowest validation loss; in auto per-motor mode the per-motor members must beat the best
    shared one by MOTOR_INPUTS_MIN_GAIN."""
    vl = np.where(np.isfinite(val_loss), np.asarray(val_loss, dtype=float), np.inf)
    best = int(np.argmin(vl))
    if model.spec.motor_inputs_auto and model.member_has_motor_inputs(best):
        shared = [k for k in range(model.K) if not model.member_has_motor_inputs(k)]
        if shared:
            ks = min(shared, key=lambda k: vl[k])
            if not vl[best] < (1.0 - MOTOR_INPUTS_MIN_GAIN) * vl[ks]:
                best = ks
    return best


def fit_model(ds: MixerDataset, split: dict[str, np.ndarray], spec: ModelSpec, vehicle: VehicleDescription,
              cfg: TrainConfig, curve: ThrustCurveFit | None = None, name: str | None = None,
              progress: bool | None = None, meta_extra: dict | None = None,
              start_from: FittedModel | None = None) -> FittedModel:
    """Train an ensemble of ``spec`` on split['train'], pick the member with the lowest validation loss.

    ``start_from``: a trained sqrt baseline on the same split; a feature variant then starts from it with zero
    feature weights (members spread by ``init_spread``), so on validation data it is never worse than the
    baseline it extends: best-by-validation keeps epoch 0 if the features only overfit."""
    torch.manual_seed(cfg.seed)
    name = name or spec.kind.value
    norm = normalisation(ds, split["train"], spec.features)
    train = _tensors(ds, split["train"], norm, spec.features)
    val = _tensors(ds, split["val"], norm, spec.features)
    held_range = None
    if spec.kind is ModelKind.NN and spec.features and len(split["train"]):
        held_range = input_range(ds, split["train"], spec.features, norm)
        val = (val[0], hold_tensor(val[1], held_range, norm, spec.features), val[2])
    Cm, mE, mf = motor_input_terms(spec, vehicle, norm, train[1].numpy().astype(float))
    init, off, scale = physics_init(spec, cfg.ensemble, vehicle, norm, train[0].numpy().astype(float),
                                    ds.y[split["train"]], curve, cfg.init_spread, cfg.seed)
    if start_from is not None and spec.kind is not ModelKind.NN and start_from.member_params:
        rng = np.random.default_rng(cfg.seed + 1)
        for k, v in start_from.member_params.items():
            rep = np.repeat(v[None], cfg.ensemble, axis=0)
            rep[1:] *= np.exp(cfg.init_spread * 0.2 * rng.standard_normal(rep[1:].shape))
            init[k] = rep
    P_n = vehicle.allocation_matrix() * np.asarray(norm["wrench_std"])[None, :]
    y_scale = float(ds.y[split["train"]].std() or 1.0)
    if (start_from is not None and spec.kind is ModelKind.NN and start_from.member_params
            and len(spec.hidden) == 1 and spec.hidden[0] >= 2):
        warm = dict(init)
        warm.update(nn_from_baseline(start_from.member_params, P_n, train[0].numpy().astype(float), cfg.ensemble,
                                     spec.hidden[0], len(spec.features), off, scale, start_from.artifact.meta["output"],
                                     np.random.default_rng(cfg.seed + 2), cfg.init_spread))
        # a motor-shared MLP holds the baseline only when its motors' curves are alike (a near-linear motor's
        # offset k0 = w0 - 1/r is far from the others'): keep whichever start fits the training rows better
        rows = slice(None, None, max(1, train[0].shape[0] // 20_000))
        sub = tuple(t[rows] for t in train)
        loss = [float(member_losses(EnsembleMixer(spec, cfg.ensemble, P_n, i, off, scale, seed=cfg.seed,
                                                  motor_E=mE, motor_f=mf), *sub,
                                    y_scale)[0]) for i in (init, warm)]
        if np.isfinite(loss[1]) and loss[1] < loss[0]:
            init = warm
    phi_scale = None
    if spec.kind is not ModelKind.NN and spec.feature_map != "none":
        phi_scale = phi_std(train[1].numpy().astype(float), spec.feature_map)
    model = EnsembleMixer(spec, cfg.ensemble, P_n, init, off, scale, seed=cfg.seed, phi_scale=phi_scale,
                          motor_E=mE, motor_f=mf, motor_coef=Cm)
    history = train_ensemble(model, train, val, cfg, y_scale, desc=name, progress=progress)
    vl = history[-1]["best_val"]
    best = pick_member(vl, model)
    meta = {
        "name": name,
        "vehicle": {"name": vehicle.name, "rotor_count": vehicle.rotor_count, "mass_kg": vehicle.mass_kg,
                    "inertia_kgm2": list(vehicle.inertia_kgm2), "rotor_positions_frd_m": vehicle.rotor_positions_frd_m.tolist(),
                    "rotor_axes_frd": vehicle.rotor_axes_frd.tolist(), "km_m": vehicle.km_m.tolist()},
        "allocation_matrix": vehicle.allocation_matrix().tolist(),
        "training": {"optimiser": cfg.optimiser.value, "epochs": cfg.epochs, "lr": cfg.lr, "lr_decay": cfg.lr_decay,
                     "ensemble": cfg.ensemble, "seed": cfg.seed, "best_member": best,
                     "best_epoch": history[-1]["best_epoch"][best], "member_val_loss": vl,
                     "epochs_run": history[-1]["epochs_run"], "patience": cfg.patience,
                     "stopped_early_at": history[-1]["stopped_early_at"]},
        "data": {"fingerprint": ds.fingerprint(), "n_train": int(len(split["train"])), "n_val": int(len(split["val"])),
                 "target": ds.config.target.value, "wrench_source": ds.config.wrench_source.value,
                 "flights": ds.flights},
        "versions": {"px4mix": __version__, "torch": torch.__version__, "numpy": np.__version__},
    }
    if held_range is not None:
        meta["input_range"] = held_range
    meta.update(meta_extra or {})
    art = model.to_artifact(best, norm, meta)
    params = {k: getattr(model, k)[best].detach().double().numpy().copy() for k in ("m", "g", "w0", "r")
              if hasattr(model, k)}
    return FittedModel(name, spec, art, best, [float(v) for v in vl], history, params)
