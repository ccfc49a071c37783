"""Mixer input features (paper "Learning a Low-Level Motor Controller for UAVs", eq. 6, 12, 14), by name.

The same function serves offline fitting (state arrays built from a FlightLog) and online mixing (a MixerState
in the simulator or the MAVLink vehicle), so a model sees identical features in both places.

State arrays: dict of (N, k) arrays keyed by ``px4mix.mixing.STATE_FIELDS``.
"""

from __future__ import annotations

import numpy as np

from px4mix.errors import ConfigError
from px4mix.frames import R_frd2ned_from_quat


def _axis_up_ned(s: dict[str, np.ndarray]) -> np.ndarray:
    """Thrust axis (-z of FRD) expressed in NED, (N, 3)."""
    return -R_frd2ned_from_quat(s["q_wxyz"])[..., :, 2]


def axial_velocity_mps(s: dict[str, np.ndarray]) -> np.ndarray:
    """V_a = r_dot . z_B (eq. 6) with z_B the thrust axis (up): > 0 when climbing along the thrust axis."""
    return np.einsum("ij,ij->i", s["velocity_ned_mps"], _axis_up_ned(s))


def transverse_velocity_mps(s: dict[str, np.ndarray]) -> np.ndarray:
    """V_t = || r_dot - V_a z_B || (eq. 6)."""
    v = s["velocity_ned_mps"]
    a = _axis_up_ned(s)
    va = np.einsum("ij,ij->i", v, a)
    return np.linalg.norm(v - va[:, None] * a, axis=1)


def _col(key: str, j: int):
    return lambda s: s[key][:, j]


FEATURES: dict[str, tuple[str, callable]] = {
    "z_m": ("m", lambda s: s["height_agl_m"][:, 0]),
    "pos_n_m": ("m", _col("position_ned_m", 0)),
    "pos_e_m": ("m", _col("position_ned_m", 1)),
    "pos_d_m": ("m", _col("position_ned_m", 2)),
    "vel_n_mps": ("m/s", _col("velocity_ned_mps", 0)),
    "vel_e_mps": ("m/s", _col("velocity_ned_mps", 1)),
    "vel_d_mps": ("m/s", _col("velocity_ned_mps", 2)),
    "acc_n_mps2": ("m/s^2", _col("acceleration_ned_mps2", 0)),
    "acc_e_mps2": ("m/s^2", _col("acceleration_ned_mps2", 1)),
    "acc_d_mps2": ("m/s^2", _col("acceleration_ned_mps2", 2)),
    "roll_rad": ("rad", _col("euler_rad", 0)),
    "pitch_rad": ("rad", _col("euler_rad", 1)),
    "yaw_rad": ("rad", _col("euler_rad", 2)),
    "roll_rate_radps": ("rad/s", _col("euler_rate_radps", 0)),
    "pitch_rate_radps": ("rad/s", _col("euler_rate_radps", 1)),
    "yaw_rate_radps": ("rad/s", _col("euler_rate_radps", 2)),
    "p_radps": ("rad/s", _col("angular_velocity_frd_radps", 0)),
    "q_radps": ("rad/s", _col("angular_velocity_frd_radps", 1)),
    "r_radps": ("rad/s", _col("angular_velocity_frd_radps", 2)),
    "p_dot_radps2": ("rad/s^2", _col("angular_acceleration_frd_radps2", 0)),
    "q_dot_radps2": ("rad/s^2", _col("angular_acceleration_frd_radps2", 1)),
    "r_dot_radps2": ("rad/s^2", _col("angular_acceleration_frd_radps2", 2)),
    "v_axial_mps": ("m/s", axial_velocity_mps),
    "v_trans_mps": ("m/s", transverse_velocity_mps),
    "battery_v": ("V", lambda s: s["battery_voltage_v"][:, 0]),
}

# x1 (eq. 12): z, V_a, V_t, omega. Quadratic expansion is applied by the model (artifact feature_map).
X1 = ("z_m", "v_axial_mps", "v_trans_mps", "p_radps", "q_radps", "r_radps")
# x2 (eq. 14): z, r, r_dot, r_ddot, phi, theta, psi, phi_dot, theta_dot, psi_dot, omega, omega_dot, V_a, V_t.
X2 = (
    "z_m", "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps", "acc_n_mps2", "acc_e_mps2",
    "acc_d_mps2", "roll_rad", "pitch_rad", "yaw_rad", "roll_rate_radps", "pitch_rate_radps", "yaw_rate_radps",
    "p_radps", "q_radps", "r_radps", "p_dot_radps2", "q_dot_radps2", "r_dot_radps2", "v_axial_mps", "v_trans_mps",
)
FEATURE_SETS = {"none": (), "x1": X1, "x1_battery": X1 + ("battery_v",), "x2": X2, "x2_battery": X2 + ("battery_v",)}


