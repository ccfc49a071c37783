"""PX4 (and ArduPilot) thrust-curve parameters from flight data: the values, the .params snippet, the curve a
trained sqrt baseline implies.

The identification itself (lag, drag, battery, priors, intervals with model-form error) is
``px4mix.models.thrust_curve.fit_thrust_curve``. PX4's THR_MDL_FAC form rel_thrust = f x^2 + (1 - f) x
(REFERENCE.md section 3); ArduPilot's MOT_THST_EXPO has the same form.
"""

from __future__ import annotations

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.vehicle import VehicleDescription, write_qgc_params
from px4mix.models.thrust_curve import (  # noqa: F401  (re-exported: the fit's public home stays here)
    IDENTIFIED_CI_WIDTH, Estimate, ThrustCurveFit, fit_thrust_curve)


def param_values(fit: ThrustCurveFit, autopilot: str = "px4") -> dict[str, float | None]:
    """Parameter name -> value as the autopilot names it (ArduPilot: MOT_THST_EXPO, MOT_THST_HOVER);
    None when the data does not identify the curve (see ThrustCurveFit.identified)."""
    if not fit.identified:
        if autopilot == "ardupilot":
            return dict.fromkeys(("MOT_THST_EXPO", "MOT_THST_HOVER"))
        # the hover thrust (m g / sum T_max, mass-free) is often identified when the curvature is not
        h = fit.hover_thrust.value
        return {"THR_MDL_FAC": None, "MPC_THR_HOVER": None if h is None else round(h, 4)}
    f = float(np.clip(fit.thr_mdl_fac.value, 0.0, 1.0))
    if autopilot == "ardupilot":
        if fit.hover_command.value is None:
            return {"MOT_THST_EXPO": round(f, 4), "MOT_THST_HOVER": None}
        return {"MOT_THST_EXPO": round(f, 4), "MOT_THST_HOVER": round(fit.hover_command.value, 4)}
    return {"THR_MDL_FAC": round(f, 4), "MPC_THR_HOVER": round(fit.hover_thrust.value, 4)}


def write_params_snippet(path, fit: ThrustCurveFit, autopilot: str = "px4", source: str = "") -> dict[str, float]:
    """QGroundControl .params snippet with the fitted values; intervals and provenance in the comments."""
    values = param_values(fit, autopilot)
    f, h = fit.thr_mdl_fac, fit.hover_thrust
    if not fit.identified:
        raise InsufficientDataError(f"no parameter snippet written: {fit.reason}")
    values = {k: v for k, v in values.items() if v is not None}
    comments = [
        f"px4mix fit from {source or 'flight data'}: {fit.n_samples} samples, {fit.method}",
        f"thrust-curve factor {f.value:.4f} (95% CI {f.ci95[0]:.4f} .. {f.ci95[1]:.4f})",
        f"hover thrust {h.value:.4f} (95% CI {h.ci95[0]:.4f} .. {h.ci95[1]:.4f}); hover ESC command "
        f"{fit.hover_command.value:.4f}",
        "per-rotor max thrust N: " + ", ".join(f"{e.value:.3f} [{e.ci95[0]:.3f}, {e.ci95[1]:.3f}]"
                                              if e.value is not None else "null" for e in fit.t_max_n),
    ]
    write_qgc_params(path, values, comments)
    return values


def curve_from_baseline(art, vehicle: VehicleDescription) -> tuple[float, np.ndarray, np.ndarray]:
    """THR_MDL_FAC and per-rotor T_max implied by a fitted sqrt model w = k0 + sqrt(k1 + A u_n) (eq. 10).

    With x = k0 + sqrt(k0^2 + c T), k0 = -(1-f)/(2f) and c = 1/(f T_max): f_i = 1/(1 - 2 k0_i) and
    T_max_i = 1/(f_i c_i), c_i the projection of row A_i on the allocation row P_i scaled by the wrench std.
    Returns (mean f, per-rotor f, per-rotor T_max in N).
    """
    if art.kind == "nn":
        raise InsufficientDataError("curve_from_baseline needs a sqrt-baseline model, got an nn")
    P_n = vehicle.allocation_matrix() * np.asarray(art.meta["normalisation"]["wrench_std"])[None, :]
    out = art.meta["output"]
    off, sc = out.get("offset", 0.0), out.get("scale", 1.0)
    # off + sc (k0 + sqrt(k1 + A u)) = (off + sc k0) + sqrt(sc^2 k1 + sc^2 A u)
    A = art.weights["A"] * sc**2
    k0 = off + sc * art.weights["k0"]
    c = np.einsum("ij,ij->i", A, P_n) / np.einsum("ij,ij->i", P_n, P_n)
    f_i = 1.0 / (1.0 - 2.0 * k0)
    return float(f_i.mean()), f_i, 1.0 / (f_i * c)
