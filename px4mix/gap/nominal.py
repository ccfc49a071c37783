"""The nominal model: rigid body + rotors exactly as the vehicle description says, nothing else.

Predicts body specific force (FRD, m/s^2) and angular acceleration (FRD, rad/s^2) from ESC commands and state:
  rel_i = f u_i^2 + (1 - f) u_i                     thrust curve, f = THR_MDL_FAC (REFERENCE.md section 3)
  T_i   = T_max * lag_tau(rel_i)                    SIH_T_MAX per rotor (N), first-order lag SIH_T_TAU (s)
  f_frd = (sum_i T_i a_i + R^T(-K_dv v_ned)) / m    K_dv linear drag N/(m/s)
  w_dot = I^-1 (sum_i T_i (p_i x a_i - km_i a_i) - K_dw w - w x I w)   K_dw angular drag N m/(rad/s)
K_dv = K_dw = 0 by default: px4mix.sim's nominal plant has no drag (rotor and frame drag are effects there), so
the nominal model is that simulator configured from the description; ``with_sih_drag=True`` uses SIH_KDV/SIH_KDW.
Parameters the description only has as PX4 defaults (a real vehicle has no SIH_* params) are identified from
the log by least squares; each identification is reported with its standard error and fit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.signal import lfilter

from px4mix.sim.motors import thrust_curve
from px4mix.vehicle import VehicleDescription

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Identified:
    """One parameter identified from the log: value, standard error and the fit quality that supports it."""

    name: str
    value: float
    std: float
    method: str
    r2: float

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "std": self.std, "method": self.method, "r2": self.r2}


@dataclass(frozen=True)
class NominalModel:
    vehicle: VehicleDescription
    mass_kg: float
    inertia_kgm2: np.ndarray  # (3, 3) body FRD
    t_max_n: float  # per rotor
    thr_mdl_fac: float
    motor_tau_s: float
    drag_linear_n_per_mps: float
    drag_angular_nm_per_radps: float
    rotor_radius_m: float
    source: str
    identified: tuple[Identified, ...] = ()
    assumed: tuple[str, ...] = ()
    # per-axis gain on the thrust-to-angular-acceleration map, identified when inertia is unknown
    moment_gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    # logged specific force and angular acceleration are means over a sample interval (delta-v / delta-omega over
    # the interval, as PX4's integrated IMU data and px4mix.sim's recorder give them), so the thrust that explains
    # sample k is the mean of the lagged thrust over that interval, not its end value
    interval_average: bool = True

    @property
    def n_motors(self) -> int:
        return self.vehicle.rotor_count

    @property
    def thrust_jacobian(self) -> np.ndarray:
        """J (6, n): [specific force FRD (m/s^2); angular acceleration FRD (rad/s^2)] per newton of rotor thrust."""
        B = self.vehicle.wrench_matrix()  # rows F_up, Mx, My, Mz
        a = self.vehicle.rotor_axes_frd
        f = a.T / self.mass_kg
        wdot = np.linalg.solve(self.inertia_kgm2, B[1:]) * self.moment_gain[:, None]
        return np.vstack([f, wdot])

    def rel_thrust(self, u: np.ndarray) -> np.ndarray:
        return rel_thrust(u, self.thr_mdl_fac)

    def rotor_thrust_n(self, u: np.ndarray, dt_s: float, tau_s: float | None = None) -> np.ndarray:
        """(N, n) rotor thrust in N from ESC commands (N, n) sampled every dt_s, with the motor lag, averaged over
        each sample interval (``interval_average``), as the logged accelerations are."""
        rel = self.rel_thrust(u)
        y = self.t_max_n * first_order_lag(rel, dt_s, self.motor_tau_s if tau_s is None else tau_s)
        return interval_average(y) if self.interval_average else y

    def predict(self, thrust_n: np.ndarray, vel_ned_mps: np.ndarray, R_frd2ned: np.ndarray, w_frd_radps: np.ndarray
                ) -> np.ndarray:
        """(N, 6) predicted [specific force FRD; angular acceleration FRD] from rotor thrusts and state."""
        out = thrust_n @ self.thrust_jacobian.T
        drag_frd = np.einsum("nji,nj->ni", R_frd2ned, -self.drag_linear_n_per_mps * vel_ned_mps)
        out[:, :3] += drag_frd / self.mass_kg
        I = self.inertia_kgm2
        Iw = w_frd_radps @ I.T
        torque = -self.drag_angular_nm_per_radps * w_frd_radps - np.cross(w_frd_radps, Iw)
        out[:, 3:] += np.linalg.solve(I, torque.T).T
        return out

    def summary(self) -> dict:
        return {
            "source": self.source,
            "mass_kg": self.mass_kg,
            "t_max_n": self.t_max_n,
            "thr_mdl_fac": self.thr_mdl_fac,
            "motor_tau_s": self.motor_tau_s,
            "inertia_diag_kgm2": [float(x) for x in np.diag(self.inertia_kgm2)],
            "rotor_radius_m": self.rotor_radius_m,
            "identified": [i.as_dict() for i in self.identified],
            "assumed": list(self.assumed),
        }


def rel_thrust(u: np.ndarray, thr_mdl_fac: float) -> np.ndarray:
    """PX4 thrust curve (the simulator's own formula): relative thrust for ESC commands in [0, 1]."""
    return thrust_curve(u, thr_mdl_fac)


def first_order_lag(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """Exact zero-order-hold discretisation of y' = (x - y)/tau along axis 0, starting at y = x[0]."""
    x = np.asarray(x, dtype=float)
    if tau_s <= 0 or x.shape[0] == 0:
        return x.copy()
    alpha = 1.0 - np.exp(-dt_s / tau_s)
    zi = (1.0 - alpha) * x[:1]
    y, _ = lfilter([alpha], [1.0, -(1.0 - alpha)], x, axis=0, zi=zi)
    return y


def interval_average(y: np.ndarray) -> np.ndarray:
    """Trapezoidal mean over each sample interval along axis 0: (y[k-1] + y[k]) / 2 (y[0] kept)."""
    out = np.array(y, dtype=float)
    out[1:] = 0.5 * (out[1:] + out[:-1])
    return out


def _is_default(vehicle: VehicleDescription, key: str) -> bool:
    return str(vehicle.sources.get(key, "")).startswith("PX4 default")


def nominal_from_vehicle(vehicle: VehicleDescription, source: str, *, with_sih_drag: bool = False) -> NominalModel:
    keys = ("SIH_T_TAU", "SIH_KDV", "SIH_KDW", "rotor_radius_m") if with_sih_drag else ("SIH_T_TAU", "rotor_radius_m")
    assumed = tuple(f"{k}: {vehicle.sources[k]}" for k in keys
                    if k in vehicle.sources and ("default" in vehicle.sources[k] or "assumed" in vehicle.sources[k]))
    if not with_sih_drag:
        assumed += ("no drag in the nominal model (as px4mix.sim's nominal plant)",)
    return NominalModel(
        vehicle=vehicle,
        mass_kg=vehicle.mass_kg,
        inertia_kgm2=vehicle.inertia_matrix,
        t_max_n=vehicle.max_thrust_n,
        thr_mdl_fac=vehicle.thr_mdl_fac,
        motor_tau_s=vehicle.motor_tau_s,
        drag_linear_n_per_mps=vehicle.drag_linear_n_per_mps if with_sih_drag else 0.0,
        drag_angular_nm_per_radps=vehicle.drag_angular_nm_per_radps if with_sih_drag else 0.0,
        rotor_radius_m=vehicle.rotor_radius_m,
        source=source,
        assumed=assumed,
    )


def missing_parameters(vehicle: VehicleDescription) -> list[str]:
    """Which identifiable groups the description only has as PX4 defaults."""
    missing = []
    if _is_default(vehicle, "SIH_MASS") or _is_default(vehicle, "SIH_T_MAX"):
        missing.append("thrust_to_weight")
    if _is_default(vehicle, "THR_MDL_FAC"):
        missing.append("thrust_curve")
    if any(_is_default(vehicle, k) for k in ("SIH_IXX", "SIH_IYY", "SIH_IZZ")):
        missing.append("inertia")
    return missing


def identify_missing(model: NominalModel, u: np.ndarray, dt_s: float, meas: np.ndarray, vel_ned_mps: np.ndarray,
                     R_frd2ned: np.ndarray, w_frd: np.ndarray, ok: np.ndarray, missing: list[str]) -> NominalModel:
    """Identify the missing groups from the log (rows ``ok``): thrust-to-weight (T_max/m, i.e. hover thrust),
    THR_MDL_FAC (grid over [0, 1], needs a throttle range) and per-axis thrust-to-angular-acceleration gains
    (inertia ratios). Identified parameters absorb any constant thrust error: the caller must say so."""
    ident = list(model.identified)
    if "thrust_curve" in missing or "thrust_to_weight" in missing:
        facs = np.linspace(0.0, 1.0, 21) if "thrust_curve" in missing else np.array([model.thr_mdl_fac])
        best = None
        for fac in facs:
            m = replace(model, thr_mdl_fac=float(fac))
            T = m.rotor_thrust_n(u, dt_s)
            pred = m.predict(T, vel_ned_mps, R_frd2ned, w_frd)
            x = (T @ m.thrust_jacobian.T)[ok, 2]
            y = meas[ok, 2] - (pred[ok, 2] - x)
            if "thrust_to_weight" in missing:
                k = float(x @ y / (x @ x))
            else:
                k = 1.0
            sse = float(np.sum((y - k * x) ** 2))
            if best is None or sse < best[0]:
                best = (sse, fac, k, x, y)
        sse, fac, k, x, y = best
        sst = float(np.sum((y - y.mean()) ** 2)) or 1.0
        r2 = 1.0 - sse / sst
        sigma2 = sse / max(len(y) - 2, 1)
        if "thrust_to_weight" in missing:
            k_std = float(np.sqrt(sigma2 / (x @ x)))
            t_max = model.t_max_n * k
            ident.append(Identified("SIH_T_MAX/SIH_MASS", t_max / model.mass_kg, k_std * t_max / model.mass_kg,
                                    "least squares of body-z specific force on rotor thrust", r2))
            model = replace(model, t_max_n=t_max)
        if "thrust_curve" in missing:
            ident.append(Identified("THR_MDL_FAC", float(fac), 0.025,
                                    "grid search 0..1 in steps of 0.05 on the body-z fit (std: half a step)", r2))
            model = replace(model, thr_mdl_fac=float(fac))
    if "inertia" in missing:
        T = model.rotor_thrust_n(u, dt_s)
        J = model.thrust_jacobian
        x_all = T @ J.T
        pred = model.predict(T, vel_ned_mps, R_frd2ned, w_frd)
        gains = np.ones(3)
        for ax in range(3):
            x = x_all[ok, 3 + ax]
            y = meas[ok, 3 + ax] - (pred[ok, 3 + ax] - x)
            xx = float(x @ x)
            if xx <= 0:
                continue
            g = float(x @ y / xx)
            res = y - g * x
            sst = float(np.sum((y - y.mean()) ** 2)) or 1.0
            r2 = 1.0 - float(res @ res) / sst
            std = float(np.sqrt(float(res @ res) / max(len(y) - 1, 1) / xx))
            if g > 0 and r2 > 0.05:
                gains[ax] = g
                ident.append(Identified(f"thrust-to-angular-acceleration gain {'xyz'[ax]} (1/inertia ratio)", g, std,
                                        "least squares of angular acceleration on rotor moments", r2))
            else:
                log.info("inertia axis %s not identifiable from this log (r2 %.2f)", "xyz"[ax], r2)
        model = replace(model, moment_gain=gains)
    return replace(model, identified=tuple(ident))
