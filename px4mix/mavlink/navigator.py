"""PX4's navigator for AUTO.MISSION and AUTO.RTL: which target to fly to next, and when an item is reached.

Mission (PX4 navigator/mission.cpp semantics): items run in order from ``current``; an item is reached when the
vehicle is within its acceptance radius (NAV_WAYPOINT param2, else NAV_ACC_RAD) horizontally and NAV_MC_ALT_RAD
vertically, its yaw (param4, if set) within MIS_YAW_ERR, and its hold time has passed; then MISSION_ITEM_REACHED
is sent and the next item becomes current. DO_CHANGE_SPEED changes the cruise speed of the following legs,
DO_JUMP jumps ``repeat`` times, payload DO items pass. Started on the ground, a mission without a takeoff item
climbs to max(MIS_TAKEOFF_ALT, the item's altitude) first. Leaving the mode pauses it; re-entering resumes the
current item from where the vehicle is. After the last item the vehicle holds there (mission complete).

RTL (PX4 rtl.cpp, RTL_TYPE 0): climb to RTL_RETURN_ALT above the destination (or stay higher), fly to the
destination (home or the nearest rally point) at the cruise speed, descend to RTL_DESCEND_ALT, wait
RTL_LAND_DELAY (< 0: forever), land.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.backend import PositionSetpoint
from px4mix.mavlink.mission_items import DO_NOOP_COMMANDS, MissionItem
from px4mix.mavlink.trajectory import Leg, YawSlew, land_speed_mps

MAX_DO_ITEMS_PER_TICK = 64


class MissionState(enum.IntEnum):
    """MISSION_STATE (MISSION_CURRENT.mission_state)."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


