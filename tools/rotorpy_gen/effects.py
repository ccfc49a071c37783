"""Effects the RotorPy generator can withhold from the log: names, parameters, schedules, validation.

Names and parameter names follow px4mix/sim/effects.py where the effect exists there; RotorPy-only terms get names
in the same style (``blade_flapping``). Motor numbers are PX4's 1-based Motor N (QGroundControl, MAV_CMD_DO_MOTOR_TEST);
``rotor_index`` = N - 1 is the CA_ROTORn index. How each is produced:
  RotorPy's own aerodynamics (its coefficients, otherwise zero in the nominal vehicle):
    rotor_drag          k_d = c (H-force per rotor -omega c v_perp), k_z = c_z (induced inflow, along the rotor axis)
    frame_drag          c_Dx = c_Dy = c_Dz = c (parasitic drag -|v| c v at the CoM)
    translational_lift  k_h (T_i += k_h |v_perp|^2)
    blade_flapping      k_flap (moment per rotor -k_flap omega (v x e3))
  RotorPy's wind models: wind = ConstantWind mean (speed, heading_deg toward which the air moves, down) +
    Dryden gusts (rotorpy.wind.dryden_utils, sigma gust_sigma per axis at gust_altitude_m), acting through every
    air-relative term (nominal SIH_KDV drag included).
  The generator's wrapper (tools/rotorpy_gen/plant.py): motor_weak (thrust and reaction torque x eta),
    thrust_scale (x (1 + eps)), battery_sag (x (V / V_ref)^exponent with a LiPo OCV curve and R_internal),
    ground_effect (Cheeseman-Bennett per rotor height), com_offset (rotor lever arms p_i - c), payload_drop
    (mass + mass_kg until drop_s), actuator_delay (ESC command transport delay), motor_lag (RotorPy tau_m).
Every effect is active for start_s <= t < end_s (the onset is start_s > 0); effects absent from a flight are off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DEFAULTS: dict[str, dict] = {
    "none": {},
    "ground_effect": {"model": "cheeseman_bennett", "z_min_over_r": 0.5},
    "rotor_drag": {"c": 1.0e-4, "c_z": 0.0},
    "frame_drag": {"c": 0.02},
    "translational_lift": {"k_h": 3e-3},
    "blade_flapping": {"k_flap": 4e-6},
    "wind": {"speed": 4.0, "heading_deg": 0.0, "down": 0.0, "gust_sigma": 0.5, "gust_altitude_m": 2.0},
    "battery_sag": {"soc0": 0.8, "r_cell_ohm": 0.02, "capacity_mah": 1000.0, "efficiency": 0.5, "exponent": 1.0},
    "motor_lag": {"tau_s": 0.1},
    "motor_weak": {"motor": 1, "eta": 0.8},
    "com_offset": {"x": 0.02, "y": 0.0, "z": 0.0},
    "thrust_scale": {"eps": -0.08},
    "actuator_delay": {"delay_s": 0.03},
    "payload_drop": {"mass_kg": 0.2, "drop_s": None},
}
EFFECT_NAMES = [k for k in DEFAULTS if k != "none"]
REPEATABLE = {"motor_weak"}
TIME_LOCALISED = {"motor_weak", "payload_drop", "thrust_scale", "com_offset", "wind", "actuator_delay", "motor_lag"}


@dataclass(frozen=True)
class FlightEffect:
    """One withheld effect: ``params`` complete (defaults filled), active for start_s <= t < end_s."""

    name: str
    params: dict = field(default_factory=dict)
    start_s: float = 0.0
    end_s: float | None = None  # None: to the end of the flight

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def to_truth(self, n_rotors: int = 4) -> dict:
        """The truth-sidecar entry (px4mix's shape: name, params, schedule; plus onset_s)."""
        params = dict(self.params)
        if self.name == "motor_weak":
            params["rotor_index"] = int(params["motor"]) - 1
        onset = self.start_s if self.start_s > 0 else None
        if self.name == "payload_drop" and params.get("drop_s") is not None:
            onset = params["drop_s"]
        return {"name": self.name, "params": params, "onset_s": onset,
                "schedule": {"start_s": self.start_s, "end_s": self.end_s}}

    def to_config(self) -> dict:
        return {"name": self.name, "params": dict(self.params), "start_s": self.start_s, "end_s": self.end_s}


def make_effect(name: str, params: dict | None = None, start_s: float = 0.0, end_s: float | None = None,
                n_rotors: int = 4) -> FlightEffect:
    """A validated FlightEffect; unknown names or parameters raise ValueError naming them."""
    if name not in DEFAULTS or name == "none":
        raise ValueError(f"unknown effect '{name}' (known: {', '.join(EFFECT_NAMES)})")
    full = dict(DEFAULTS[name])
    for k, v in (params or {}).items():
        if k not in full:
            raise ValueError(f"{name}: unknown parameter '{k}' (known: {', '.join(full)})")
        full[k] = v
    for k, v in full.items():
        if k == "model":
            if v not in ("cheeseman_bennett",):
                raise ValueError(f"{name}: model must be 'cheeseman_bennett', got {v!r}")
        elif k == "motor":
            if int(v) != v or not 1 <= int(v) <= n_rotors:
                raise ValueError(f"{name}: motor is PX4's 1-based Motor N in 1..{n_rotors}, got {v!r}")
            full[k] = int(v)
        elif v is not None:
            full[k] = float(v)
            if not math.isfinite(full[k]):
                raise ValueError(f"{name}: {k}={v!r} is not finite")
    checks = {
        "motor_weak": 0.0 <= full.get("eta", 1) <= 1.5,
        "motor_lag": full.get("tau_s", 1) > 0,
        "actuator_delay": 0 <= full.get("delay_s", 0) <= 0.5,
        "thrust_scale": full.get("eps", 0) > -0.9,
        "battery_sag": 0 <= full.get("soc0", 1) <= 1 and 0 < full.get("efficiency", 1) <= 1,
        "payload_drop": full.get("mass_kg", 0) >= 0,
        "wind": full.get("speed", 0) >= 0 and full.get("gust_sigma", 0) >= 0,
    }
    if not checks.get(name, True):
        raise ValueError(f"{name}: parameters out of range: {full}")
    if end_s is not None and not end_s > start_s:
        raise ValueError(f"{name}: end_s {end_s} must be after start_s {start_s}")
    return FlightEffect(name, full, float(start_s), None if end_s is None else float(end_s))


def effect_from_config(d: dict) -> FlightEffect:
    return make_effect(d["name"], d.get("params"), d.get("start_s", 0.0), d.get("end_s"))
