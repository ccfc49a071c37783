"""Vehicle description in PX4 parameter names: geometry, mass properties, motors, battery.

Built from a ULog's parameters, a QGroundControl ``.params`` file, a TOML file or a named preset. Every field
records where its value came from (``sources``), so a default never passes silently for a measurement.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from px4mix.errors import ConfigError
from px4mix.params_file import read_qgc_params, read_text, write_qgc_params  # noqa: F401  (re-exported)
from px4mix.sih import SIH_DEFAULTS, PhysicsSource, sih_describes, sih_physics

# PX4 defaults (SIH_*: px4mix.sih; battery and control allocation params).
PX4_DEFAULTS: dict[str, float] = {
    **SIH_DEFAULTS,
    "THR_MDL_FAC": 0.0,
    "MPC_THR_HOVER": 0.5,
    "MC_AIRMODE": 0,
    "MC_BAT_SCALE_EN": 0,
    "BAT1_N_CELLS": 4,
    "BAT1_V_CHARGED": 4.05,  # V per cell
    "BAT1_V_EMPTY": 3.6,  # V per cell
    "BAT1_R_INTERNAL": 0.005,  # ohm per cell (PX4 default -1 = estimate; this is the value used when unknown)
    "BAT1_CAPACITY": 5000.0,  # mAh
}


@dataclass(frozen=True)
class Rotor:
    """One rotor, as PX4's CA_ROTORn_* describe it."""

    position_frd_m: tuple[float, float, float]
    axis_frd: tuple[float, float, float] = (0.0, 0.0, -1.0)  # thrust direction; -z is up
    ct: float = 6.5  # CA_ROTORn_CT: thrust at full command, N (PX4's normalised effectiveness scale)
    km: float = 0.05  # CA_ROTORn_KM: reaction moment / thrust, m; > 0 for a CCW rotor

    @property
    def spin(self) -> int:
        """+1 CCW seen from above (reaction torque yaws the body clockwise, +z FRD), -1 CW."""
        return 1 if self.km >= 0 else -1


@dataclass(frozen=True)
class Battery:
    n_cells: int  # BAT1_N_CELLS
    v_charged_cell_v: float  # BAT1_V_CHARGED
    v_empty_cell_v: float  # BAT1_V_EMPTY
    r_internal_cell_ohm: float  # BAT1_R_INTERNAL (per cell here)
    capacity_mah: float  # BAT1_CAPACITY

    @property
    def v_full_v(self) -> float:
        return self.n_cells * self.v_charged_cell_v

    @property
    def v_empty_v(self) -> float:
        return self.n_cells * self.v_empty_cell_v

    @property
    def r_internal_ohm(self) -> float:
        return self.n_cells * self.r_internal_cell_ohm