def feature_units(names) -> list[str]:
    return [FEATURES[n][0] for n in names]


def compute_features(names, state: dict[str, np.ndarray]) -> np.ndarray:
    """Feature matrix (N, len(names)) from state arrays; unknown names fail with the list of known ones."""
    unknown = [n for n in names if n not in FEATURES]
    if unknown:
        raise ConfigError(f"unknown features {unknown}; known: {', '.join(FEATURES)}")
    if not names:
        n = next(iter(state.values())).shape[0] if state else 0
        return np.zeros((n, 0))
    return np.stack([np.asarray(FEATURES[n][1](state), dtype=float) for n in names], axis=1)


# --- per-motor inputs (issue 12) ---------------------------------------------------------------------------------
# The paper's network is one MLP shared by all motors on [o_i, x]: for one state it gives every motor the same
# correction, so it cannot make the per-motor, rate-dependent corrections of rotor drag (a rotor's drag depends on
# its own air velocity v + omega x r_i). A per-motor input is what rotor i sees of the vehicle's motion, fed to the
# shared MLP beside o_i. Each is a fixed linear function of the state features (its coefficients come from the
# vehicle's rotor geometry), so no new signal is logged and the exporter folds it into per-motor first-layer
# weights (``px4mix.models.artifact.first_layer_per_motor``).
MOTOR_INPUTS: dict[str, tuple[str, str]] = {
    "rotor_v_axial_mps": ("m/s", "velocity of rotor i's hub along its thrust axis, v_axial + omega . (r_i x a_i) "
                                 "(r_i rotor position FRD, a_i thrust direction; v_axial taken along the body's "
                                 "thrust axis, exact for untilted rotors)"),
    "rotor_yaw_rate_radps": ("rad/s", "body yaw rate r signed by rotor i's spin direction sign(km_i): the rotor "
                                      "drag moment about z acts through each rotor's yaw share"),
}
MOTOR_INPUT_SETS = {"none": (), "rotor": ("rotor_v_axial_mps", "rotor_yaw_rate_radps"),
                    "rotor_v_axial": ("rotor_v_axial_mps",)}
MOTOR_INPUT_NEEDS = {"rotor_v_axial_mps": ("v_axial_mps", "p_radps", "q_radps", "r_radps"),
                      "rotor_yaw_rate_radps": ("r_radps",)}


def motor_input_coefficients(names, features, rotor_positions_frd_m, rotor_axes_frd, km_m) -> np.ndarray:
    """C (n_motors, len(names), len(features)): per-motor input m of motor i = C[i, m] . x (physical units).
    Fails (ConfigError) when a per-motor input needs a state feature the model does not have."""
    names, features = list(names), list(features)
    unknown = [n for n in names if n not in MOTOR_INPUTS]
    if unknown:
        raise ConfigError(f"unknown per-motor inputs {unknown}; known: {', '.join(MOTOR_INPUTS)}")
    for n in names:
        lacking = [f for f in MOTOR_INPUT_NEEDS[n] if f not in features]
        if lacking:
            raise ConfigError(f"per-motor input {n} needs the features {lacking} among the model's inputs")
    r = np.asarray(rotor_positions_frd_m, dtype=float).reshape(-1, 3)
    a = np.asarray(rotor_axes_frd, dtype=float).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    km = np.asarray(km_m, dtype=float).reshape(-1)
    C = np.zeros((len(r), len(names), len(features)))
    col = {f: j for j, f in enumerate(features)}
    lever = np.cross(r, a)  # omega . (r x a) = (omega x r) . a
    for m, n in enumerate(names):
        if n == "rotor_v_axial_mps":
            C[:, m, col["v_axial_mps"]] = 1.0
            for k, f in enumerate(("p_radps", "q_radps", "r_radps")):
                C[:, m, col[f]] = lever[:, k]
        elif n == "rotor_yaw_rate_radps":
            C[:, m, col["r_radps"]] = np.sign(km)
    return C
