"""The nominal model: rigid body + rotors exactly as the vehicle description says, nothing else.

Predicts body specific force (FRD, m/s^2) and angular acceleration (FRD, rad/s^2) from ESC commands and state:
  rel_i = f u_i^2 + (1 - f) u_i                     thrust curve, f = THR_MDL_FAC (REFERENCE.md section 3)
  T_i   = T_max * lag_tau(rel_i)                    SIH_T_MAX per rotor (N), first-order lag SIH_T_TAU (s)
  f_frd = (sum_i T_i a_i + R^T(-K_dv v_ned)) / m    K_dv linear drag N/(m/s)
  w_dot = I^-1 (sum_i T_i (p_i x a_i - km_i a_i) - K_dw w - w x I w)   K_dw angular drag N m/(rad/s)
Which parameters describe the physics depends on where the log comes from (``classify_physics``, px4mix.sih's
rule, which fit follows too):
- PX4 SIH / SIH-as-HITL (SIH airframe, SYS_HITL = 2, or SIH_* changed from PX4's defaults): every SIH_* value is
  the simulated vehicle, SIH_KDV/SIH_KDW included;
- px4mix.sim (and px4mix.gap.synthetic, and any SIH_* without a flight controller's SYS_AUTOSTART, as px4mix.sim's
  tlogs have them): SIH_* as logged, but its nominal plant has no drag (rotor and frame drag are effects there),
  so K_dv = K_dw = 0;
- a vehicle description given with --vehicle: as written; a drag at PX4's default counts as not given;
- a real vehicle: SIH_* (absent, or PX4 defaults) describe nothing. Thrust-to-weight, inertia gains and a linear
  body drag (a nuisance term, always present on real vehicles: reported, never called an effect) are identified
  from the log, or once across several flights of the vehicle (``identify_missing_multi``), so gap sizes of one
  vehicle's flights are comparable.
Each identification is reported with its standard error and fit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from px4mix.filters import first_order_lag
from px4mix.sim.motors import thrust_curve
from px4mix.sih import (  # noqa: F401  (re-exported: gap callers import them from here)
    PX4MIX_FORMATS, SIH_AIRFRAMES, SIH_KEYS, PhysicsSource, is_px4mix_sim, sih_physics)
from px4mix.vehicle import PX4_DEFAULTS, VehicleDescription

log = logging.getLogger(__name__)


def classify_physics(params: dict, hardware: str | None = None, source_format: str | None = None,
                     version: str | None = None) -> tuple[PhysicsSource, str]:
    """Whether the log's SIH_* parameters describe the vehicle that flew, and why: px4mix.sih's rule, the one
    VehicleDescription.stated / drag_stated (fit) follow too."""
    return sih_physics(params, hardware, source_format, version)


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
    physics: PhysicsSource = PhysicsSource.DESCRIPTION
    physics_reason: str = ""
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

    def rotor_thrust_n(self, u: np.ndarray, dt_s: float, tau_s: float | None = None, *,
                       lag_on_speed: bool = False) -> np.ndarray:
        """(N, n) rotor thrust in N from ESC commands (N, n) sampled every dt_s, with the motor lag, averaged over
        each sample interval (``interval_average``), as the logged accelerations are. The lag acts on the thrust
        (PX4 SIH's SIH_T_TAU), or with ``lag_on_speed`` on the rotor speed, thrust ~ speed^2 (a motor's
        mechanical time constant, RotorPy's tau_m): the same for small steps, but when the commands swing the
        speed lag loses mean thrust (mean of w^2 over the lagged, smaller swing)."""
        rel = self.rel_thrust(u)
        tau = self.motor_tau_s if tau_s is None else tau_s
        if lag_on_speed:
            y = self.t_max_n * first_order_lag(np.sqrt(np.clip(rel, 0.0, None)), dt_s, tau) ** 2
        else:
            y = self.t_max_n * first_order_lag(rel, dt_s, tau)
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
            "drag_linear_n_per_mps": self.drag_linear_n_per_mps,
            "drag_angular_nm_per_radps": self.drag_angular_nm_per_radps,
            "physics": self.physics.value,
            "physics_reason": self.physics_reason,
            "identified": [i.as_dict() for i in self.identified],
            "nuisance": [i.as_dict() for i in self.identified if i.name.startswith(NUISANCE_PREFIX)],
            "assumed": list(self.assumed),
        }


NUISANCE_PREFIX = "nuisance: "
DRAG_NAME = NUISANCE_PREFIX + "linear body drag K_dv/SIH_MASS (1/s)"
ANGULAR_DRAG_NAME = NUISANCE_PREFIX + "angular drag K_dw (N m/(rad/s), for the inertia in use)"


def rel_thrust(u: np.ndarray, thr_mdl_fac: float) -> np.ndarray:
    """PX4 thrust curve (the simulator's own formula): relative thrust for ESC commands in [0, 1]."""
    return thrust_curve(u, thr_mdl_fac)


def interval_average(y: np.ndarray) -> np.ndarray:
    """Trapezoidal mean over each sample interval along axis 0: (y[k-1] + y[k]) / 2 (y[0] kept)."""
    out = np.array(y, dtype=float)
    out[1:] = 0.5 * (out[1:] + out[:-1])
    return out


def _is_default(vehicle: VehicleDescription, key: str) -> bool:
    return str(vehicle.sources.get(key, "")).startswith("PX4 default")


def nominal_from_vehicle(vehicle: VehicleDescription, source: str, *, with_sih_drag: bool = False) -> NominalModel:
    keys = ("SIH_T_TAU", "SIH_KDV", "rotor_radius_m") if with_sih_drag else ("SIH_T_TAU", "rotor_radius_m")
    assumed = tuple(f"{k}: {vehicle.sources[k]}" for k in keys
                    if k in vehicle.sources and ("default" in vehicle.sources[k] or "assumed" in vehicle.sources[k]))
    if with_sih_drag and _is_default(vehicle, "SIH_KDW"):
        assumed += ("no angular drag: SIH_KDW not given",)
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
        # an angular drag the log does not give (PX4 default standing in) is not assumed: 0
        drag_angular_nm_per_radps=vehicle.drag_angular_nm_per_radps if with_sih_drag and not _is_default(
            vehicle, "SIH_KDW") else 0.0,
        rotor_radius_m=vehicle.rotor_radius_m,
        source=source,
        assumed=assumed,
    )


def sih_geometry(vehicle: VehicleDescription) -> tuple[VehicleDescription, str]:
    """PX4 SIH's quad-X physics takes its arms from SIH_L_PITCH/SIH_L_ROLL and the reaction torque from
    SIH_Q_MAX/SIH_T_MAX, whatever CA_ROTOR* (the controller's allocation) says; CA_ROTOR* keep the order and
    spin directions. Other frames, or a quad whose CA_ROTOR* is not an X, are returned unchanged."""
    p = vehicle.params
    pos = vehicle.rotor_positions_frd_m
    if vehicle.rotor_count != 4 or not all(k in p for k in ("SIH_L_PITCH", "SIH_L_ROLL", "SIH_Q_MAX", "SIH_T_MAX")) \
            or np.any(np.abs(pos[:, :2]) < 1e-6):
        return vehicle, ""
    lx, ly, km = float(p["SIH_L_PITCH"]), float(p["SIH_L_ROLL"]), float(p["SIH_Q_MAX"]) / float(p["SIH_T_MAX"])
    rotors = tuple(replace(r, position_frd_m=(float(np.sign(r.position_frd_m[0])) * lx,
                                              float(np.sign(r.position_frd_m[1])) * ly, r.position_frd_m[2]),
                           km=float(np.sign(r.km) or 1.0) * km) for r in vehicle.rotors)
    if all(np.allclose(a.position_frd_m, b.position_frd_m) and np.isclose(a.km, b.km)
           for a, b in zip(rotors, vehicle.rotors)):
        return vehicle, ""
    sources = dict(vehicle.sources)
    sources["rotors"] = "SIH_L_PITCH/SIH_L_ROLL/SIH_Q_MAX (PX4 SIH's quad-X physics); order and spin from CA_ROTOR*"
    return replace(vehicle, rotors=rotors, sources=sources), (
        f"rotor geometry from SIH_L_PITCH {lx:g} m, SIH_L_ROLL {ly:g} m, SIH_Q_MAX/SIH_T_MAX {km:.3g} m "
        f"(the simulated physics), not CA_ROTOR* (the allocation)")


def nominal_for(vehicle: VehicleDescription, source: str, physics: PhysicsSource, reason: str = ""
                ) -> tuple[NominalModel, list[str]]:
    """The nominal model and the groups to identify, by where the parameters come from (module docstring)."""
    if physics == PhysicsSource.PX4_SIH:
        vehicle, note = sih_geometry(vehicle)
        reason = f"{reason}; {note}" if note else reason
        model = nominal_from_vehicle(vehicle, source, with_sih_drag=True)
        missing = missing_parameters(vehicle)
        if _is_default(vehicle, "SIH_KDV"):
            missing.append("drag")
        if _is_default(vehicle, "SIH_KDW"):
            missing.append("angular_drag")
    elif physics == PhysicsSource.PX4MIX_SIM:
        model = nominal_from_vehicle(vehicle, source)
        missing = missing_parameters(vehicle)
    elif physics == PhysicsSource.DESCRIPTION:
        given = not _is_default(vehicle, "SIH_KDV") and vehicle.drag_linear_n_per_mps != PX4_DEFAULTS["SIH_KDV"]
        model = nominal_from_vehicle(vehicle, source, with_sih_drag=given)
        missing = missing_parameters(vehicle) + ([] if given else ["drag", "angular_drag"])
    else:
        model = nominal_from_vehicle(vehicle, source)
        missing = ["thrust_to_weight", "inertia", "drag", "angular_drag"]
        if _is_default(vehicle, "THR_MDL_FAC"):
            missing.insert(1, "thrust_curve")
    assumed = tuple(a for a in model.assumed if not a.startswith("no drag")) if "drag" in missing else model.assumed
    if physics == PhysicsSource.PX4MIX_SIM:
        assumed = tuple(a.replace("(as px4mix.sim's nominal plant)", "(px4mix.sim's nominal plant has none)")
                        for a in assumed)
    return replace(model, physics=physics, physics_reason=reason, assumed=assumed), missing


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


@dataclass
class IdentSet:
    """One flight's rows for identification: ESC commands, low-pass, measured channels and state."""

    u: np.ndarray
    dt_s: float
    meas: np.ndarray  # (N, 6), already low-passed like ``lowpass``
    vel_ned_mps: np.ndarray
    R_frd2ned: np.ndarray
    w_frd: np.ndarray
    ok: np.ndarray
    lowpass: object = None  # callable (N, k) -> (N, k); identity if None
    interval_means: bool = False  # rows are interval means: angular dynamics (inertia) not identifiable
    horizontal_velocity: bool = True
    channel_ok: np.ndarray | None = None

    def lp(self, x: np.ndarray) -> np.ndarray:
        return x if self.lowpass is None else self.lowpass(x)

    @classmethod
    def from_data(cls, data) -> "IdentSet":
        """From a px4mix.gap.residuals.GapData."""
        return cls(data.u, data.dt_s, data.lowpass(data.meas), data.vel_ned_mps, data.R_frd2ned, data.w_frd_radps,
                   data.ok, data.lowpass, data.mode.value == "averaged", data.horizontal_velocity_known,
                   data.channel_ok)


def identify_missing(model: NominalModel, u: np.ndarray, dt_s: float, meas: np.ndarray, vel_ned_mps: np.ndarray,
                     R_frd2ned: np.ndarray, w_frd: np.ndarray, ok: np.ndarray, missing: list[str]) -> NominalModel:
    """One flight, arrays as in ``IdentSet`` (``meas`` low-passed, regressors used as they are)."""
    return identify_missing_multi(model, [IdentSet(u, dt_s, meas, vel_ned_mps, R_frd2ned, w_frd, ok)], missing)


def _fit1(x: np.ndarray, y: np.ndarray, n_fit: int = 1) -> tuple[float, float, float]:
    """Least squares y ~ k x through the origin: (k, std, r2 about the mean of y)."""
    xx = float(x @ x)
    if xx <= 0:
        return 0.0, float("inf"), 0.0
    k = float(x @ y) / xx
    res = y - k * x
    sse = float(res @ res)
    sst = float(np.sum((y - y.mean()) ** 2)) or 1.0
    return k, float(np.sqrt(sse / max(len(y) - n_fit, 1) / xx)), 1.0 - sse / sst


def identify_missing_multi(model: NominalModel, sets: list[IdentSet], missing: list[str]) -> NominalModel:
    """Identify the missing groups once from all ``sets`` (one vehicle's flights, rows ``ok``):
    - drag: a linear body drag K_dv/m on the body x/y specific force (jointly with a constant north/east force,
      so a steady wind does not leak into it; that force is left to the effect library), K_dv >= 0;
    - thrust_to_weight (T_max/m, i.e. hover thrust) and thrust_curve (THR_MDL_FAC, grid over [0, 1]) on body z;
    - inertia: per-axis thrust-to-angular-acceleration gains (not from interval means: they hold no dynamics);
    - angular_drag: an isotropic angular damping K_dw (SIH_KDW's term), K_dw >= 0, after the inertia gains.
    Identified parameters absorb any constant thrust error: the caller must say so."""
    ident = list(model.identified)
    if "drag" in missing:
        X, Y = [], []
        for d in sets:
            if not d.horizontal_velocity:
                continue
            m0 = replace(model, drag_linear_n_per_mps=0.0)
            pred = m0.predict(m0.rotor_thrust_n(d.u, d.dt_s), d.vel_ned_mps, d.R_frd2ned, d.w_frd)
            vb = np.einsum("nji,nj->ni", d.R_frd2ned, d.vel_ned_mps)
            cols = [-vb, d.R_frd2ned[:, 0, :], d.R_frd2ned[:, 1, :]]  # drag, north force, east force (body axes)
            ok = d.ok
            X.append(np.stack([d.lp(c)[ok, :2].ravel() for c in cols], axis=1))
            Y.append((d.meas - d.lp(pred))[ok, :2].ravel())
        if X:
            X, Y = np.vstack(X), np.concatenate(Y)
            G = X.T @ X
            th = np.linalg.lstsq(X, Y, rcond=None)[0]  # a hover without horizontal motion leaves G singular
            k = max(float(th[0]), 0.0)
            res = Y - X @ th
            sse = float(res @ res)
            std = float(np.sqrt(sse / max(len(Y) - 3, 1) * max(np.linalg.pinv(G)[0, 0], 0.0)))
            sst = float(np.sum((Y - Y.mean()) ** 2)) or 1.0
            ident.append(Identified(DRAG_NAME, k, std, "least squares of body x/y specific force on -v_body, with "
                                    "a constant north/east force (left to the effects); a nuisance term of the "
                                    "nominal model, never an effect", 1.0 - sse / sst))
            model = replace(model, drag_linear_n_per_mps=k * model.mass_kg)
        else:
            model = replace(model, drag_linear_n_per_mps=0.0,
                            assumed=model.assumed + ("no drag: horizontal velocity not logged, drag not identified",))
    if "thrust_curve" in missing or "thrust_to_weight" in missing:
        facs = np.linspace(0.0, 1.0, 21) if "thrust_curve" in missing else np.array([model.thr_mdl_fac])
        best = None
        for fac in facs:
            m = replace(model, thr_mdl_fac=float(fac))
            xs, ys = [], []
            for d in sets:
                T = m.rotor_thrust_n(d.u, d.dt_s)
                pred = d.lp(m.predict(T, d.vel_ned_mps, d.R_frd2ned, d.w_frd))
                x = d.lp(T @ m.thrust_jacobian.T)
                xs.append(x[d.ok, 2])
                ys.append(d.meas[d.ok, 2] - (pred[d.ok, 2] - x[d.ok, 2]))
            x, y = np.concatenate(xs), np.concatenate(ys)
            k = float(x @ y / (x @ x)) if "thrust_to_weight" in missing else 1.0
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
        dyn = [d for d in sets if not d.interval_means]
        if not dyn:
            model = replace(model, assumed=model.assumed + (
                "inertia: PX4 defaults, not identifiable from interval means (no angular dynamics at this rate); "
                "the quasi-static moment balance the effects are tested on does not depend on it",))
        else:
            gains = np.ones(3)
            parts, kept = [], []
            for d in dyn:
                T = model.rotor_thrust_n(d.u, d.dt_s)
                x_all = d.lp(T @ model.thrust_jacobian.T)
                pred = d.lp(model.predict(T, d.vel_ned_mps, d.R_frd2ned, d.w_frd))
                parts.append((x_all[d.ok], d.meas[d.ok] - (pred[d.ok] - x_all[d.ok])))
            for ax in range(3):
                x = np.concatenate([p[0][:, 3 + ax] for p in parts])
                y = np.concatenate([p[1][:, 3 + ax] for p in parts])
                g, std, r2 = _fit1(x, y)
                if g > 0 and r2 > 0.05:
                    gains[ax] = g
                    ident.append(Identified(f"thrust-to-angular-acceleration gain {'xyz'[ax]} (1/inertia ratio)", g,
                                            std, "least squares of angular acceleration on rotor moments", r2))
                else:  # detail for the nominal's notes, not a line every `inspect` user reads
                    log.debug("inertia axis %s not identifiable from this log (r2 %.2f)", "xyz"[ax], r2)
                    kept.append(f"{'xyz'[ax]} (r2 {r2:.2f})")
            model = replace(model, moment_gain=gains)
            if kept:
                model = replace(model, assumed=model.assumed + (
                    "inertia: PX4 defaults kept on axis " + ", ".join(kept) + ": not identifiable from this log",))
    if "angular_drag" in missing and not any(not d.interval_means for d in sets):
        model = replace(model, drag_angular_nm_per_radps=0.0, assumed=model.assumed + (
            "no angular drag: not identifiable from interval means (the mean body rate is ~0)",))
    elif "angular_drag" in missing:
        X, Y = [], []
        for d in (d for d in sets if not d.interval_means):
            m0 = replace(model, drag_angular_nm_per_radps=0.0)
            pred = d.lp(m0.predict(m0.rotor_thrust_n(d.u, d.dt_s), d.vel_ned_mps, d.R_frd2ned, d.w_frd))
            x = d.lp(-d.w_frd @ np.linalg.inv(model.inertia_kgm2).T)
            X.append(x[d.ok].ravel())
            Y.append((d.meas - pred)[d.ok, 3:].ravel())
        x, y = np.concatenate(X), np.concatenate(Y)
        k, std, r2 = _fit1(x, y)
        k = max(k, 0.0)
        ident.append(Identified(ANGULAR_DRAG_NAME, k, std, "least squares of angular acceleration on -I^-1 omega "
                                "(isotropic); a nuisance term of the nominal model, never an effect", r2))
        model = replace(model, drag_angular_nm_per_radps=k)
    return replace(model, identified=tuple(ident))
