"""Battery: open-circuit voltage vs state of charge, internal-resistance sag, current from motor power.

V = n OCV(SOC) - n R_cell I with I = P / V (P electrical power drawn by the motors), solved exactly:
V = (Voc + sqrt(Voc^2 - 4 R P)) / 2. SOC falls by I dt / capacity. Thrust at a fixed ESC command scales as
(V / V_ref)^k, V_ref = n BAT1_V_CHARGED and k = 1 (REFERENCE.md section 6: "thrust at fixed command ~ V/V_ref",
which is what PX4's battery compensation, scale = V_charged / V_cell, undoes).
"""

from __future__ import annotations

import numpy as np

# Typical LiPo cell open-circuit voltage (V) vs state of charge, from commonly published resting-voltage tables
# for RC LiPo cells (e.g. the curve used by PX4's battery estimation docs: 4.2 V full, ~3.3 V at 0 %).
OCV_SOC = np.array([0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00])
OCV_CELL_V = np.array([3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.98, 4.06, 4.20])


def ocv_cell_v(soc) -> np.ndarray:
    return np.interp(np.minimum(np.maximum(soc, 0.0), 1.0), OCV_SOC, OCV_CELL_V)  # clip, minus its call overhead


def terminal_voltage_v(v_ocv_v, r_ohm, power_w) -> np.ndarray:
    """Terminal voltage with load power P through internal resistance R: V = Voc - R I, I = P / V.
    Beyond the maximum power point (Voc^2 < 4 R P) the voltage is held at Voc / 2."""
    disc = np.maximum(np.square(v_ocv_v) - 4.0 * np.multiply(r_ohm, power_w), 0.0)
    return 0.5 * (v_ocv_v + np.sqrt(disc))


def current_a(power_w, voltage_v) -> np.ndarray:
    return np.asarray(power_w) / np.maximum(voltage_v, 1e-3)
