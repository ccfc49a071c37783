"""The parameter set the vehicle serves over the MAVLink parameter protocol.

PX4 sends INT32 parameters bytewise inside PARAM_VALUE's float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
and lists them sorted by name; both are reproduced here. Values are held as Python floats/ints; only the wire
encoding differs by type.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

from px4mix.errors import ConfigError

PARAM_ID_LEN = 16  # PARAM_VALUE.param_id: char[16], not NUL-terminated when 16 long


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


# Commander / navigator parameters the vehicle's flight logic reads, with PX4's defaults
# (src/modules/commander/commander_params.c, navigator/mission_params.c, mc_pos_control/*_params.c).
FLIGHT_PARAM_DEFAULTS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5,  # m above home
    "MPC_TKO_SPEED": 1.5,  # m/s takeoff climb rate
    "MPC_LAND_SPEED": 0.7,  # m/s descent rate in land mode
    "MPC_XY_CRUISE": 5.0,  # m/s
    "COM_OF_LOSS_T": 1.0,  # s without offboard setpoints before failsafe
    "COM_OBL_RC_ACT": 0,  # failsafe after offboard loss: 0..2,5 hold here (no RC in SITL), 4 land
    "COM_DISARM_LAND": 2.0,  # s on the ground before auto-disarm after landing
    "COM_DISARM_PRFLT": 10.0,  # s armed on the ground without takeoff before auto-disarm (< 0 off)
    # navigator: mission, RTL (navigator/mission_params.c, rtl_params.c; PX4 v1.15 defaults)
    "NAV_ACC_RAD": 2.0,  # m, default waypoint acceptance radius (PX4's multicopter default, rc.mc_defaults)
    "NAV_MC_ALT_RAD": 0.8,  # m, altitude acceptance
    "MIS_YAW_ERR": 12.0,  # deg, heading acceptance at a waypoint with a yaw
    "MIS_DIST_1WP": 900.0,  # m: a mission whose first waypoint is farther from home is rejected (0 = off)
    "MIS_TKO_LAND_REQ": 0,  # 0 none, 1 takeoff item required, 2 land item, 3 both, 4 both or neither
    "RTL_RETURN_ALT": 60.0,  # m above the destination
    "RTL_DESCEND_ALT": 30.0,  # m above the destination before the landing
    "RTL_LAND_DELAY": 0.0,  # s hovering at RTL_DESCEND_ALT before landing; < 0 hover forever
    "MPC_ACC_HOR": 3.0,  # m/s^2, auto-mode horizontal acceleration
    "MPC_Z_V_AUTO_UP": 3.0,  # m/s
    "MPC_Z_V_AUTO_DN": 1.5,  # m/s
    "MPC_LAND_ALT1": 10.0,  # m: above, descend at MPC_Z_V_AUTO_DN
    "MPC_LAND_ALT2": 5.0,  # m: below, descend at MPC_LAND_SPEED
    "MPC_YAWRAUTO_MAX": 45.0,  # deg/s
    # manual control (MANUAL_CONTROL sticks)
    "MAN_DEADZONE": 0.1,
    "MPC_VEL_MANUAL": 10.0,  # m/s
    "MPC_MAN_TILT_MAX": 35.0,  # deg
    "MPC_MAN_Y_MAX": 150.0,  # deg/s
    "MPC_THR_MAX": 1.0,
    # ACRO (mc_rate_control_params.c): full-stick body rates and the sticks' expo / superexpo shaping
    "MC_ACRO_R_MAX": 720.0,  # deg/s
    "MC_ACRO_P_MAX": 720.0,  # deg/s
    "MC_ACRO_Y_MAX": 540.0,  # deg/s
    "MC_ACRO_EXPO": 0.69,
    "MC_ACRO_EXPO_Y": 0.69,
    "MC_ACRO_SUPEXPO": 0.7,
    "MC_ACRO_SUPEXPOY": 0.7,
    # failsafes (commander_params.c, battery_params.c, geofence_params.c)
    "NAV_DLL_ACT": 0,  # data-link loss: 0 off, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm
    "COM_DL_LOSS_T": 10.0,  # s
    "NAV_RCL_ACT": 2,  # manual-control loss: same codes
    "COM_RC_LOSS_T": 0.5,  # s
    "BAT_LOW_THR": 0.15,
    "BAT_CRIT_THR": 0.07,
    "BAT_EMERGEN_THR": 0.05,
    "COM_LOW_BAT_ACT": 0,  # 0 warn, 2 land at critical, 3 return at critical / land at emergency
    "GF_ACTION": 2,  # 0 none, 1 warn, 2 hold, 3 return, 4 terminate, 5 land
    "GF_MAX_HOR_DIST": 0.0,  # m from home, 0 = off
    "GF_MAX_VER_DIST": 0.0,  # m above home, 0 = off
    "SDLOG_PROFILE": 1,  # on-board log topics: 1 default set (<= 50 Hz), +8 system identification, +16 high rate
    "MAV_SYS_ID": 1,
    "MAV_COMP_ID": 1,
    "MAV_TYPE": 2,  # MAV_TYPE_QUADROTOR
    "SYS_AUTOSTART": 1100,  # SIH quad X airframe
}

INT_PARAM_NAMES = frozenset(
    {"CA_AIRFRAME", "CA_ROTOR_COUNT", "CA_METHOD", "MC_AIRMODE", "MC_BAT_SCALE_EN", "BAT1_N_CELLS", "MAV_TYPE",
     "MAV_SYS_ID", "MAV_COMP_ID", "SYS_AUTOSTART", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "NAV_DLL_ACT",
     "NAV_RCL_ACT", "SYS_HITL", "PXM_MIXER_KIND", "COM_LOW_BAT_ACT", "GF_ACTION", "SDLOG_PROFILE"}
)
INT_PARAM_PREFIXES = ("PWM_MAIN_", "PWM_AUX_")


def default_param_type(name: str, value: float) -> ParamType:
    if name in INT_PARAM_NAMES or name.endswith("_EN") or name.startswith(INT_PARAM_PREFIXES):
        return ParamType.INT32
    return ParamType.REAL32


def encode_wire_value(value: float, ptype: ParamType) -> float:
    """The float PARAM_VALUE carries: the value itself, or an int32's bytes reinterpreted (PX4 bytewise)."""
    if ptype == ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_wire_value(wire: float, ptype: int) -> float:
    """Inverse of encode_wire_value; every integer type arrives bytewise as PX4 sends it (REAL32/64 as floats)."""
    if ptype in (9, 10):
        return float(wire)
    return float(struct.unpack("<i", struct.pack("<f", wire))[0])