@dataclass(frozen=True)
class VehicleDescription:
    name: str
    rotors: tuple[Rotor, ...]
    mass_kg: float  # SIH_MASS
    inertia_kgm2: tuple[float, float, float, float, float, float]  # Ixx, Iyy, Izz, Ixy, Ixz, Iyz (SIH_I*)
    max_thrust_n: float  # SIH_T_MAX, per rotor
    max_torque_nm: float  # SIH_Q_MAX, per rotor
    motor_tau_s: float  # SIH_T_TAU
    thr_mdl_fac: float  # THR_MDL_FAC
    hover_thrust: float  # MPC_THR_HOVER (normalised collective)
    drag_linear_n_per_mps: float  # SIH_KDV
    drag_angular_nm_per_radps: float  # SIH_KDW
    rotor_radius_m: float  # not a PX4 parameter: from the preset, TOML [extra] or assumed
    airmode: int  # MC_AIRMODE
    bat_scale_enabled: bool  # MC_BAT_SCALE_EN
    battery: Battery
    sources: Mapping[str, str] = field(default_factory=dict)
    params: Mapping[str, float] = field(default_factory=dict)

    @property
    def rotor_count(self) -> int:
        return len(self.rotors)

    @property
    def inertia_matrix(self) -> np.ndarray:
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia_kgm2
        return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])

    @property
    def rotor_positions_frd_m(self) -> np.ndarray:
        return np.array([r.position_frd_m for r in self.rotors])

    @property
    def rotor_axes_frd(self) -> np.ndarray:
        a = np.array([r.axis_frd for r in self.rotors], dtype=float)
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    @property
    def km_m(self) -> np.ndarray:
        return np.array([r.km for r in self.rotors])

    def wrench_matrix(self) -> np.ndarray:
        """B (4, n): [F_up, M_x, M_y, M_z] (N, N m, body FRD) = B @ T, T per-rotor thrust in N.

        Moment of rotor i (REFERENCE.md section 3): p_i x (T_i a_i) - km_i T_i a_i; F_up = -sum T_i a_i,z.
        """
        p = self.rotor_positions_frd_m
        a = self.rotor_axes_frd
        moment = np.cross(p, a) - self.km_m[:, None] * a
        return np.vstack([-a[:, 2], moment.T])

    def allocation_matrix(self) -> np.ndarray:
        """Pseudo-inverse of wrench_matrix (n, 4): per-rotor thrust (N) for a desired [F_up, M_x, M_y, M_z]."""
        return np.linalg.pinv(self.wrench_matrix())

    def hover_thrust_per_rotor_n(self, gravity_mps2: float = 9.80665) -> float:
        return self.mass_kg * gravity_mps2 / float(np.sum(-self.rotor_axes_frd[:, 2]))

    def stated(self, key: str) -> bool:
        """True when parameter ``key`` is somebody's statement about this vehicle: given in a vehicle file
        (.toml/.params), a chosen preset or an override; for a log's SIH_* parameters, when the log's kind says they
        are the physics (px4mix.sih, the rule gap's classify_physics also follows: every PX4 log carries them at
        their defaults whether or not anyone measured them); any other logged parameter when its value is not
        PX4's default."""
        src = str(self.sources.get(key, "PX4 default"))
        if src.startswith(("PX4 default", "assumed")):
            return False
        default = PX4_DEFAULTS.get(key)
        if " from preset " in src and key in ("SIH_T_TAU", "SIH_KDV", "SIH_KDW"):  # a preset's PX4 SIH defaults
            return default is None or float(self.params.get(key, default)) != float(default)
        if src.endswith((".toml", ".params")) or src.endswith("overridden") or " from preset " in src:
            return True
        if key.startswith("SIH_"):
            return key in self.params and sih_describes(self.physics()[0], key)
        return default is None or key not in self.params or float(self.params[key]) != float(default)

    def drag_stated(self, key: str) -> bool:
        """SIH_KDV / SIH_KDW describe real drag: given in a vehicle file or an override, or logged where PX4's SIH
        applies them (px4mix.sih: SYS_HITL = 2, an SIH airframe, SIH_* changed on a PX4 parameter set). A preset's
        values, px4mix.sim's (its plant has its own drag effects and ignores them) and an ordinary log's describe
        nobody's airframe."""
        src = str(self.sources.get(key, "PX4 default"))
        if src.endswith((".toml", ".params")) or src.endswith("overridden"):
            return True
        return key in self.params and self.physics()[0] == PhysicsSource.PX4_SIH

    def physics(self) -> tuple[PhysicsSource, str]:
        """What this description's logged SIH_* parameters are (px4mix.sih.sih_physics on its parameters)."""
        return sih_physics(self.params)

    def with_params(self, **overrides: float) -> "VehicleDescription":
        """A copy with PX4 parameters overridden, e.g. ``with_params(THR_MDL_FAC=0.3)``."""
        merged = dict(self.params)
        merged.update(overrides)
        extra = {"rotor_radius_m": self.rotor_radius_m}
        return vehicle_from_params(merged, name=self.name, origin="override", extra=extra, base_sources=self.sources)


# --- construction from parameters -----------------------------------------------------------------------------

def _quad_x(arm_x_m: float, arm_y_m: float, ct: float, km: float) -> tuple[Rotor, ...]:
    """PX4 quad X order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW."""
    return (
        Rotor((arm_x_m, arm_y_m, 0.0), ct=ct, km=km),
        Rotor((-arm_x_m, -arm_y_m, 0.0), ct=ct, km=km),
        Rotor((arm_x_m, -arm_y_m, 0.0), ct=ct, km=-km),
        Rotor((-arm_x_m, arm_y_m, 0.0), ct=ct, km=-km),
    )


def _ring(n: int, arm_m: float, first_angle_deg: float, spins: list[int], ct: float, km: float) -> tuple[Rotor, ...]:
    rotors = []
    for i in range(n):
        ang = math.radians(first_angle_deg + i * 360.0 / n)
        rotors.append(Rotor((arm_m * math.cos(ang), arm_m * math.sin(ang), 0.0), ct=ct, km=spins[i] * km))
    return tuple(rotors)


