"""Example mixer artifacts at realistic scales, for export tests, benchmarks and the demo before a fit exists.

The paper's network (10 ReLU units over [o_i, x2], 24 features, 4 motors) with the output layer fitted by least
squares to a physical motor command (quad-X, 1.5 kg, 4 x 8 N rotors: w = sqrt(T_i / T_max) with a small
ground-effect and drag-like feature term), so its weights and activations look like a trained model's.
"""

from __future__ import annotations

import numpy as np

from px4mix.features import FEATURES, X1, X2, motor_input_coefficients
from px4mix.models.artifact import MixerArtifact

MASS_KG = 1.5  # example quad, PX4 SIH default SIH_MASS = 1.0 kg scaled to a typical 450 mm frame
T_MAX_N = 8.0  # per-rotor maximum thrust, N (SIH_T_MAX default 5 N; a 450 mm quad on 4S is ~8 N)
ARM_M = 0.16  # rotor arm projected on x/y, m
KM_M = 0.05  # yaw moment per thrust, m (CA_ROTOR0_KM = 0.05 in sample_px4_events.ulg)
G_MPS2 = 9.80665

# rough flight envelope per x2 feature: (mean, half-width) in the feature's units
_ENVELOPE = {
    "z_m": (3.0, 3.0), "pos_n_m": (0.0, 20.0), "pos_e_m": (0.0, 20.0), "pos_d_m": (-3.0, 3.0),
    "vel_n_mps": (0.0, 4.0), "vel_e_mps": (0.0, 4.0), "vel_d_mps": (0.0, 1.5),
    "acc_n_mps2": (0.0, 3.0), "acc_e_mps2": (0.0, 3.0), "acc_d_mps2": (0.0, 2.0),
    "roll_rad": (0.0, 0.35), "pitch_rad": (0.0, 0.35), "yaw_rad": (0.0, 3.1),
    "roll_rate_radps": (0.0, 1.5), "pitch_rate_radps": (0.0, 1.5), "yaw_rate_radps": (0.0, 1.0),
    "p_radps": (0.0, 1.5), "q_radps": (0.0, 1.5), "r_radps": (0.0, 1.0),
    "p_dot_radps2": (0.0, 15.0), "q_dot_radps2": (0.0, 15.0), "r_dot_radps2": (0.0, 8.0),
    "v_axial_mps": (0.0, 1.5), "v_trans_mps": (2.0, 2.0), "battery_v": (15.4, 1.2),
}
# quad-X allocation in the paper's form (rows: motor, cols: F_z, M_x, M_y, M_z), thrust per motor in N
_ALLOC = np.array([[0.25, -1, 1, 1], [0.25, 1, -1, 1], [0.25, 1, 1, -1], [0.25, -1, -1, -1]]) * \
    np.array([1.0, 0.25 / ARM_M, 0.25 / ARM_M, 0.25 / KM_M])


def sample_inputs(n: int, seed: int = 0, features=X2) -> tuple[np.ndarray, np.ndarray]:
    """(u (n, 4) wrench [F_z N, M_x, M_y, M_z N m], x (n, len(features))) inside the example envelope."""
    rng = np.random.default_rng(seed)
    hover = MASS_KG * G_MPS2
    u = np.column_stack([hover * rng.uniform(0.6, 1.5, n), rng.normal(0, 0.25, n), rng.normal(0, 0.25, n),
                         rng.normal(0, 0.06, n)])
    x = np.column_stack([_ENVELOPE[f][0] + _ENVELOPE[f][1] * np.clip(rng.normal(0, 0.45, n), -1, 1)
                         for f in features]) if features else np.zeros((n, 0))
    return u, x


def true_command(u: np.ndarray, x: np.ndarray, features=X2) -> np.ndarray:
    """The physics the example net approximates: w_i = sqrt(T_i / T_max), T_i = alloc(u) * effects(x)."""
    T = u @ _ALLOC.T
    if "z_m" in features:
        z = np.maximum(x[:, list(features).index("z_m")], 0.3)
        T = T * (1 - (0.12 / (4 * z)) ** 2)[:, None]  # Cheeseman-Bennett ground effect, R = 0.12 m
    if "v_trans_mps" in features:
        T = T * (1 - 0.01 * x[:, list(features).index("v_trans_mps")])[:, None]  # translational lift
    return np.sqrt(np.clip(T / T_MAX_N, 0, None))