def wire_name(name: str) -> bytes:
    return name.encode("ascii")[:PARAM_ID_LEN]


@dataclass
class ParamEntry:
    name: str
    value: float
    ptype: ParamType
    read_only: bool = False


def range_validator(lo: float, hi: float, lo_open: bool = False) -> "Validator":
    def check(name: str, value: float) -> float:
        if value < lo or value > hi or (lo_open and value == lo):
            raise ConfigError(f"parameter {name}: {value} outside {'(' if lo_open else '['}{lo}, {hi}]")
        return value
    return check


# Validator: raises ConfigError for an unacceptable value; returns the value to store (may be rounded).
Validator = Callable[[str, float], float]


class ParameterStore:
    """Named PX4-style parameters with stable indices (sorted by name, as PX4 lists them)."""

    def __init__(self, values: Mapping[str, float], types: Mapping[str, ParamType] | None = None,
                 read_only: Iterable[str] = ()):
        types = dict(types or {})
        ro = set(read_only)
        bad = [k for k in values if not k or len(k) > PARAM_ID_LEN or not k.isascii()]
        if bad:
            raise ConfigError(f"parameter names must be 1..16 ASCII characters: {bad[:5]}")
        self._entries: dict[str, ParamEntry] = {}
        for name in sorted(values):
            v = float(values[name])
            pt = types.get(name, default_param_type(name, v))
            if pt == ParamType.INT32:
                v = float(int(round(v)))
            self._entries[name] = ParamEntry(name, v, pt, name in ro)
        self._order = list(self._entries)
        self._index = {n: i for i, n in enumerate(self._order)}
        self.validators: dict[str, Validator] = {}
        self.listeners: list[Callable[[str, float], None]] = []

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._entries

    def __getitem__(self, name: str) -> float:
        return self._entries[name].value

    def get(self, name: str, default: float = math.nan) -> float:
        e = self._entries.get(name)
        return e.value if e is not None else default

    def entry(self, name: str) -> ParamEntry | None:
        return self._entries.get(name)

    def index_of(self, name: str) -> int:
        return self._index[name]

    def by_index(self, index: int) -> ParamEntry | None:
        if 0 <= index < len(self._order):
            return self._entries[self._order[index]]
        return None

    def names(self) -> list[str]:
        return list(self._order)

    def as_dict(self) -> dict[str, float]:
        return {n: e.value for n, e in self._entries.items()}

    def set(self, name: str, value: float) -> ParamEntry:
        """Set a parameter; raises KeyError (unknown) or ConfigError (read-only, not finite, refused)."""
        e = self._entries[name]
        if e.read_only:
            raise ConfigError(f"parameter {name} is read-only")
        if not math.isfinite(value):
            raise ConfigError(f"parameter {name}: value {value} is not finite")
        if e.ptype == ParamType.INT32:
            value = float(int(round(value)))
        validator = self.validators.get(name)
        if validator is not None:
            value = float(validator(name, value))
        for listener in self.listeners:  # a listener may refuse with ConfigError before the value is committed
            listener(name, value)
        e.value = value
        return e


