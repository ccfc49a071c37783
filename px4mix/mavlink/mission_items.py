"""Mission items as stored by the vehicle, their validation (the MAV_MISSION_RESULT PX4 would answer) and geometry.

An item keeps the MISSION_ITEM_INT fields; global frames carry latitude/longitude as 1e-7 deg integers.
Supported: NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF,
NAV_DELAY, DO_JUMP, DO_CHANGE_SPEED, and payload commands a multicopter without payload accepts and ignores
(camera, gimbal, servo, ROI); fences: polygon inclusion/exclusion vertices, circles, return point; rally points.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.geo import HOME_ALT_AMSL_M, ned_from_global
from px4mix.mavlink.modes import MissionType

GLOBAL_AMSL_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
GLOBAL_REL_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
GLOBAL_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_REL_FRAMES
NAV_POSITION_COMMANDS = frozenset({mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TIME,
                                   mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF})
NAV_OTHER_COMMANDS = frozenset({mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_DELAY})
DO_FLOW_COMMANDS = frozenset({mav.MAV_CMD_DO_JUMP, mav.MAV_CMD_DO_CHANGE_SPEED})
# accepted and skipped: this vehicle has no camera, gimbal or servos
DO_NOOP_COMMANDS = frozenset({mav.MAV_CMD_DO_SET_SERVO, mav.MAV_CMD_DO_DIGICAM_CONTROL, mav.MAV_CMD_DO_MOUNT_CONTROL,
                              mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                              mav.MAV_CMD_IMAGE_START_CAPTURE, mav.MAV_CMD_IMAGE_STOP_CAPTURE,
                              mav.MAV_CMD_VIDEO_START_CAPTURE, mav.MAV_CMD_VIDEO_STOP_CAPTURE,
                              mav.MAV_CMD_SET_CAMERA_MODE, mav.MAV_CMD_SET_CAMERA_ZOOM, mav.MAV_CMD_SET_CAMERA_FOCUS,
                              mav.MAV_CMD_DO_SET_ROI_LOCATION, mav.MAV_CMD_DO_SET_ROI_NONE,
                              mav.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, mav.MAV_CMD_DO_SET_ROI})
FENCE_POLYGON = frozenset({mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
FENCE_CIRCLE = frozenset({mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION})
FENCE_COMMANDS = FENCE_POLYGON | FENCE_CIRCLE | {mav.MAV_CMD_NAV_FENCE_RETURN_POINT}
MAX_SPEED_MPS = 20.0  # DO_CHANGE_SPEED above this is refused (MPC_XY_VEL_MAX's maximum)


@dataclass(frozen=True)
class MissionItem:
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # 1e-7 deg in global frames
    y: int
    z: float
    mission_type: int = 0

    @classmethod
    def from_message(cls, m) -> "MissionItem":
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:  # float MISSION_ITEM: degrees in global frames
            x = int(round(m.x * 1e7)) if math.isfinite(m.x) and abs(m.x) < 1e3 else 0x7FFFFFFF
            y = int(round(m.y * 1e7)) if math.isfinite(m.y) and abs(m.y) < 1e3 else 0x7FFFFFFF
        return cls(int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue), float(m.param1),
                   float(m.param2), float(m.param3), float(m.param4), x, y, float(m.z), int(getattr(m, "mission_type", 0)))

    def with_seq(self, seq: int) -> "MissionItem":
        return replace(self, seq=seq)

    def to_message(self, target_system: int, target_component: int, as_int: bool, current: int):
        if as_int:
            return mav.MAVLink_mission_item_int_message(
                target_system, target_component, self.seq, self.frame, self.command, current, self.autocontinue,
                self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)
        return mav.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * 1e-7, self.y * 1e-7, self.z, self.mission_type)

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_latlon(self) -> bool:
        """False where PX4 reads the position as 'here' (takeoff/land with lat = lon = 0)."""
        return not (self.x == 0 and self.y == 0) and self.x != 0x7FFFFFFF

    def target_ned(self, home_ned_m) -> np.ndarray:
        """(3,) NED target; NaN north/east where the item has no position, NaN down where it keeps the altitude."""
        out = np.full(3, np.nan)
        if self.frame in GLOBAL_FRAMES and self.has_latlon:
            out[:2] = ned_from_global(self.lat_deg, self.lon_deg, HOME_ALT_AMSL_M)[:2]
        if math.isfinite(self.z):
            if self.frame in GLOBAL_REL_FRAMES:
                out[2] = float(home_ned_m[2]) - self.z
            elif self.frame in GLOBAL_AMSL_FRAMES:
                out[2] = HOME_ALT_AMSL_M - self.z
        return out


def plan_id(plan: list[MissionItem]) -> int:
    """A stable 32-bit id of a plan's content (MISSION_CURRENT's mission_id / fence_id / rally_points_id)."""
    return zlib.crc32(repr([tuple(it.__dict__.values())[1:] for it in plan]).encode()) if plan else 0


def _check_latlon(it: MissionItem) -> tuple[int, str] | None:
    if not abs(it.x) <= 900_000_000:
        return mav.MAV_MISSION_INVALID_PARAM5_X, f"item {it.seq}: latitude {it.x * 1e-7} out of range"
    if not abs(it.y) <= 1_800_000_000:
        return mav.MAV_MISSION_INVALID_PARAM6_Y, f"item {it.seq}: longitude {it.y * 1e-7} out of range"
    return None


def _check_mission_item(it: MissionItem, n: int) -> tuple[int, str] | None:
    c = it.command
    if c in NAV_POSITION_COMMANDS:
        if it.frame not in GLOBAL_FRAMES:
            return mav.MAV_MISSION_UNSUPPORTED_FRAME, f"item {it.seq}: frame {it.frame} (global frames only)"
        bad = _check_latlon(it)
        if bad:
            return bad
        if not math.isfinite(it.z) and c != mav.MAV_CMD_NAV_LAND:
            return mav.MAV_MISSION_INVALID_PARAM7, f"item {it.seq}: altitude is not finite"
        if c in (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME) and not (it.param1 >= 0 or math.isnan(it.param1)):
            return mav.MAV_MISSION_INVALID_PARAM1, f"item {it.seq}: hold time {it.param1} s < 0"
        if c == mav.MAV_CMD_NAV_WAYPOINT and not (it.param2 >= 0 or math.isnan(it.param2)):
            return mav.MAV_MISSION_INVALID_PARAM2, f"item {it.seq}: acceptance radius {it.param2} m < 0"
        return None
    if c in NAV_OTHER_COMMANDS:
        if c == mav.MAV_CMD_NAV_DELAY and not it.param1 >= 0:
            return mav.MAV_MISSION_INVALID_PARAM1, f"item {it.seq}: delay {it.param1} s (time-of-day delays unsupported)"
        return None
    if c == mav.MAV_CMD_DO_JUMP:
        if not (math.isfinite(it.param1) and 0 <= int(it.param1) < n and int(it.param1) != it.seq):
            return mav.MAV_MISSION_INVALID_PARAM1, f"item {it.seq}: jump target {it.param1} not in 0..{n - 1}"
        if not (math.isfinite(it.param2) and it.param2 >= -1):
            return mav.MAV_MISSION_INVALID_PARAM2, f"item {it.seq}: repeat count {it.param2}"
        return None
    if c == mav.MAV_CMD_DO_CHANGE_SPEED:
        if not (math.isfinite(it.param2) and (it.param2 in (-1.0, -2.0) or 0 < it.param2 <= MAX_SPEED_MPS)):
            return mav.MAV_MISSION_INVALID_PARAM2, f"item {it.seq}: speed {it.param2} m/s not in (0, {MAX_SPEED_MPS}]"
        return None
    if c in DO_NOOP_COMMANDS:
        return None
    return mav.MAV_MISSION_UNSUPPORTED, f"item {it.seq}: command {c} not supported"


def _check_fence(plan: list[MissionItem]) -> tuple[int, str] | None:
    i = 0
    while i < len(plan):
        it = plan[i]
        if it.command not in FENCE_COMMANDS:
            return mav.MAV_MISSION_UNSUPPORTED, f"fence item {it.seq}: command {it.command} is not a fence item"
        if it.frame not in GLOBAL_FRAMES:
            return mav.MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {it.seq}: frame {it.frame}"
        bad = _check_latlon(it)
        if bad:
            return bad
        if it.command in FENCE_CIRCLE and not it.param1 > 0:
            return mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: circle radius {it.param1} m"
        if it.command in FENCE_POLYGON:
            k = int(it.param1) if math.isfinite(it.param1) else 0
            if k < 3:
                return mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: polygon of {it.param1} vertices"
            poly = plan[i:i + k]
            if len(poly) < k or any(p.command != it.command or int(p.param1) != k for p in poly):
                return mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: polygon of {k} vertices is incomplete"
            i += k
            continue
        i += 1
    return None


def validate_plan(mission_type: MissionType, plan: list[MissionItem], **_ctx) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) for a complete plan."""
    bad = None
    if mission_type == MissionType.MISSION:
        for it in plan:
            bad = _check_mission_item(it, len(plan))
            if bad:
                break
    elif mission_type == MissionType.FENCE:
        bad = _check_fence(plan)
    else:
        for it in plan:
            if it.command != mav.MAV_CMD_NAV_RALLY_POINT:
                bad = mav.MAV_MISSION_UNSUPPORTED, f"rally item {it.seq}: command {it.command} is not a rally point"
            elif it.frame not in GLOBAL_FRAMES:
                bad = mav.MAV_MISSION_UNSUPPORTED_FRAME, f"rally item {it.seq}: frame {it.frame}"
            else:
                bad = _check_latlon(it)
            if bad:
                break
    return bad if bad else (mav.MAV_MISSION_ACCEPTED, "")
