"""Telemetry stream scheduling: per-link message intervals settable with MAV_CMD_SET_MESSAGE_INTERVAL."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

# Default rates (Hz) close to PX4's "onboard" mavlink mode on the SITL API link (mavlink_main.cpp
# configure_streams_to_default); HOME_POSITION and SYSTEM_TIME as PX4 sends them.
DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    mav.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
MAX_RATE_HZ = 500.0  # faster requests are clamped (the control loop itself runs at 250 Hz)


@dataclass
class StreamTable:
    """Intervals and next due times for one link; 0 s interval = stream off."""

    interval_s: dict[int, float] = field(default_factory=lambda: {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()})
    _next_due: dict[int, float] = field(default_factory=dict)
    # earliest next due time over all streams: most ticks (250 Hz loop, streams at <= 50 Hz) send nothing, and
    # comparing one float is the whole of due() for them. -inf = recompute (a stream was set or never sent).
    _soonest: float = field(default=-math.inf, repr=False)

    def set_interval_us(self, msg_id: int, interval_us: float) -> bool:
        """MAVLink semantics: -1 off, 0 default rate, > 0 interval in us. False if the id is not streamable."""
        if msg_id not in DEFAULT_RATES_HZ:
            return False
        if not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.interval_s[msg_id] = 0.0
        elif interval_us == 0:
            self.interval_s[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        else:
            self.interval_s[msg_id] = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        self._next_due.pop(msg_id, None)
        self._soonest = -math.inf
        return True

    def interval_us(self, msg_id: int) -> int:
        """For MESSAGE_INTERVAL: -1 off, 0 not streamable (per MAVLink), else us."""
        if msg_id not in DEFAULT_RATES_HZ:
            return 0
        iv = self.interval_s.get(msg_id, 0.0)
        return -1 if iv <= 0 else int(round(iv * 1e6))

    def due(self, t_s: float) -> list[int]:
        """Message ids due at time t_s; schedules each one's next send (no burst after a stall).

        Intervals are changed through ``set_interval_us``; turning a stream off by writing 0 into ``interval_s``
        directly also works (tests do), turning one on that way takes effect after the next due stream."""
        if t_s + 1e-9 < self._soonest:
            return []
        out = []
        soonest = math.inf
        next_due = self._next_due
        for msg_id, iv in self.interval_s.items():
            if iv <= 0:
                continue
            nd = next_due.get(msg_id)
            if nd is None or t_s + 1e-9 >= nd:
                out.append(msg_id)
                nxt = (nd if nd is not None else t_s) + iv
                nd = next_due[msg_id] = nxt if nxt > t_s else t_s + iv
            if nd < soonest:
                soonest = nd
        self._soonest = soonest
        return out
