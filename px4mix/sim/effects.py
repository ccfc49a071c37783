"""Switchable physical effects: names, parameter dataclasses, schedules, ``--effects`` parsing and formulas.

Every formula is a pure vectorised function with its model and source in the docstring (values: REFERENCE.md
section 6). The simulator applies them through ``px4mix.sim.plant``; tests check them at known points.
Each effect is off unless listed; an ``Effect`` is active for ``start_s <= t < end_s``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from px4mix.errors import ConfigError


class EffectName(str, enum.Enum):
    GROUND_EFFECT = "ground_effect"
    ROTOR_DRAG = "rotor_drag"
    FRAME_DRAG = "frame_drag"
    TRANSLATIONAL_LIFT = "translational_lift"
    WIND = "wind"
    BATTERY_SAG = "battery_sag"
    MOTOR_LAG = "motor_lag"
    MOTOR_WEAK = "motor_weak"
    COM_OFFSET = "com_offset"
    THRUST_SCALE = "thrust_scale"
    ACTUATOR_DELAY = "actuator_delay"
    PAYLOAD_DROP = "payload_drop"
    BLADE_FLAPPING = "blade_flapping"

    def __str__(self) -> str:
        return self.value


class GroundEffectModel(str, enum.Enum):
    CHEESEMAN_BENNETT = "cheeseman_bennett"
    SANCHEZ_CUEVAS = "sanchez_cuevas"


# --- parameters (units in the comments; defaults are the typical values of REFERENCE.md section 6) ------------

@dataclass(frozen=True)
class GroundEffectParams:
    model: GroundEffectModel = GroundEffectModel.SANCHEZ_CUEVAS
    k_b: float = 2.0  # 1, Sanchez-Cuevas body coefficient K_b
    z_min_over_r: float = 0.5  # heights below z_min_over_r * R are evaluated at that height (formula diverges at R/4)


@dataclass(frozen=True)
class RotorDragParams:
    c: float = 1.5e-4  # N / ((rad/s) (m/s)), H-force coefficient (Iris/Hummingbird 1e-4..2e-4)


@dataclass(frozen=True)
class FrameDragParams:
    c: float = 0.0075  # N / (m/s)^2, quadratic body drag (0.5e-2..1e-2)


@dataclass(frozen=True)
class TranslationalLiftParams:
    k_h: float = 3e-3  # N / (m/s)^2 per rotor = kg/m (Hummingbird 3e-3)


@dataclass(frozen=True)
class BladeFlappingParams:
    k_flap: float = 1e-5  # N m / ((rad/s) (m/s)), flapping moment per rotor speed and airspeed (RotorPy k_flap)


@dataclass(frozen=True)
class WindParams:
    speed: float = 3.0  # m/s, mean horizontal wind speed
    heading_deg: float = 0.0  # deg, direction the air moves toward (0 north, 90 east)
    down: float = 0.0  # m/s, mean vertical wind (NED down)
    gust_sigma: float = 0.5  # m/s, Dryden gust standard deviation per axis
    gust_length: float = 20.0  # m, Dryden turbulence length scale (low altitude)
    drag_c: float = 0.0075  # N/(m/s)^2, body drag the wind acts through when frame_drag is not on


@dataclass(frozen=True)
class BatterySagParams:
    soc0: float = 1.0  # 1, state of charge at the start
    r_cell_ohm: float = -1.0  # ohm per cell; < 0: the vehicle's BAT1_R_INTERNAL
    capacity_mah: float = -1.0  # mAh; < 0: the vehicle's BAT1_CAPACITY
    efficiency: float = 0.5  # 1, electrical -> ideal induced power (figure of merit 0.6 x motor/ESC 0.83)
    exponent: float = 1.0  # thrust at a fixed ESC command ~ (V / V_ref)^exponent; 1 per REFERENCE.md section 6


@dataclass(frozen=True)
class MotorLagParams:
    tau_s: float = 0.08  # s, motor time constant replacing SIH_T_TAU (0.005..0.07 typical, PX4 SIH 0.05)


@dataclass(frozen=True)
class MotorWeakParams:
    motor: int = 1  # PX4's 1-based Motor N (QGroundControl, MAV_CMD_DO_MOTOR_TEST); CA_ROTOR{motor - 1}
    eta: float = 0.8  # 1, thrust efficiency of that motor (0 = failed)


@dataclass(frozen=True)
class ComOffsetParams:
    x: float = 0.02  # m, centre of mass relative to the geometric centre, body FRD
    y: float = 0.0
    z: float = 0.0


@dataclass(frozen=True)
class ThrustScaleParams:
    eps: float = -0.08  # 1, T <- (1 + eps) T for every rotor (equivalent to a mass error from vertical data)


@dataclass(frozen=True)
class ActuatorDelayParams:
    delay_s: float = 0.02  # s, pure transport delay of the ESC command (rounded to physics steps)


@dataclass(frozen=True)
class PayloadDropParams:
    mass_kg: float = 0.2  # kg, payload carried at the centre of mass from the start of the schedule
    drop_s: float = math.inf  # s, time of the drop (the payload is also gone after the schedule's end)


PARAMS: dict[EffectName, type] = {
    EffectName.GROUND_EFFECT: GroundEffectParams,
    EffectName.ROTOR_DRAG: RotorDragParams,
    EffectName.FRAME_DRAG: FrameDragParams,
    EffectName.TRANSLATIONAL_LIFT: TranslationalLiftParams,
    EffectName.WIND: WindParams,
    EffectName.BATTERY_SAG: BatterySagParams,
    EffectName.MOTOR_LAG: MotorLagParams,
    EffectName.MOTOR_WEAK: MotorWeakParams,
    EffectName.COM_OFFSET: ComOffsetParams,
    EffectName.THRUST_SCALE: ThrustScaleParams,
    EffectName.ACTUATOR_DELAY: ActuatorDelayParams,
    EffectName.PAYLOAD_DROP: PayloadDropParams,
    EffectName.BLADE_FLAPPING: BladeFlappingParams,
}
REPEATABLE = {EffectName.MOTOR_WEAK}  # several motors can be weak at once; other effects appear at most once


@dataclass(frozen=True)
class Schedule:
    start_s: float = 0.0
    end_s: float = math.inf

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def to_dict(self) -> dict:
        return {"start_s": self.start_s, "end_s": None if math.isinf(self.end_s) else self.end_s}


@dataclass(frozen=True)
class Effect:
    name: EffectName
    params: Any = None
    schedule: Schedule = field(default_factory=Schedule)

    def __post_init__(self):
        if self.params is None:
            object.__setattr__(self, "params", PARAMS[self.name]())

    def to_dict(self) -> dict:
        """JSON-serialisable form used in the truth sidecar."""
        params = {}
        for f in dataclasses.fields(self.params):
            v = getattr(self.params, f.name)
            v = v.value if isinstance(v, enum.Enum) else v
            params[f.name] = None if isinstance(v, float) and math.isinf(v) else v
        return {"name": self.name.value, "params": params, "schedule": self.schedule.to_dict()}


def make_effect(name: str, values: Mapping[str, Any] | None = None, *, where: str = "effects") -> Effect:
    """Build an Effect from a name and ``{param: value}`` (``start``/``end`` set the schedule, in s)."""
    try:
        ename = EffectName(name)
    except ValueError:
        raise ConfigError(f"{where}: unknown effect '{name}' (known: {', '.join(e.value for e in EffectName)})") from None
    cls = PARAMS[ename]
    kinds = {f.name: f for f in dataclasses.fields(cls)}
    values = dict(values or {})
    sched = Schedule(float(values.pop("start", 0.0)), float(values.pop("end", math.inf)))
    kwargs = {}
    for k, v in values.items():
        if k not in kinds:
            raise ConfigError(f"{where}: {name}: unknown parameter '{k}' (known: {', '.join(kinds)}, start, end)")
        default = kinds[k].default
        try:
            if isinstance(default, enum.Enum):
                kwargs[k] = type(default)(v)
            elif isinstance(default, int) and not isinstance(default, bool):
                if float(v) != int(float(v)):
                    raise ValueError
                kwargs[k] = int(float(v))
            else:
                kwargs[k] = float(v)
                if not math.isfinite(kwargs[k]) and not (k == "drop_s" and kwargs[k] == math.inf):
                    raise ValueError
        except (TypeError, ValueError):
            allowed = f" (one of {', '.join(m.value for m in type(default))})" if isinstance(default, enum.Enum) else ""
            raise ConfigError(f"{where}: {name}: parameter {k}={v!r} is not a valid {type(default).__name__}{allowed}") from None
    if not sched.end_s > sched.start_s:
        raise ConfigError(f"{where}: {name}: schedule end {sched.end_s} must be after start {sched.start_s}")
    effect = Effect(ename, cls(**kwargs), sched)
    _validate(effect, where)
    return effect


def _validate(e: Effect, where: str) -> None:
    p = e.params
    bad = None
    if e.name == EffectName.MOTOR_WEAK and not (0.0 <= p.eta <= 1.5 and p.motor >= 1):
        bad = "needs motor >= 1 (PX4's 1-based Motor N) and 0 <= eta <= 1.5"
    elif e.name == EffectName.MOTOR_LAG and not p.tau_s > 0:
        bad = "tau_s must be > 0"
    elif e.name == EffectName.ACTUATOR_DELAY and not 0 <= p.delay_s <= 0.5:
        bad = "delay_s must be in [0, 0.5] s"
    elif e.name == EffectName.THRUST_SCALE and not p.eps > -0.9:
        bad = "eps must be > -0.9"
    elif e.name == EffectName.BATTERY_SAG and not (0.0 <= p.soc0 <= 1.0 and 0 < p.efficiency <= 1):
        bad = "needs 0 <= soc0 <= 1 and 0 < efficiency <= 1"
    elif e.name == EffectName.PAYLOAD_DROP and not p.mass_kg >= 0:
        bad = "mass_kg must be >= 0"
    elif e.name == EffectName.WIND and not (p.speed >= 0 and p.gust_sigma >= 0 and p.gust_length > 0):
        bad = "needs speed >= 0, gust_sigma >= 0, gust_length > 0"
    elif e.name in (EffectName.ROTOR_DRAG, EffectName.FRAME_DRAG) and not p.c >= 0:
        bad = "c must be >= 0"
    elif e.name == EffectName.BLADE_FLAPPING and not p.k_flap >= 0:
        bad = "k_flap must be >= 0"
    if bad:
        raise ConfigError(f"{where}: {e.name.value}: {bad}")


def parse_effects(text: str, *, where: str = "--effects") -> list[Effect]:
    """Parse ``ground_effect,motor_weak:motor=2:eta=0.8,wind:speed=5:start=10:end=20``."""
    effects = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, *pairs = item.split(":")
        values = {}
        for pair in pairs:
            if "=" not in pair:
                raise ConfigError(f"{where}: '{item}': expected key=value after ':', got '{pair}'")
            k, v = pair.split("=", 1)
            values[k.strip()] = v.strip()
        effects.append(make_effect(name.strip(), values, where=where))
    check_effect_list(effects, where)
    return effects


def check_effect_list(effects: list[Effect], where: str = "effects") -> None:
    seen = set()
    for e in effects:
        if e.name in seen and e.name not in REPEATABLE:
            raise ConfigError(f"{where}: effect '{e.name.value}' given twice")
        seen.add(e.name)


def all_effects() -> list[Effect]:
    """Every effect with its default parameters (the 'all effects on' configuration of tests and benchmarks)."""
    return [Effect(n) for n in EffectName]


# --- formulas ---------------------------------------------------------------------------------------------------

def ground_effect_cheeseman_bennett(z_m, rotor_radius_m: float, z_min_over_r: float = 0.5) -> np.ndarray:
    """T_IGE / T_OGE = 1 / (1 - (R / 4z)^2) for one rotor at height z (Cheeseman & Bennett 1955).

    +6.7 % at z = R, +1.6 % at 2R. Heights below ``z_min_over_r * R`` are clamped (the formula diverges at R/4).
    """
    z = np.maximum(np.asarray(z_m, dtype=float), z_min_over_r * rotor_radius_m)
    return 1.0 / (1.0 - (rotor_radius_m / (4.0 * z)) ** 2)


def ground_effect_sanchez_cuevas(z_m, rotor_radius_m: float, d_m: float, b_m: float, k_b: float = 2.0,
                                 z_min_over_r: float = 0.5) -> np.ndarray:
    """Multirotor ground effect (Sanchez-Cuevas, Heredia, Ollero 2017, "Characterization of the aerodynamic
    ground effect and its influence in multirotor control", eq. for a quadrotor):

    T_IGE/T_OGE = 1 / (1 - (R/4z)^2 - R^2 z/(d^2+4z^2)^1.5 - (R^2/2) z/(2d^2+4z^2)^1.5 - 2 R^2 z K_b/(b^2+4z^2)^1.5)

    d: distance between adjacent rotors, b: rotor to body centre, K_b ~ 2. ~+20 % at z=R, +11 % at 2R, +3 % at 5R
    for R = 0.1 m on the SIH quad. Clamped below ``z_min_over_r * R``; the denominator is kept >= 0.5 (ratio <= 2).
    """
    R = rotor_radius_m
    z = np.maximum(np.asarray(z_m, dtype=float), z_min_over_r * R)
    z2 = 4.0 * z * z
    a1, a2, a3 = d_m * d_m + z2, 2 * d_m * d_m + z2, b_m * b_m + z2
    r = R / (4.0 * z)
    den = 1.0 - r * r - (R * R) * z * (1.0 / (a1 * np.sqrt(a1)) + 0.5 / (a2 * np.sqrt(a2)) + 2.0 * k_b / (a3 * np.sqrt(a3)))
    return 1.0 / np.maximum(den, 0.5)


def rotor_drag_force(rotor_speed_radps, v_perp_mps, c: float) -> np.ndarray:
    """Rotor H-force (blade flapping / induced drag) F_i = -omega_i c v_perp (Martin & Salaun 2010; RotorPy).

    ``rotor_speed_radps`` (..., n), ``v_perp_mps`` (..., 3) air velocity perpendicular to the rotor axis;
    returns the summed force (..., 3) in the frame of ``v_perp``.
    """
    return -c * np.sum(rotor_speed_radps, axis=-1, keepdims=True) * np.asarray(v_perp_mps, dtype=float)


def frame_drag_force(v_air_mps, c: float) -> np.ndarray:
    """Quadratic body drag F = -|v_air| C v_air (C ~ 0.5e-2..1e-2 N/(m/s)^2), in the frame of ``v_air``."""
    v = np.asarray(v_air_mps, dtype=float)
    return -c * np.linalg.norm(v, axis=-1, keepdims=True) * v


def blade_flapping_moment(rotor_speed_radps, v_air_frd_mps, k_flap: float,
                          axis_frd=(0.0, 0.0, -1.0)) -> np.ndarray:
    """Blade-flapping (rotor-drag) moment M = -k_flap sum_i omega_i (v_air x a), a the rotor thrust axis, in the
    body frame (RotorPy ``Multirotor.compute_body_wrench``: M_flap = -k_flap omega_i hat(v_i) e3; Mahony, Kumar
    and Corke 2012). An airspeed along body x with rotors thrusting up (a = -z FRD) gives a moment about y
    proportional to speed: the rotor discs tilt away from the relative wind. Returns (..., 3) N m."""
    v = np.asarray(v_air_frd_mps, dtype=float)
    a = np.broadcast_to(np.asarray(axis_frd, dtype=float), v.shape)
    return -k_flap * np.sum(rotor_speed_radps, axis=-1, keepdims=True) * np.cross(v, a)


def translational_lift(v_perp_mps, k_h: float) -> np.ndarray:
    """Extra thrust per rotor from translational lift T_i += k_h (v_x^2 + v_y^2) (Hummingbird k_h ~ 3e-3 kg/m;
    Hoffmann et al. 2007). ``v_perp_mps`` (..., 3) is the air velocity in the rotor plane. Returns (...,) N."""
    v = np.asarray(v_perp_mps, dtype=float)
    return k_h * np.sum(v * v, axis=-1)


def com_offset_moment(offset_frd_m, force_frd_n) -> np.ndarray:
    """Extra moment when the centre of mass sits at ``offset`` from the geometric centre the rotor positions are
    given about: tau = -offset x F (the rotor lever arms become p_i - offset). REFERENCE.md writes tau = r x F with
    r from the centre of mass to the thrust centre, r = -offset."""
    return -np.cross(np.asarray(offset_frd_m, dtype=float), np.asarray(force_frd_n, dtype=float))


def rotor_geometry_for_ground_effect(positions_frd_m: np.ndarray) -> tuple[float, float]:
    """(d, b) for Sanchez-Cuevas: mean distance to the nearest other rotor, mean distance to the centre (m)."""
    p = np.asarray(positions_frd_m, dtype=float)[:, :2]
    dist = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    dist[dist < 1e-3] = np.inf  # itself and a coaxial partner: use the nearest rotor elsewhere in the plane
    nearest = dist.min(axis=1)
    if not np.all(np.isfinite(nearest)):
        raise ConfigError("ground effect: rotor positions are all coincident in the horizontal plane")
    return float(np.mean(nearest)), float(np.mean(np.linalg.norm(p, axis=1)))