def standard_geometry(kind: str, arm_m: float, ct: float = 6.5, km: float = 0.05) -> tuple[Rotor, ...]:
    """Standard frames in PX4 motor order: 'quad_x', 'quad_plus', 'hexa_x', 'octo_x8' (coaxial quad X)."""
    d = arm_m / math.sqrt(2.0)
    if kind == "quad_x":
        return _quad_x(d, d, ct, km)
    if kind == "quad_plus":
        # PX4 quad +: 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW
        return (
            Rotor((0.0, arm_m, 0.0), ct=ct, km=km),
            Rotor((0.0, -arm_m, 0.0), ct=ct, km=km),
            Rotor((arm_m, 0.0, 0.0), ct=ct, km=-km),
            Rotor((-arm_m, 0.0, 0.0), ct=ct, km=-km),
        )
    if kind == "hexa_x":
        # PX4 hexa X motor order around the frame, alternating spin
        order_angles = [90, 270, 330, 150, 30, 210]
        spins = [-1, 1, -1, 1, 1, -1]
        return tuple(
            Rotor((arm_m * math.cos(math.radians(a)), arm_m * math.sin(math.radians(a)), 0.0), ct=ct, km=s * km)
            for a, s in zip(order_angles, spins)
        )
    if kind == "octo_x8":
        top = _quad_x(d, d, ct, km)
        bottom = tuple(replace(r, position_frd_m=(r.position_frd_m[0], r.position_frd_m[1], 0.05), km=-r.km) for r in top)
        return top + bottom
    raise ConfigError(f"unknown frame '{kind}' (quad_x, quad_plus, hexa_x, octo_x8)")


# MAV_TYPE -> rotor count, for logs that predate control-allocation parameters
_MAV_TYPE_ROTORS = {2: 4, 13: 6, 14: 8, 15: 3}


def _rotors_from_params(p: Mapping[str, float], sources: dict[str, str], origin: str) -> tuple[Rotor, ...]:
    count = int(p.get("CA_ROTOR_COUNT", 0) or 0)
    if count > 0 and all(f"CA_ROTOR{i}_PX" in p for i in range(count)):
        rotors = []
        for i in range(count):
            g = lambda k, d: float(p.get(f"CA_ROTOR{i}_{k}", d))  # noqa: E731
            rotors.append(
                Rotor(
                    (g("PX", 0.0), g("PY", 0.0), g("PZ", 0.0)),
                    (g("AX", 0.0), g("AY", 0.0), g("AZ", -1.0)),
                    ct=g("CT", 6.5),
                    km=g("KM", 0.05),
                )
            )
        sources["rotors"] = f"CA_ROTOR* from {origin}"
        return tuple(rotors)
    arm_x = float(p.get("SIH_L_PITCH", PX4_DEFAULTS["SIH_L_PITCH"]))
    arm_y = float(p.get("SIH_L_ROLL", PX4_DEFAULTS["SIH_L_ROLL"]))
    mav_type = int(p.get("MAV_TYPE", 2) or 2)
    n = _MAV_TYPE_ROTORS.get(mav_type, 4)
    arm = math.hypot(arm_x, arm_y)
    if n == 4:
        rotors = _quad_x(arm_x, arm_y, 6.5, 0.05)
    elif n == 6:
        rotors = standard_geometry("hexa_x", arm)
    else:
        rotors = standard_geometry("octo_x8", arm)
    sources["rotors"] = f"assumed standard {n}-rotor X frame (no CA_ROTOR* in {origin}; MAV_TYPE={mav_type})"
    return rotors


