"""Torch mixer models, K ensemble members evaluated in one batched pass (weights carry a leading K axis).

Same math as ``px4mix.models.artifact.forward`` (the float64 reference), with inputs already normalised:
  A = diag(g) P diag(m): P (n, 4) the vehicle's allocation (per-rotor thrust per unit wrench, any rotor count)
  scaled by the wrench std, m four column scales (thrust, roll, pitch, yaw), g per-rotor gains (a weak rotor).
  baseline*: w = k0 + sqrt(relu(k1 + A u_n + Wf phi(x_n)))            eq. 10 / 12 / 14
  nn:        o = A u_n + b; w_i = f([o_i, x_n, d_i]) shared MLP per motor   eq. 15-16
             d_i = E_i x_n + f_i motor i's own inputs (``spec.motor_inputs``, fixed by the rotor geometry)
The first NN layer is split into its o column and its x columns so the state term is computed once per sample
for all motors (same result, n_motors times less work).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from px4mix.errors import ConfigError
from px4mix.features import FEATURE_SETS
from px4mix.models.artifact import MixerArtifact, n_phi

R_MIN = 1e-4  # smallest curvature parameter (a nearly linear thrust curve)
SQRT_GRAD_FLOOR = 1e-4  # below this sqrt argument the training gradient is capped
SQRT_GRAD_CAP = 0.5 / SQRT_GRAD_FLOOR**0.5


class ModelKind(str, enum.Enum):
    BASELINE = "baseline"
    BASELINE_SUBSET = "baseline_subset"
    BASELINE_FEATURES = "baseline_features"
    NN = "nn"


@dataclass(frozen=True)
class ModelSpec:
    kind: ModelKind
    features: tuple[str, ...] = ()
    feature_map: str = "none"
    hidden: tuple[int, ...] = (10,)
    motor_inputs: tuple[str, ...] = ()  # nn: per-motor inputs (px4mix.features.MOTOR_INPUTS)
    # True: only the odd ensemble members get the per-motor inputs (the even ones are the shared network), so the
    # member choice on the validation split (held-out flights) decides whether a fit uses them
    motor_inputs_auto: bool = False

    def __post_init__(self):
        object.__setattr__(self, "kind", ModelKind(self.kind))
        object.__setattr__(self, "motor_inputs", tuple(self.motor_inputs))
        if self.motor_inputs and self.kind is not ModelKind.NN:
            raise ConfigError(f"per-motor inputs are for the nn, not {self.kind.value}")
        if self.kind is ModelKind.BASELINE and (self.features or self.feature_map != "none"):
            raise ConfigError("the baseline takes no features")
        if self.kind is ModelKind.NN and not self.hidden:
            raise ConfigError("nn needs at least one hidden layer")
        if self.kind in (ModelKind.BASELINE_SUBSET, ModelKind.BASELINE_FEATURES) and self.feature_map == "none":
            raise ConfigError(f"{self.kind.value} needs feature_map 'linear' or 'quadratic'")


# The network's default inputs: the vehicle's own state (height above ground, axial and transverse airspeed along
# the thrust axis, body rates; battery voltage when logged) = x1 (+ battery_v). These carry over to a flight the
# network did not see. The paper's x2 adds absolute north/east/down position, yaw and accelerations, with which
# the network learns where and when each training flight was: on held-out RotorPy ground-effect flights nn /
# baseline was 0.99 with x2 and 0.36 with this set (BENCHMARKS.md "## fitting (session 3)"). x2 stays selectable.
NN_DEFAULT_FEATURES = "x1"
# Per-motor inputs of the nn by default (px4mix.features.MOTOR_INPUT_SETS "rotor"), in "auto" mode: half the
# ensemble members have them, and the validation split picks. On held-out RotorPy flights they took rotor + frame
# drag from 0.77 to 0.07 of the baseline but made translational lift worse (0.82 -> 0.91): BENCHMARKS.md
# "## fitting (session 5): per-motor input".
NN_DEFAULT_MOTOR_INPUTS: tuple[str, ...] = ("rotor_v_axial_mps", "rotor_yaw_rate_radps")


def default_spec(kind: ModelKind | str, battery: bool = False, hidden: tuple[int, ...] = (10,),
                 features: tuple[str, ...] | None = None, feature_map: str | None = None,
                 motor_inputs: tuple[str, ...] | None = None) -> ModelSpec:
    """Defaults. baseline_subset: the paper's x1 with the quadratic map. baseline_features: the paper's x2 with a
    *linear* map: the quadratic map of x2's 24 features has 324 terms per motor, many products of near-collinear
    inputs (pos_d and z, Euler and body rates), which overfits the few flights a real user has;
    ``px4mix.models.pipeline`` switches to the paper's quadratic map once there are 100 training samples per
    weight. nn: the state-only set ``NN_DEFAULT_FEATURES`` (not the paper's x2: see above). Battery voltage joins
    the feature models' inputs when the data has it."""
    kind = ModelKind(kind)
    bat = ("battery_v",) if battery else ()
    if kind is ModelKind.BASELINE:
        return ModelSpec(kind)
    if kind is ModelKind.BASELINE_SUBSET:
        return ModelSpec(kind, tuple(features or FEATURE_SETS["x1"]), feature_map or "quadratic")
    if kind is ModelKind.BASELINE_FEATURES:
        return ModelSpec(kind, tuple(features or FEATURE_SETS["x2"] + bat), feature_map or "linear")
    mi = NN_DEFAULT_MOTOR_INPUTS if motor_inputs is None else tuple(motor_inputs)
    return ModelSpec(kind, tuple(features or FEATURE_SETS[NN_DEFAULT_FEATURES] + bat), "none", tuple(hidden), mi,
                     motor_inputs_auto=motor_inputs is None and bool(mi))


def phi_torch(x_n: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "linear":
        return x_n
    d = x_n.shape[-1]
    iu, ju = torch.triu_indices(d, d)
    return torch.cat([x_n, x_n[:, iu] * x_n[:, ju]], dim=1)


def safe_sqrt(s: torch.Tensor) -> torch.Tensor:
    """Exactly sqrt(relu(s)) in the forward pass; the gradient is capped at 1 / (2 sqrt(SQRT_GRAD_FLOOR)) so a
    sample just above the kink cannot blow up a training step (d sqrt(s)/ds is unbounded at 0)."""
    big = s > SQRT_GRAD_FLOOR
    root = torch.sqrt(torch.where(big, s, torch.ones_like(s)))
    exact = torch.sqrt(torch.relu(s)).detach()
    small = exact + SQRT_GRAD_CAP * (s - s.detach()) * (s > 0)
    return torch.where(big, root, small)


def _shared_gemm(x: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """x (B, d) shared by all members, W (K, out, d) -> (K, B, out) with a single matrix product."""
    K, out, d = W.shape
    y = x @ W.permute(2, 0, 1).reshape(d, K * out)  # (B, K*out)
    return y.reshape(x.shape[0], K, out).transpose(0, 1)


class EnsembleMixer(nn.Module):
    """K models of one spec; ``forward(u_n, x_n)`` returns ESC commands (K, B, n)."""

    def __init__(self, spec: ModelSpec, K: int, P_n: np.ndarray, init: dict[str, np.ndarray],
                 output_offset: float = 0.0, output_scale: float = 1.0, seed: int = 0,
                 phi_scale: np.ndarray | None = None, motor_E: np.ndarray | None = None,
                 motor_f: np.ndarray | None = None, motor_coef: np.ndarray | None = None):
        """``motor_E`` (n, n_motor_inputs, n_features), ``motor_f`` (n, n_motor_inputs): the per-motor inputs in
        normalised units, d_i = E_i x_n + f_i (nn with ``spec.motor_inputs``); ``motor_coef`` their physical
        coefficients Cm (the artifact's), d_i = Cm[i] x before normalisation."""
        super().__init__()
        self.motor_coef = None if motor_coef is None else np.asarray(motor_coef, dtype=np.float64)
        self.spec, self.K = spec, K
        n = P_n.shape[0]
        self.n = n
        self.output_offset, self.output_scale = float(output_offset), float(output_scale)
        self.register_buffer("P", torch.as_tensor(P_n, dtype=torch.float32))
        gen = torch.Generator().manual_seed(seed)

        def par(name, shape, fill=None):
            v = init.get(name)
            t = torch.as_tensor(np.broadcast_to(v, shape).copy() if v is not None else (fill if fill is not None else np.zeros(shape)),
                                dtype=torch.float32)
            setattr(self, name, nn.Parameter(t))

        par("m", (K, 4))
        par("g", (K, n), np.ones((K, n)))
        nx = len(spec.features)
        if spec.kind is ModelKind.NN:
            par("b", (K, n))
            npm = len(spec.motor_inputs)
            self.npm = npm
            if npm:
                if motor_E is None or motor_f is None:
                    raise ConfigError("per-motor inputs need their coefficients (motor_E, motor_f)")
                self.register_buffer("mE", torch.as_tensor(np.asarray(motor_E).reshape(n, npm, nx), dtype=torch.float32))
                self.register_buffer("mf", torch.as_tensor(np.asarray(motor_f).reshape(n, npm), dtype=torch.float32))
                on = (np.arange(K) % 2 == 1) if spec.motor_inputs_auto else np.ones(K, dtype=bool)
                self.register_buffer("pm_on", torch.as_tensor(on.reshape(K, 1, 1), dtype=torch.float32))
            fan_in = 1 + nx + npm
            sizes = list(spec.hidden) + [1]
            self.n_layers = len(sizes)
            for i, out in enumerate(sizes, 1):
                bound = 1.0 / np.sqrt(fan_in)
                W = (torch.rand((K, out, fan_in), generator=gen) * 2 - 1) * bound
                bb = (torch.rand((K, out), generator=gen) * 2 - 1) * bound
                if f"W{i}" in init:  # a warm start (train.mlp_sqrt_init: the thrust curve as a ReLU spline)
                    Wi = np.asarray(init[f"W{i}"], dtype=float).reshape(K, out, -1)
                    if i == 1 and Wi.shape[2] < fan_in:  # per-motor columns start at 0 (members >= 1: tiny)
                        pad = 1e-3 * np.asarray(torch.randn((K, out, fan_in - Wi.shape[2]), generator=gen))
                        pad[0] = 0.0
                        if spec.motor_inputs_auto:  # members without per-motor inputs: columns exactly zero
                            pad[np.arange(K) % 2 == 0] = 0.0
                        Wi = np.concatenate([Wi, pad], axis=2)
                    W = torch.as_tensor(Wi, dtype=torch.float32).clone()
                    bb = torch.as_tensor(np.asarray(init[f"b{i}"]), dtype=torch.float32).reshape(K, out).clone()
                setattr(self, f"W{i}", nn.Parameter(W))
                setattr(self, f"b{i}", nn.Parameter(bb))
                fan_in = out
        else:
            # trained as w = w0 + (sqrt(relu(1 + 2 r z)) - 1) / r, z = A u_n + Wf phi: intercept, slope and
            # curvature decouple (SGD on k0/k1 directly is badly conditioned), r -> 0 is the linear limit.
            # Exported exactly as eq. 10: k0 = w0 - 1/r, k1 = 1/r^2, A_eq10 = 2 A / r, Wf_eq10 = 2 Wf / r.
            par("w0", (K, n))
            par("r", (K, n))
            if spec.feature_map != "none":
                npf = n_phi(nx, spec.feature_map)
                self.Wf = nn.Parameter(torch.zeros((K, n, npf)))
                # phi is trained standardised (squares of 5-sigma inputs would dominate SGD); folded into Wf on export
                sc = np.ones(npf) if phi_scale is None else np.where(np.asarray(phi_scale) > 1e-9, phi_scale, 1.0)
                self.register_buffer("phi_inv_scale", torch.as_tensor(1.0 / sc, dtype=torch.float32))
                iu, ju = torch.triu_indices(nx, nx)
                self.register_buffer("tri_idx", iu * nx + ju)  # flat index of x_i x_j in the outer product

    def A(self) -> torch.Tensor:
        return self.g[:, :, None] * self.P[None] * self.m[:, None, :]

    def forward(self, u_n: torch.Tensor, x_n: torch.Tensor) -> torch.Tensor:
        K, B, n = self.K, u_n.shape[0], self.n
        # shared inputs times all K members' weights as one GEMM: (B, d) @ (d, K*out) -> (K, B, out)
        s = _shared_gemm(u_n, self.A())  # (K, B, n)
        if self.spec.kind is ModelKind.NN:
            o = s + self.b[:, None, :]
            W1 = self.W1
            nx = x_n.shape[1]
            hx = _shared_gemm(x_n, W1[:, :, 1:1 + nx]) + self.b1[:, None, :]  # state term, once per sample: (K, B, H)
            z = o[..., None] * W1[:, None, None, :, 0] + hx[:, :, None, :]  # (K, B, n, H)
            if self.npm:  # each motor's own inputs d_i (B, n, npm) through W1's last columns
                d = torch.einsum("bj,imj->bim", x_n, self.mE) + self.mf[None]
                z = z + torch.einsum("bim,khm->kbih", d, W1[:, :, 1 + nx:] * self.pm_on)
            for i in range(2, self.n_layers + 1):
                z = torch.relu(z)
                W, b = getattr(self, f"W{i}"), getattr(self, f"b{i}")
                z = torch.baddbmm(b[:, None, :], z.reshape(K, -1, z.shape[-1]), W.transpose(1, 2))
                z = z.reshape(K, B, n, -1)  # (K, B, n, out)
            raw = z[..., 0]
        else:
            if self.spec.feature_map == "linear":
                s = s + _shared_gemm(x_n, self.Wf * self.phi_inv_scale)
            elif self.spec.feature_map == "quadratic":
                # x_i x_j (i <= j) as the outer product times a weight scattered onto the upper triangle: no gather
                Fn = x_n.shape[1]
                Wsc = self.Wf * self.phi_inv_scale
                Wq = torch.zeros((K, n, Fn * Fn), dtype=Wsc.dtype).index_copy(2, self.tri_idx, Wsc[:, :, Fn:])
                outer = (x_n[:, :, None] * x_n[:, None, :]).reshape(B, Fn * Fn)
                s = s + _shared_gemm(x_n, Wsc[:, :, :Fn]) + _shared_gemm(outer, Wq)
            r = torch.clamp(self.r, min=R_MIN)[:, None, :]
            raw = self.w0[:, None, :] + (safe_sqrt(1.0 + 2.0 * r * s) - 1.0) / r
        return self.output_offset + self.output_scale * raw

    def member_has_motor_inputs(self, k: int) -> bool:
        return self.spec.kind is ModelKind.NN and bool(self.spec.motor_inputs) and bool(self.pm_on[k, 0, 0] > 0)

    def member_weights(self, k: int) -> dict[str, np.ndarray]:
        """Member k's weights in artifact names (float64)."""
        g = lambda t: t[k].detach().cpu().double().numpy().copy()  # noqa: E731
        w = {"A": g(self.A())}
        if self.spec.kind is ModelKind.NN:
            w["b"] = g(self.b)
            for i in range(1, self.n_layers + 1):
                w[f"W{i}"], w[f"b{i}"] = g(getattr(self, f"W{i}")), g(getattr(self, f"b{i}"))
            if self.spec.motor_inputs and not self.member_has_motor_inputs(k):  # a shared-input member
                w["W1"] = w["W1"][:, : 1 + len(self.spec.features)]
        else:
            r = np.maximum(g(self.r), R_MIN)
            w["A"] = w["A"] * (2.0 / r)[:, None]
            w["k0"], w["k1"] = g(self.w0) - 1.0 / r, 1.0 / r**2
            if self.spec.feature_map != "none":
                w["Wf"] = g(self.Wf) * (2.0 / r)[:, None] * self.phi_inv_scale.double().numpy()[None, :]
        return w

    def to_artifact(self, k: int, normalisation: dict, meta_extra: dict | None = None,
                    motor_coef: np.ndarray | None = None) -> MixerArtifact:
        """``motor_coef``: Cm (n, n_motor_inputs, n_features) in physical units (nn with per-motor inputs)."""
        from px4mix.features import MOTOR_INPUTS, feature_units

        meta = {
            "kind": self.spec.kind.value,
            "n_motors": self.n,
            "features": list(self.spec.features),
            "feature_units": feature_units(self.spec.features),
            "feature_map": self.spec.feature_map,
            "normalisation": normalisation,
            "output": {"offset": self.output_offset, "scale": self.output_scale, "range": [0.0, 1.0],
                       "meaning": "ESC command, normalised"},
            "wrench_inputs": ["F_z", "M_x", "M_y", "M_z"],
            "wrench_units": ["N", "N m", "N m", "N m"],
            "hidden": list(self.spec.hidden) if self.spec.kind is ModelKind.NN else [],
        }
        weights = self.member_weights(k)
        if self.spec.motor_inputs_auto:
            meta["motor_inputs_auto"] = {"candidates": list(self.spec.motor_inputs),
                                         "members_with": [j for j in range(self.K) if self.member_has_motor_inputs(j)],
                                         "chosen": self.member_has_motor_inputs(k)}
        if self.member_has_motor_inputs(k):
            meta["motor_inputs"] = list(self.spec.motor_inputs)
            meta["motor_input_units"] = [MOTOR_INPUTS[m][0] for m in self.spec.motor_inputs]
            meta["format_version"] = 2
            weights["Cm"] = np.asarray(self.motor_coef if motor_coef is None else motor_coef, dtype=np.float64)
        meta.update(meta_extra or {})
        return MixerArtifact(meta, weights)