# Values outside these ranges are refused (PX4's parameter metadata min/max for the same names).
PARAM_RANGES = {
    "THR_MDL_FAC": (0.0, 1.0, False), "MPC_THR_HOVER": (0.0, 1.0, True), "MIS_TAKEOFF_ALT": (0.0, 500.0, True),
    "MPC_TKO_SPEED": (0.0, 5.0, True), "MPC_LAND_SPEED": (0.0, 3.0, True), "COM_OF_LOSS_T": (0.0, 60.0, True),
    "COM_OBL_RC_ACT": (0, 6, False), "MC_AIRMODE": (0, 2, False), "SIH_MASS": (0.0, 1e3, True),
    "RTL_RETURN_ALT": (0.0, 150.0, False), "RTL_DESCEND_ALT": (2.0, 500.0, False), "RTL_LAND_DELAY": (-1.0, 300.0, False),
    "NAV_ACC_RAD": (0.05, 200.0, False), "NAV_MC_ALT_RAD": (0.05, 200.0, False), "MPC_XY_CRUISE": (0.0, 20.0, True),
    "NAV_DLL_ACT": (0, 6, False), "NAV_RCL_ACT": (0, 6, False), "COM_DL_LOSS_T": (5.0, 300.0, False),
    "COM_RC_LOSS_T": (0.0, 35.0, False), "BAT_LOW_THR": (0.12, 0.5, False), "BAT_CRIT_THR": (0.05, 0.25, False),
    "BAT_EMERGEN_THR": (0.03, 0.1, False), "COM_LOW_BAT_ACT": (0, 3, False), "GF_ACTION": (0, 5, False),
    "GF_MAX_HOR_DIST": (0.0, 10000.0, False), "GF_MAX_VER_DIST": (0.0, 10000.0, False),
    "BAT1_CAPACITY": (-1.0, 100000.0, False),
}


def build_parameter_store(backend, extra: dict[str, float] | None = None) -> ParameterStore:
    """FLIGHT_PARAM_DEFAULTS + per-motor PWM limits + the vehicle's PX4 parameters + the backend's (mixer) ones."""
    values: dict[str, float] = dict(FLIGHT_PARAM_DEFAULTS)
    for i in range(1, backend.vehicle.rotor_count + 1):
        values[f"PWM_MAIN_MIN{i}"] = 1000  # us, PX4 defaults; telemetry maps command c to 1000 + 1000 c
        values[f"PWM_MAIN_MAX{i}"] = 2000
        values[f"PWM_MAIN_DIS{i}"] = 900  # us while disarmed
    values.update({k: float(v) for k, v in backend.vehicle.params.items() if len(k) <= 16})
    values.update(backend.params())
    values.update(extra or {})
    store = ParameterStore(values, read_only=("MAV_SYS_ID", "MAV_COMP_ID", "PXM_MIXER_KIND", "CA_ROTOR_COUNT"))
    for name, (lo, hi, lo_open) in PARAM_RANGES.items():
        if name in store:
            store.validators[name] = range_validator(lo, hi, lo_open)
    return store