def paper_nn_artifact(n_samples: int = 20000, seed: int = 0, hidden: int = 10, features=X2) -> MixerArtifact:
    """The paper's network shape at realistic scales; W2/b2 least-squares fitted on sampled data."""
    rng = np.random.default_rng(seed + 1)
    u, x = sample_inputs(n_samples, seed, features)
    y = true_command(u, x, features)
    mu_u, sd_u = u.mean(0), u.std(0)
    mu_x, sd_x = x.mean(0), x.std(0) + 1e-12
    A = _ALLOC / np.abs(_ALLOC).max(axis=0) * 0.8  # the quad-X sign structure at O(1) scale
    u_n, x_n = (u - mu_u) / sd_u, (x - mu_x) / sd_x
    b = rng.normal(0, 0.1, 4)
    o = u_n @ A.T + b
    nx = len(features)
    W1 = np.concatenate([rng.normal(1.2, 0.3, (hidden, 1)) * rng.choice([-1, 1], (hidden, 1)),
                         rng.normal(0, 0.3 / np.sqrt(max(nx, 1)), (hidden, nx))], axis=1)
    b1 = rng.normal(0, 0.8, hidden)
    z = np.concatenate([o.reshape(-1, 1), np.repeat(x_n, 4, axis=0)], axis=1)
    h = np.maximum(z @ W1.T + b1, 0)
    yy = y.reshape(-1)
    y_mean, y_std = float(yy.mean()), float(yy.std())
    coef, *_ = np.linalg.lstsq(np.column_stack([h, np.ones(len(h))]), (yy - y_mean) / y_std, rcond=None)
    W2, b2 = coef[:-1][None, :], coef[-1:]
    meta = {
        "kind": "nn", "n_motors": 4, "features": list(features),
        "feature_units": [FEATURES[f][0] for f in features], "activation": "relu", "hidden": [hidden],
        "normalisation": {"wrench_mean": mu_u.tolist(), "wrench_std": sd_u.tolist(),
                          "feature_mean": mu_x.tolist(), "feature_std": sd_x.tolist()},
        "output": {"scale": y_std, "offset": y_mean, "range": [0.0, 1.0], "units": "normalised ESC command"},
        "source": "px4mix.export.examples.paper_nn_artifact (synthetic, least-squares output layer)",
    }
    return MixerArtifact(meta, {"A": A, "b": b, "W1": W1, "b1": b1, "W2": W2, "b2": b2})


def baseline_artifact() -> MixerArtifact:
    """The sqrt baseline w = k0 + sqrt(relu(k1 + A u_n)) matching ``true_command`` without feature effects."""
    u, _ = sample_inputs(20000, 0, ())
    mu, sd = u.mean(0), u.std(0)
    # T_i / T_max = (ALLOC (sd u_n + mu))_i / T_max = A u_n + k1
    A = _ALLOC * sd / T_MAX_N
    k1 = _ALLOC @ mu / T_MAX_N
    meta = {
        "kind": "baseline", "n_motors": 4, "features": [], "feature_map": "none",
        "normalisation": {"wrench_mean": mu.tolist(), "wrench_std": sd.tolist(), "feature_mean": [],
                          "feature_std": []},
        "output": {"scale": 1.0, "offset": 0.0, "range": [0.0, 1.0], "units": "normalised ESC command"},
        "source": "px4mix.export.examples.baseline_artifact (exact quad-X sqrt mixer)",
    }
    return MixerArtifact(meta, {"A": A, "k0": np.zeros(4), "k1": k1})


def feature_baseline(fm: str, feats: list[str], seed: int = 0) -> tuple[MixerArtifact, np.ndarray, np.ndarray]:
    """The sqrt baseline plus a small random feature term (``fm`` 'linear' or 'quadratic', paper eq. 12/14),
    with calibration inputs (u, x) drawn from the example envelope."""
    from px4mix.models.artifact import n_phi

    art = baseline_artifact()
    u, _ = sample_inputs(20000, 3, ())
    _, x = sample_inputs(20000, 3, feats)
    meta = dict(art.meta, kind="baseline_subset" if fm == "quadratic" else "baseline_features", feature_map=fm,
                features=list(feats), feature_units=[FEATURES[f][0] for f in feats],
                normalisation=dict(art.meta["normalisation"], feature_mean=x.mean(0).tolist(),
                                   feature_std=x.std(0).tolist()))
    wf = np.random.default_rng(seed).normal(0, 0.01, (4, n_phi(len(feats), fm)))
    return MixerArtifact(meta, dict(art.weights, Wf=wf)), u, x