class Phase(enum.Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"  # vertical climb
    GOTO = "goto"
    HOLD = "hold"  # at the target, waiting out a hold time
    LAND = "land"
    DONE = "done"


@dataclass
class ReachedRecord:
    seq: int
    t_s: float
    position_ned_m: tuple
    target_ned_m: tuple
    acceptance_m: float


def _yaw_to(vec) -> float:
    return math.atan2(vec[1], vec[0]) if math.hypot(vec[0], vec[1]) > 1.0 else math.nan


class Flight:
    """What both navigators share: a leg, a slewing yaw, the speed and altitude limits from the parameters."""

    def __init__(self, params):
        self.params = params
        self.leg: Leg | None = None
        self.yaw = YawSlew(0.0)
        self.cruise_mps = math.nan  # DO_CHANGE_SPEED; NaN = MPC_XY_CRUISE
        self.hold_ned = np.zeros(3)
        self.yaw_target = math.nan

    def speed(self) -> float:
        return self.cruise_mps if math.isfinite(self.cruise_mps) else self.params.get("MPC_XY_CRUISE", 5.0)

    def new_leg(self, start, target, speed=None, velocity_ned=None) -> None:
        p = self.params
        self.leg = Leg(start, target, self.speed() if speed is None else speed, p.get("MPC_ACC_HOR", 3.0),
                       p.get("MPC_Z_V_AUTO_UP", 3.0), p.get("MPC_Z_V_AUTO_DN", 1.5), velocity_ned)
        self.yaw_target = _yaw_to(self.leg.target - self.leg.start)

    def follow(self, state, dt_s: float) -> PositionSetpoint:
        yaw = self.yaw.step(self.yaw_target, math.radians(self.params.get("MPC_YAWRAUTO_MAX", 45.0)), dt_s)
        if self.leg is None:
            return PositionSetpoint(tuple(self.hold_ned), (0.0, 0.0, 0.0), yaw)
        pos, vel, acc = self.leg.step(state.position_ned_m, dt_s)
        if self.leg.done:
            self.hold_ned = self.leg.target.copy()
        return PositionSetpoint(tuple(pos), tuple(vel), yaw, tuple(acc))

    def land(self, state, home_down: float, dt_s: float) -> PositionSetpoint:
        yaw = self.yaw.step(self.yaw_target, math.radians(self.params.get("MPC_YAWRAUTO_MAX", 45.0)), dt_s)
        v = land_speed_mps(self.params, max(0.0, home_down - float(state.position_ned_m[2])))
        return PositionSetpoint((self.hold_ned[0], self.hold_ned[1], math.nan), (0.0, 0.0, v), yaw)


class MissionRunner(Flight):
    def __init__(self, params, on_reached, on_current):
        super().__init__(params)
        self.items: list[MissionItem] = []
        self.current = 0
        self.phase = Phase.IDLE
        self.state = MissionState.NO_MISSION
        self._on_reached = on_reached  # (seq) -> None
        self._on_current = on_current  # () -> None
        self._hold_until = math.inf
        self._reached_at: float | None = None
        self._jumps: dict[int, int] = {}
        self._target = np.full(3, np.nan)
        self._accept_m = 2.0
        self.reached: list[ReachedRecord] = []
        self.wants_rtl = False
        self._yaw_at_target = math.nan
        self._hold_s = 0.0

    # --- plan management -----------------------------------------------------------------------------------

    def set_items(self, items: list[MissionItem], current: int | None) -> None:
        self.items = list(items)
        self.current = min(current or 0, max(len(items) - 1, 0))
        self._jumps = {}
        self.phase = Phase.IDLE
        self.state = MissionState.NOT_STARTED if items else MissionState.NO_MISSION
        self._on_current()

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        if self.state == MissionState.COMPLETE:
            self.state = MissionState.PAUSED
        if self.phase not in (Phase.IDLE, Phase.DONE):
            self.phase = Phase.IDLE  # re-begun from the current position on the next update
        self._on_current()
        return True

    @property
    def finished(self) -> bool:
        return self.state == MissionState.COMPLETE

    # --- mode entry / exit --------------------------------------------------------------------------------

    def activate(self, state, home_ned, t_s: float) -> None:
        if self.state == MissionState.COMPLETE:
            self.current, self._jumps = 0, {}
        self.state = MissionState.ACTIVE
        self.phase = Phase.IDLE
        self.hold_ned = np.array(state.position_ned_m, dtype=float)
        self.yaw.yaw = _yaw_of(state)
        self._on_current()

    def pause(self) -> None:
        if self.state == MissionState.ACTIVE:
            self.state = MissionState.PAUSED
            self._on_current()
        self.leg = None

    # --- per tick ------------------------------------------------------------------------------------------

    def update(self, state, home_ned, landed: bool, t_s: float, dt_s: float):
        """The setpoint; ``None`` when the vehicle should idle on the ground (mission ended with a landing)."""
        if self.phase == Phase.IDLE:
            self._begin(state, home_ned, landed, t_s)
        if self.phase == Phase.DONE:
            return None if landed else self.follow(state, dt_s)
        if self.phase == Phase.LAND:
            if self.leg is not None and not self.leg.done:
                return self.follow(state, dt_s)
            self.leg = None
            if landed:
                self._advance(state, t_s, home_ned, landed)
                return None
            return self.land(state, float(home_ned[2]), dt_s)
        sp = self.follow(state, dt_s)
        if self.phase == Phase.TAKEOFF:
            if self.leg is not None and self.leg.done and abs(state.position_ned_m[2] - self.leg.target[2]) < 0.3:
                self._begin_item(state, home_ned, landed, t_s, after_takeoff=True)
            return sp
        if self._is_reached(state, t_s):
            self._advance(state, t_s, home_ned, landed)
        return sp

    # --- items -------------------------------------------------------------------------------------------

    def _begin(self, state, home_ned, landed: bool, t_s: float) -> None:
        for _ in range(MAX_DO_ITEMS_PER_TICK):
            if self.current >= len(self.items):
                self._complete()
                return
            it = self.items[self.current]
            if it.command == mav.MAV_CMD_DO_CHANGE_SPEED:
                if it.param2 == -2.0:
                    self.cruise_mps = math.nan
                elif it.param2 > 0 and it.param1 in (0.0, 1.0):  # air or ground speed; climb/descent ignored
                    self.cruise_mps = float(it.param2)
                self._step_over(it, t_s, state)
                continue
            if it.command == mav.MAV_CMD_DO_JUMP:
                done = self._jumps.get(it.seq, 0)
                if it.param2 < 0 or done < int(it.param2):
                    self._jumps[it.seq] = done + 1
                    self.current = int(it.param1)
                else:
                    self.current += 1
                self._on_current()
                continue
            if it.command in DO_NOOP_COMMANDS:
                self._step_over(it, t_s, state)
                continue
            self._begin_item(state, home_ned, landed, t_s)
            return
        self.phase = Phase.HOLD  # a loop of DO items only: hold and try again next tick
        self._hold_until = -math.inf

    def _step_over(self, it, t_s, state) -> None:
        self._record(it.seq, t_s, state)
        self.current += 1
        self._on_current()

    def _begin_item(self, state, home_ned, landed: bool, t_s: float, after_takeoff: bool = False) -> None:
        it = self.items[self.current]
        pos = np.array(state.position_ned_m, dtype=float)
        start = self.leg.target if (self.leg is not None and after_takeoff) else pos
        tgt = it.target_ned(home_ned)
        self._reached_at = None
        c = it.command
        if c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.wants_rtl = True
            self._record(it.seq, t_s, state)
            if self.current + 1 >= len(self.items):  # the last item: the mission is complete, RTL takes over
                self.state = MissionState.COMPLETE
            else:
                self.current += 1
            self.phase = Phase.DONE
            self._on_current()
            return
        if c == mav.MAV_CMD_NAV_DELAY:
            self._target, self._accept_m = pos.copy(), math.inf
            self.leg, self.hold_ned = None, pos.copy()
            self._hold_until = math.nan  # set when "reached" (at once)
            self.phase = Phase.HOLD
            return
        down = tgt[2] if math.isfinite(tgt[2]) else pos[2]
        north_east = tgt[:2] if math.isfinite(tgt[0]) else start[:2]
        target = np.array([north_east[0], north_east[1], down])
        if c == mav.MAV_CMD_NAV_TAKEOFF:
            target = np.array([start[0], start[1], min(down, float(home_ned[2]) - 0.5)])
            if pos[2] <= target[2] + 0.3:  # already at or above the takeoff altitude
                self._record(it.seq, t_s, state)
                self.current += 1
                self._on_current()
                self.phase = Phase.IDLE
                return
            self.new_leg(pos, target, self.params.get("MPC_TKO_SPEED", 1.5))
            self.yaw_target = math.nan
            self._target, self._accept_m = target, self.params.get("NAV_MC_ALT_RAD", 0.8)
            self.phase = Phase.HOLD  # reached by altitude; no hold time
            self._hold_until = math.nan
            return
        if landed and not after_takeoff and c != mav.MAV_CMD_NAV_LAND:  # PX4 takes off before the first waypoint
            alt = max(self.params.get("MIS_TAKEOFF_ALT", 2.5), float(home_ned[2]) - down)
            self.new_leg(pos, [pos[0], pos[1], float(home_ned[2]) - alt], self.params.get("MPC_TKO_SPEED", 1.5))
            self.yaw_target = math.nan
            self.phase = Phase.TAKEOFF
            return
        if c == mav.MAV_CMD_NAV_LAND:
            target = np.array([north_east[0], north_east[1], pos[2]])
            self.new_leg(start, target)
            self.phase = Phase.LAND
            return
        self.new_leg(start, target, velocity_ned=state.velocity_ned_mps)
        if math.isfinite(it.param4) and c in (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME):
            self._yaw_at_target = math.radians(it.param4)
        else:
            self._yaw_at_target = math.nan
        accept = it.param2 if (c == mav.MAV_CMD_NAV_WAYPOINT and it.param2 > 0) else self.params.get("NAV_ACC_RAD", 10.0)
        self._target, self._accept_m = target, float(accept)
        hold = it.param1 if c in (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME) and it.param1 > 0 else 0.0
        self._hold_s = math.inf if c == mav.MAV_CMD_NAV_LOITER_UNLIM else float(hold)
        self._hold_until = math.nan
        self.phase = Phase.GOTO

    def _is_reached(self, state, t_s: float) -> bool:
        it = self.items[self.current]
        pos = np.asarray(state.position_ned_m, dtype=float)
        if it.command == mav.MAV_CMD_NAV_DELAY:
            if math.isnan(self._hold_until):
                self._hold_until = t_s + it.param1
            return t_s >= self._hold_until
        if it.command == mav.MAV_CMD_NAV_TAKEOFF:
            return abs(pos[2] - self._target[2]) < self._accept_m and (self.leg is None or self.leg.done)
        if self._reached_at is None:
            horiz = float(np.hypot(*(pos[:2] - self._target[:2])))
            vert = abs(float(pos[2] - self._target[2]))
            if horiz > self._accept_m or vert > self.params.get("NAV_MC_ALT_RAD", 0.8):
                return False
            if math.isfinite(self._yaw_at_target):
                self.yaw_target = self._yaw_at_target
                err = abs(math.remainder(_yaw_of(state) - self._yaw_at_target, 2 * math.pi))
                if err > math.radians(self.params.get("MIS_YAW_ERR", 12.0)):
                    return False
            self._reached_at = t_s
            self.phase = Phase.HOLD
        return t_s - self._reached_at >= self._hold_s

    def _advance(self, state, t_s: float, home_ned, landed: bool) -> None:
        self._record(self.current, t_s, state)
        self.current += 1
        self._on_current()
        if self.current >= len(self.items):
            self._complete()
        else:
            self.phase = Phase.IDLE

    def _complete(self) -> None:
        self.current = max(len(self.items) - 1, 0)
        self.phase = Phase.DONE
        self.state = MissionState.COMPLETE
        self._on_current()

    def _record(self, seq: int, t_s: float, state) -> None:
        it = self.items[seq]
        tgt = tuple(float(v) for v in self._target) if it.command in (mav.MAV_CMD_NAV_WAYPOINT,
                                                                       mav.MAV_CMD_NAV_LOITER_TIME) else ()
        self.reached.append(ReachedRecord(seq, t_s, tuple(float(v) for v in state.position_ned_m), tgt,
                                          float(self._accept_m)))
        self._on_reached(seq)


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LOITER = "loiter"
    LAND = "land"


class Rtl(Flight):
    def __init__(self, params, notify):
        super().__init__(params)
        self.phase = RtlPhase.CLIMB
        self.dest = np.zeros(3)
        self._notify = notify
        self._loiter_until = math.inf

    def activate(self, state, dest_ned, t_s: float) -> None:
        p = self.params
        pos = np.array(state.position_ned_m, dtype=float)
        self.dest = np.array(dest_ned, dtype=float)
        self.yaw.yaw = _yaw_of(state)
        self._return_down = min(pos[2], self.dest[2] - p.get("RTL_RETURN_ALT", 60.0))
        self.phase = RtlPhase.CLIMB
        self.new_leg(pos, [pos[0], pos[1], self._return_down], p.get("MPC_Z_V_AUTO_UP", 3.0))
        self.yaw_target = math.nan
        dist = float(np.hypot(*(self.dest - pos)[:2]))
        self._notify(f"RTL: return at {self.dest[2] - self._return_down:.0f} m above home, {dist:.0f} m to go")

    def update(self, state, landed: bool, t_s: float, dt_s: float):
        p = self.params
        if self.phase == RtlPhase.LAND:
            return None if landed else self.land(state, float(self.dest[2]), dt_s)
        sp = self.follow(state, dt_s)
        if self.leg is not None and not self.leg.done:
            return sp
        pos = np.asarray(state.position_ned_m, dtype=float)
        if self.phase == RtlPhase.CLIMB:
            self.phase = RtlPhase.RETURN
            self.new_leg(self.leg.target, [self.dest[0], self.dest[1], self._return_down])
        elif self.phase == RtlPhase.RETURN:
            if float(np.hypot(*(pos - self.leg.target)[:2])) > 1.0:
                return sp  # wait until the vehicle is over the destination
            self.phase = RtlPhase.DESCEND
            down = max(self._return_down, self.dest[2] - p.get("RTL_DESCEND_ALT", 30.0))
            self.new_leg(self.leg.target, [self.dest[0], self.dest[1], down], p.get("MPC_Z_V_AUTO_DN", 1.5))
            self.yaw_target = math.nan
        elif self.phase == RtlPhase.DESCEND:
            if abs(pos[2] - self.leg.target[2]) > 0.5:
                return sp
            delay = p.get("RTL_LAND_DELAY", 0.0)
            self.phase = RtlPhase.LOITER
            self._loiter_until = math.inf if delay < 0 else t_s + delay
            if delay < 0:
                self._notify("RTL: loitering above home (RTL_LAND_DELAY < 0)")
        elif self.phase == RtlPhase.LOITER:
            if t_s >= self._loiter_until:
                self.phase = RtlPhase.LAND
                self.hold_ned = np.array([self.dest[0], self.dest[1], pos[2]])
                self.leg = None
                self._notify("RTL: landing")
        return sp


def _yaw_of(state) -> float:
    w, x, y, z = state.q_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