def vehicle_from_params(
    params: Mapping[str, float],
    *,
    name: str = "vehicle",
    origin: str = "parameters",
    extra: Mapping[str, float] | None = None,
    base_sources: Mapping[str, str] | None = None,
) -> VehicleDescription:
    """Build a description from PX4 parameter names; missing values fall back to PX4 defaults, recorded as such."""
    p = {k: float(v) for k, v in params.items() if _is_number(v)}
    sources: dict[str, str] = dict(base_sources or {})

    def get(key: str) -> float:
        if key in p:
            sources.setdefault(key, f"{key} from {origin}")
            if origin == "override":
                sources[key] = f"{key} overridden"
            return p[key]
        sources.setdefault(key, f"PX4 default {key}={PX4_DEFAULTS[key]}")
        return PX4_DEFAULTS[key]

    rotors = _rotors_from_params(p, sources, origin)
    vehicle = VehicleDescription(
        name=name,
        rotors=rotors,
        mass_kg=get("SIH_MASS"),
        inertia_kgm2=tuple(get(k) for k in ("SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_IXY", "SIH_IXZ", "SIH_IYZ")),
        max_thrust_n=get("SIH_T_MAX"),
        max_torque_nm=get("SIH_Q_MAX"),
        motor_tau_s=get("SIH_T_TAU"),
        thr_mdl_fac=get("THR_MDL_FAC"),
        hover_thrust=get("MPC_THR_HOVER"),
        drag_linear_n_per_mps=get("SIH_KDV"),
        drag_angular_nm_per_radps=get("SIH_KDW"),
        rotor_radius_m=float((extra or {}).get("rotor_radius_m", 0.1)),
        airmode=int(get("MC_AIRMODE")),
        bat_scale_enabled=bool(get("MC_BAT_SCALE_EN")),
        battery=Battery(
            n_cells=int(get("BAT1_N_CELLS")),
            v_charged_cell_v=get("BAT1_V_CHARGED"),
            v_empty_cell_v=get("BAT1_V_EMPTY"),
            r_internal_cell_ohm=get("BAT1_R_INTERNAL") if get("BAT1_R_INTERNAL") > 0 else PX4_DEFAULTS["BAT1_R_INTERNAL"],
            capacity_mah=get("BAT1_CAPACITY"),
        ),
        sources=sources,
        params=dict(p),
    )
    if not extra or "rotor_radius_m" not in extra:
        sources.setdefault("rotor_radius_m", "assumed 0.1 m (not a PX4 parameter)")
    validate_vehicle(vehicle)
    return vehicle


ROTOR_GEOMETRY_MAX = 100.0  # PX4's CA_ROTORn_PX/PY/PZ (m) and _AX/AY/AZ limits
ROTOR_KM_MAX = 1.0  # PX4's CA_ROTORn_KM limits