# rotor geometry of the example quad-X (FRD, m), consistent with _ALLOC: roll share -y, pitch share +x, yaw = spin
ROTOR_POS_FRD_M = np.column_stack([np.sign(_ALLOC[:, 2]) * ARM_M, -np.sign(_ALLOC[:, 1]) * ARM_M, np.zeros(4)])
ROTOR_AXES_FRD = np.tile([0.0, 0.0, -1.0], (4, 1))
ROTOR_KM_M = np.sign(_ALLOC[:, 3]) * KM_M
PER_MOTOR_FEATURES = X1 + ("battery_v",)  # 7 inputs: the odd count takes the DSP path's tail too


def per_motor_nn_artifact(n_samples: int = 20000, seed: int = 0, hidden: int = 10,
                          motor_inputs=("rotor_v_axial_mps", "rotor_yaw_rate_radps")) -> MixerArtifact:
    """A format-2 nn with per-motor inputs (the fit's default state inputs x1 + battery): random first layer, output
    least-squares fitted to sqrt(T_i / T_max) with a rotor-drag-like per-motor term T_i (1 - 0.05 v_axial_i), v_axial_i
    the axial speed at rotor i, which only the per-motor inputs let the shared network make."""
    features = PER_MOTOR_FEATURES
    rng = np.random.default_rng(seed + 1)
    u, x = sample_inputs(n_samples, seed, features)
    Cm = motor_input_coefficients(motor_inputs, features, ROTOR_POS_FRD_M, ROTOR_AXES_FRD, ROTOR_KM_M)
    d = np.einsum("bj,imj->bim", x, Cm)  # (N, 4, npm) physical
    T = (u @ _ALLOC.T) * (1 - 0.05 * d[:, :, 0])
    y = np.sqrt(np.clip(T / T_MAX_N, 0, None))
    mu_u, sd_u = u.mean(0), u.std(0)
    mu_x, sd_x = x.mean(0), x.std(0) + 1e-12
    dd = d.reshape(-1, d.shape[2])
    mu_d, sd_d = dd.mean(0), dd.std(0) + 1e-12
    A = _ALLOC / np.abs(_ALLOC).max(axis=0) * 0.8
    u_n, x_n, d_n = (u - mu_u) / sd_u, (x - mu_x) / sd_x, (d - mu_d) / sd_d
    b = rng.normal(0, 0.1, 4)
    o = u_n @ A.T + b
    nx, npm = len(features), len(motor_inputs)
    W1 = np.concatenate([rng.normal(1.2, 0.3, (hidden, 1)) * rng.choice([-1, 1], (hidden, 1)),
                         rng.normal(0, 0.3 / np.sqrt(nx), (hidden, nx)), rng.normal(0, 0.5, (hidden, npm))], axis=1)
    b1 = rng.normal(0, 0.8, hidden)
    z = np.concatenate([o.reshape(-1, 1), np.repeat(x_n, 4, axis=0), d_n.reshape(-1, npm)], axis=1)
    h = np.maximum(z @ W1.T + b1, 0)
    yy = y.reshape(-1)
    y_mean, y_std = float(yy.mean()), float(yy.std())
    coef, *_ = np.linalg.lstsq(np.column_stack([h, np.ones(len(h))]), (yy - y_mean) / y_std, rcond=None)
    meta = {
        "format_version": 2, "kind": "nn", "n_motors": 4, "features": list(features),
        "feature_units": [FEATURES[f][0] for f in features], "activation": "relu", "hidden": [hidden],
        "motor_inputs": list(motor_inputs),
        "normalisation": {"wrench_mean": mu_u.tolist(), "wrench_std": sd_u.tolist(), "feature_mean": mu_x.tolist(),
                          "feature_std": sd_x.tolist(), "motor_input_mean": mu_d.tolist(),
                          "motor_input_std": sd_d.tolist()},
        "output": {"scale": y_std, "offset": y_mean, "range": [0.0, 1.0], "units": "normalised ESC command"},
        "source": "px4mix.export.examples.per_motor_nn_artifact (synthetic, least-squares output layer)",
    }
    return MixerArtifact(meta, {"A": A, "b": b, "W1": W1, "b1": b1, "W2": coef[:-1][None, :], "b2": coef[-1:], "Cm": Cm})
