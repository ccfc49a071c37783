"""Motor and propeller model: thrust curve, its PX4 inverse, rotor speed and electrical power.

Thrust curve (PX4 THR_MDL_FAC f, REFERENCE.md section 3): rel_thrust = f x^2 + (1 - f) x for an ESC command x in
[0, 1]; thrust = SIH_T_MAX * rel_thrust. The rotor follows with a first-order lag (SIH_T_TAU). Rotor speed from
T = k_T omega^2: omega = omega_max sqrt(T / T_max).
"""

from __future__ import annotations

import numpy as np

AIR_DENSITY_KGPM3 = 1.225  # kg/m^3, ISA sea level
# rad/s at SIH_T_MAX; PX4 Gazebo x500 model.sdf maxRotVelocity = 1000 rad/s (no SIH equivalent exists)
DEFAULT_MAX_ROTOR_SPEED_RADPS = 1000.0


def thrust_curve(x, thr_mdl_fac: float) -> np.ndarray:
    """rel_thrust = f x^2 + (1 - f) x (x clipped to [0, 1])."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return thr_mdl_fac * x * x + (1.0 - thr_mdl_fac) * x


def linearize_thrust(u, thr_mdl_fac: float) -> np.ndarray:
    """PX4's output-driver inverse of the thrust curve (the sqrt baseline): x = -b/(2a) + sqrt(b^2/(4a^2) + u/a),
    a = THR_MDL_FAC, b = 1 - a; x = u for a = 0. ``u`` thrust-linear demand in [0, 1]."""
    u = np.minimum(np.maximum(np.asarray(u, dtype=float), 0.0), 1.0)  # np.clip without its call overhead
    a = float(thr_mdl_fac)
    if a <= 1e-9:
        return u
    b = 1.0 - a
    return -b / (2 * a) + np.sqrt(b * b / (4 * a * a) + u / a)


def hover_command(mass_kg: float, n_rotors: int, max_thrust_n: float, thr_mdl_fac: float, g_mps2: float) -> float:
    """Analytic hover ESC command: solves f x^2 + (1 - f) x = m g / (n T_max)."""
    return float(linearize_thrust(mass_kg * g_mps2 / (n_rotors * max_thrust_n), thr_mdl_fac))


def rotor_speed_radps(thrust_n, max_thrust_n: float, max_speed_radps: float) -> np.ndarray:
    return max_speed_radps * np.sqrt(np.maximum(thrust_n, 0.0) / max_thrust_n)


def electrical_power_w(thrust_n, rotor_radius_m: float, efficiency: float) -> np.ndarray:
    """Momentum-theory hover power per rotor P = T^1.5 / sqrt(2 rho A) / efficiency (W), A = pi R^2."""
    t = np.maximum(thrust_n, 0.0)
    return t * np.sqrt(t) * electrical_power_k(rotor_radius_m, efficiency)


def electrical_power_k(rotor_radius_m: float, efficiency: float) -> float:
    """The constant 1 / (sqrt(2 rho A) efficiency) of ``electrical_power_w`` (W / N^1.5)."""
    area = np.pi * rotor_radius_m ** 2
    return 1.0 / (np.sqrt(2.0 * AIR_DENSITY_KGPM3 * area) * efficiency)