def validate_vehicle(v: VehicleDescription) -> None:
    checks = [
        (v.mass_kg > 0, f"SIH_MASS must be > 0 kg, got {v.mass_kg}"),
        (all(i > 0 for i in v.inertia_kgm2[:3]), f"SIH_IXX/IYY/IZZ must be > 0, got {v.inertia_kgm2[:3]}"),
        (v.max_thrust_n > 0, f"SIH_T_MAX must be > 0 N, got {v.max_thrust_n}"),
        (v.motor_tau_s >= 0, f"SIH_T_TAU must be >= 0 s, got {v.motor_tau_s}"),
        (0.0 <= v.thr_mdl_fac <= 1.0, f"THR_MDL_FAC must be in [0, 1], got {v.thr_mdl_fac}"),
        (0.0 < v.hover_thrust < 1.0, f"MPC_THR_HOVER must be in (0, 1), got {v.hover_thrust}"),
        (v.rotor_radius_m > 0, f"rotor_radius_m must be > 0, got {v.rotor_radius_m}"),
        (v.battery.n_cells >= 1, f"BAT1_N_CELLS must be >= 1, got {v.battery.n_cells}"),
        (v.battery.v_charged_cell_v > v.battery.v_empty_cell_v, "BAT1_V_CHARGED must exceed BAT1_V_EMPTY"),
        (v.rotor_count >= 3, f"need at least 3 rotors, got {v.rotor_count}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ConfigError(f"vehicle '{v.name}': {msg}")
    for i, r in enumerate(v.rotors):  # PX4's own CA_ROTOR* bounds: finite geometry for the rank test below
        pos, axis = np.asarray(r.position_frd_m, dtype=float), np.asarray(r.axis_frd, dtype=float)
        if not (np.all(np.abs(pos) <= ROTOR_GEOMETRY_MAX) and np.all(np.abs(axis) <= ROTOR_GEOMETRY_MAX)
                and np.linalg.norm(axis) > 0 and abs(r.km) <= ROTOR_KM_MAX):
            raise ConfigError(f"vehicle '{v.name}': rotor {i} (CA_ROTOR{i}_*): position and axis components must "
                              f"be within +-{ROTOR_GEOMETRY_MAX:g} (axis not zero) and |KM| <= {ROTOR_KM_MAX:g}, got "
                              f"position {tuple(float(x) for x in pos)}, axis {tuple(float(x) for x in axis)}, "
                              f"KM {r.km:g}")
    B = v.wrench_matrix()
    if not np.all(np.isfinite(B)):
        raise ConfigError(f"vehicle '{v.name}': rotor geometry gives a non-finite wrench matrix")
    if np.linalg.matrix_rank(B) < 4:
        raise ConfigError(f"vehicle '{v.name}': rotor geometry cannot produce all of thrust, roll, pitch and yaw")
    t_max_set = not str(v.sources.get("SIH_T_MAX", "PX4 default")).startswith("PX4 default")
    if t_max_set and v.hover_thrust_per_rotor_n() >= v.max_thrust_n:  # a default the user never set proves nothing
        raise ConfigError(
            f"vehicle '{v.name}': cannot hover: needs {v.hover_thrust_per_rotor_n():.2f} N per rotor, "
            f"SIH_T_MAX is {v.max_thrust_n:.2f} N"
        )


def complete_from(vehicle: VehicleDescription, params: Mapping[str, float], origin: str) -> VehicleDescription:
    """``vehicle`` with every parameter it did not state taken from ``params`` (e.g. the log's): a partial
    vehicle file (only the mass, say) is completed from the log, not from PX4 defaults the user never set."""
    if not params:
        return vehicle
    stated = {k: v for k, v in vehicle.params.items()}
    merged = {**{k: v for k, v in params.items() if _is_number(v)}, **stated}
    sources = {k: src for k, src in vehicle.sources.items() if not str(src).startswith(("PX4 default", "assumed"))}
    if not any(k.startswith("CA_ROTOR") for k in stated):
        sources.pop("rotors", None)
    done = vehicle_from_params(merged, name=vehicle.name, origin=origin, base_sources=sources,
                               extra={"rotor_radius_m": vehicle.rotor_radius_m})
    return done


def _is_number(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


# --- presets ----------------------------------------------------------------------------------------------------

def _sih_quadx_params() -> dict[str, float]:
    """PX4 SIH quad X (airframe 1100_rc_quad_x_sih): PX4 SIH defaults, rotors at (+-L_PITCH, +-L_ROLL)."""
    p = dict(PX4_DEFAULTS)
    km = p["SIH_Q_MAX"] / p["SIH_T_MAX"]
    for i, r in enumerate(_quad_x(p["SIH_L_PITCH"], p["SIH_L_ROLL"], p["SIH_T_MAX"], km)):
        p.update({f"CA_ROTOR{i}_PX": r.position_frd_m[0], f"CA_ROTOR{i}_PY": r.position_frd_m[1],
                  f"CA_ROTOR{i}_PZ": 0.0, f"CA_ROTOR{i}_CT": r.ct, f"CA_ROTOR{i}_KM": r.km})
    p["CA_ROTOR_COUNT"] = 4
    p["MPC_THR_HOVER"] = p["SIH_MASS"] * 9.80665 / (4 * p["SIH_T_MAX"])
    return p


def _quad500_params() -> dict[str, float]:
    """500 mm class quad, after the Holybro X500 as modelled in PX4's Gazebo x500 (model.sdf):
    mass 2.0 kg, inertia 0.0217/0.0217/0.040 kg m^2, rotors at +-0.174 m, motorConstant 8.549e-6 N/(rad/s)^2 at
    1000 rad/s max -> 8.55 N per rotor, momentConstant 0.016 m, 10-inch props (R = 0.127 m), 4S battery.
    THR_MDL_FAC 0.3 is a typical measured value for such motor/prop sets (the sqrt model between linear and square).
    """
    p = dict(PX4_DEFAULTS)
    p.update({"SIH_MASS": 2.0, "SIH_IXX": 0.02167, "SIH_IYY": 0.02167, "SIH_IZZ": 0.040, "SIH_T_MAX": 8.55,
              "SIH_Q_MAX": 8.55 * 0.016, "SIH_L_ROLL": 0.174, "SIH_L_PITCH": 0.174, "SIH_T_TAU": 0.033,
              "SIH_KDV": 0.2, "SIH_KDW": 0.03, "THR_MDL_FAC": 0.3, "BAT1_N_CELLS": 4, "BAT1_CAPACITY": 5000.0})
    for i, r in enumerate(_quad_x(0.174, 0.174, 8.55, 0.016)):
        p.update({f"CA_ROTOR{i}_PX": r.position_frd_m[0], f"CA_ROTOR{i}_PY": r.position_frd_m[1],
                  f"CA_ROTOR{i}_PZ": 0.0, f"CA_ROTOR{i}_CT": r.ct, f"CA_ROTOR{i}_KM": r.km})
    p["CA_ROTOR_COUNT"] = 4
    # hover collective in thrust-linear units; the ESC command differs through THR_MDL_FAC
    p["MPC_THR_HOVER"] = p["SIH_MASS"] * 9.80665 / (4 * p["SIH_T_MAX"])
    return p


PRESETS = {
    "sih_quadx": (_sih_quadx_params, {"rotor_radius_m": 0.1}),
    "quad500": (_quad500_params, {"rotor_radius_m": 0.127}),
}


def preset(name: str) -> VehicleDescription:
    if name not in PRESETS:
        raise ConfigError(f"unknown vehicle preset '{name}' (available: {', '.join(PRESETS)})")
    make, extra = PRESETS[name]
    return vehicle_from_params(make(), name=name, origin=f"preset {name}", extra=extra)


# --- files --------------------------------------------------------------------------------------------------

def _check_vehicle_doc(path: Path, doc: dict) -> None:
    """Types of a vehicle TOML's entries (values are checked by validate_vehicle once the vehicle is built)."""
    for key, kind, what in (("name", str, "a string"), ("preset", str, "a preset name"),
                            ("params", dict, "a table of PX4 parameters"), ("extra", dict, "a table")):
        if key in doc and not isinstance(doc[key], kind):
            raise ConfigError(f"{path}: '{key}' must be {what}, got {type(doc[key]).__name__}")
    for table in ("params", "extra"):
        for k, v in doc.get(table, {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{path}: [{table}] {k} must be a finite number, got {v!r:.40}")


def load_vehicle(spec: str | Path) -> VehicleDescription:
    """A preset name, or a path to a ULog (.ulg), QGroundControl (.params) or TOML (.toml) file.

    TOML: ``name = "..."``, optional ``preset = "sih_quadx"`` as the base, a ``[params]`` table of PX4 parameter
    names, and ``[extra]`` with ``rotor_radius_m``.
    """
    if isinstance(spec, str) and spec in PRESETS:
        return preset(spec)
    if not isinstance(spec, (str, Path)):
        raise ConfigError(f"vehicle must be a preset name or a file path, got {type(spec).__name__} {spec!r:.40}")
    path = Path(spec)
    try:
        path.exists()
    except (OSError, ValueError) as e:  # a name the OS refuses (too long, NUL byte)
        raise ConfigError(f"vehicle {str(spec)[:40]!r}: not a preset name or a usable file path "
                          f"({getattr(e, 'strerror', None) or e})") from None
    suffix = path.suffix.lower()
    if suffix == ".params":
        return vehicle_from_params(read_qgc_params(path), name=path.stem, origin=str(path))
    if suffix == ".toml":
        try:
            doc = tomllib.loads(read_text(path))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: invalid TOML: {e}") from None
        unknown = set(doc) - {"name", "preset", "params", "extra"}
        if unknown:
            raise ConfigError(f"{path}: unknown keys {sorted(unknown)} (name, preset, params, extra)")
        _check_vehicle_doc(path, doc)
        base: dict[str, float] = {}
        extra = {}
        if "preset" in doc:
            if doc["preset"] not in PRESETS:
                raise ConfigError(f"{path}: unknown preset '{doc['preset']}' (available: {', '.join(PRESETS)})")
            make, extra = PRESETS[doc["preset"]]
            base = make()
            extra = dict(extra)
        base.update(doc.get("params", {}))
        extra.update(doc.get("extra", {}))
        return vehicle_from_params(base, name=doc.get("name", path.stem), origin=str(path), extra=extra)
    if suffix == ".ulg":
        from px4mix.logs.ulog.reader import read_ulog_params

        return vehicle_from_params(read_ulog_params(path), name=path.stem, origin=str(path))
    if not path.exists():
        raise ConfigError(f"'{spec}' is neither a vehicle preset ({', '.join(PRESETS)}) nor an existing file")
    raise ConfigError(f"{path}: vehicle files must be .ulg, .params or .toml")
