"""PX4 flight modes and MAVLink states as Enums, with PX4's custom_mode encoding.

PX4 packs its mode into HEARTBEAT.custom_mode as ``(main << 16) | (sub << 24)`` (px4_custom_mode.h); MAVSDK
decodes exactly this, so the values below must match PX4's.
"""

from __future__ import annotations

import enum


class Px4MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE_* (src/modules/commander/px4_custom_mode.h)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_*."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class FlightMode(enum.Enum):
    """The modes this vehicle flies. Value: (PX4 main mode, PX4 auto sub mode)."""

    MANUAL = (Px4MainMode.MANUAL, Px4AutoSubMode.NONE)
    STABILIZED = (Px4MainMode.STABILIZED, Px4AutoSubMode.NONE)
    ACRO = (Px4MainMode.ACRO, Px4AutoSubMode.NONE)
    ALTCTL = (Px4MainMode.ALTCTL, Px4AutoSubMode.NONE)
    POSCTL = (Px4MainMode.POSCTL, Px4AutoSubMode.NONE)
    HOLD = (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
    TAKEOFF = (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
    LAND = (Px4MainMode.AUTO, Px4AutoSubMode.LAND)
    MISSION = (Px4MainMode.AUTO, Px4AutoSubMode.MISSION)
    RTL = (Px4MainMode.AUTO, Px4AutoSubMode.RTL)
    OFFBOARD = (Px4MainMode.OFFBOARD, Px4AutoSubMode.NONE)
    ORBIT = (Px4MainMode.POSCTL, 1)  # PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT

    @property
    def is_auto(self) -> bool:
        return self.value[0] == Px4MainMode.AUTO

    @property
    def is_manual(self) -> bool:
        """Modes flown from MANUAL_CONTROL sticks (PX4 manual_control_setpoint)."""
        return self in (FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ACRO, FlightMode.ALTCTL, FlightMode.POSCTL)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (int(main) << 16) | (int(sub) << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> "FlightMode | None":
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        return cls.from_main_sub(main, sub)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> "FlightMode | None":
        """The mode a DO_SET_MODE (main, sub) asks for; None if this vehicle does not fly that mode."""
        for mode in cls:
            if (int(mode.value[0]), int(mode.value[1])) == (main, sub):
                return mode
        for mode in cls:
            m, s = mode.value
            if int(m) == main and (int(s) == sub or (s == Px4AutoSubMode.NONE and main != Px4MainMode.AUTO)):
                return mode
        return None


class OffboardControl(enum.Enum):
    """What the latest offboard setpoint controls (PX4 offboard_control_mode)."""

    NONE = "none"
    POSITION = "position"
    VELOCITY = "velocity"
    ATTITUDE = "attitude"
    BODY_RATES = "body_rates"
    ACTUATORS = "actuators"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE: the three plans the mission protocol carries."""

    MISSION = 0
    FENCE = 1
    RALLY = 2


class Severity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class ClockMode(enum.Enum):
    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


class MixerKind(enum.Enum):
    PX4 = "px4"
    MODEL = "model"
    C = "c"
