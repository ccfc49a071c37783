"""Wind: a constant mean plus Dryden-type gusts, acting on the vehicle only through air-relative velocity.

Gusts use the first-order Dryden shaping filter on each axis, H(s) = sigma sqrt(2 L / (pi V)) / (1 + (L / V) s)
(MIL-F-8785C longitudinal form, used for all three axes here), discretised exactly as an Ornstein-Uhlenbeck
process: g[k+1] = a g[k] + sigma sqrt(1 - a^2) n[k], a = exp(-V dt / L), with V the mean wind speed (>= 1 m/s).
"""

from __future__ import annotations

import numpy as np


def mean_wind_ned(speed_mps, heading_deg, down_mps) -> np.ndarray:
    h = np.radians(heading_deg)
    return np.stack([speed_mps * np.cos(h), speed_mps * np.sin(h), np.asarray(down_mps, dtype=float) + 0 * h], axis=-1)


def gust_coefficients(speed_mps, length_m, sigma_mps, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with g[k+1] = a g[k] + b n[k]; stationary standard deviation sigma."""
    v = np.maximum(np.asarray(speed_mps, dtype=float), 1.0)
    a = np.exp(-v * dt_s / np.asarray(length_m, dtype=float))
    return a, np.asarray(sigma_mps, dtype=float) * np.sqrt(1.0 - a * a)
