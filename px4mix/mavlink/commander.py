"""Arming, flight modes and the setpoints they produce: the part of PX4's commander and navigator the vehicle needs.

Modes: HOLD keeps the position it was entered at, or flies to a DO_REPOSITION target and holds there; TAKEOFF
climbs to MIS_TAKEOFF_ALT above home at MPC_TKO_SPEED, then holds; LAND descends (px4mix.mavlink.trajectory's
PX4 speed profile), detects touchdown and disarms after COM_DISARM_LAND; MISSION and RTL follow
px4mix.mavlink.navigator; ORBIT circles (DO_ORBIT); POSCTL, ALTCTL, STABILIZED and MANUAL fly MANUAL_CONTROL
sticks (px4mix.mavlink.manual; centred sticks without any MANUAL_CONTROL: POSCTL holds); OFFBOARD follows the
latest offboard setpoint and falls back after COM_OF_LOSS_T without one (COM_OBL_RC_ACT). Failsafes are
px4mix.mavlink.failsafe. Parameters are read live from the store, so a PARAM_SET takes effect on the next tick.
Every refusal carries a reason, which the vehicle sends as STATUSTEXT.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from px4mix.frames import euler_from_quat
from px4mix.mavlink.backend import BackendState, IdleSetpoint, PositionSetpoint, Setpoint
from px4mix.mavlink.failsafe import FailsafeAction, Failsafes
from px4mix.mavlink.manual import ManualControl
from px4mix.mavlink.modes import FlightMode, LandedState, OffboardControl, Severity
from px4mix.mavlink.navigator import Flight, MissionRunner, MissionState, Rtl
from px4mix.mavlink.params import ParameterStore
from px4mix.mavlink.trajectory import Orbit, land_speed_mps
from pymavlink.dialects.v20 import common as mav

log = logging.getLogger(__name__)

FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (PX4 and ArduPilot)
TAKEOFF_DONE_M = 0.15  # within this height of the takeoff target the climb is done
LAND_DETECT_S = 0.3  # ground contact and |v_down| < LAND_DETECT_VZ for this long = landed
LAND_DETECT_VZ_MPS = 0.25
AIRBORNE_DETECT_S = 0.1


@dataclass(frozen=True)
class CommandOutcome:
    result: int  # MAV_RESULT
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_RESULT_ACCEPTED


ACCEPTED = CommandOutcome(mav.MAV_RESULT_ACCEPTED)


def _denied(reason: str) -> CommandOutcome:
    return CommandOutcome(mav.MAV_RESULT_DENIED, reason)


def _rejected(reason: str) -> CommandOutcome:
    return CommandOutcome(mav.MAV_RESULT_TEMPORARILY_REJECTED, reason)


@dataclass
class CommanderEvents:
    arms: int = 0
    disarms: int = 0
    auto_disarms: int = 0
    offboard_failsafes: int = 0
    mode_changes: int = 0


def _noop(*_a) -> None:
    return None


class Commander:
    def __init__(self, params: ParameterStore, notify=None):
        self.params = params
        self.notify = notify or _noop  # (Severity, text) -> STATUSTEXT
        self.on_mission_reached = _noop  # (seq): MISSION_ITEM_REACHED
        self.on_mission_current = _noop  # (): MISSION_CURRENT changed
        self.mission = MissionRunner(params, lambda seq: self.on_mission_reached(seq),
                                     lambda: self.on_mission_current())
        self.rtl = Rtl(params, lambda text: self.notify(Severity.INFO, text))
        self.hold = Flight(params)
        self.orbit: Orbit | None = None
        self.manual = ManualControl(params)
        self.failsafes = Failsafes(self, self.notify)
        self.rally_ned: list = []
        self.mode = FlightMode.HOLD
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.home_ned_m = np.zeros(3)
        self.home_yaw_rad = 0.0
        self.events = CommanderEvents()
        self._hold_ned_m = np.zeros(3)
        self._hold_yaw_rad = 0.0
        self._takeoff_target_down_m = 0.0
        self._takeoff_z_sp_m = 0.0
        self._offboard_sp: Setpoint | None = None
        self.offboard_control = OffboardControl.NONE
        self._offboard_sp_t_s = -math.inf
        self._ground_since_s: float | None = None
        self._air_since_s: float | None = None
        self._landed_since_s = 0.0
        self._last_t_s = 0.0
        self._last_state: BackendState | None = None
        self._ever_airborne = False

    # --- requests (from MAVLink commands) -------------------------------------------------------------------

    def arm(self, state: BackendState, t_s: float) -> CommandOutcome:
        if self.armed:
            return ACCEPTED
        if self.failsafes.crashed:
            return _denied("Arming denied: crash detected, reboot to reset")
        if self.landed_state != LandedState.ON_GROUND:
            return _denied("Arming denied: not landed")
        if self.mode == FlightMode.MISSION and self.mission.state == MissionState.NO_MISSION:
            return _denied("Arming denied: no mission uploaded")
        if self.mode == FlightMode.MISSION:
            why = self.mission_infeasible(state.position_ned_m)  # home will be here
            if why:
                return _denied(f"Arming denied: mission invalid: {why}")
        if self.mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            return _denied("Arming denied: offboard setpoints not streaming")
        self.armed = True
        self.events.arms += 1
        self.home_ned_m = np.array(state.position_ned_m, dtype=float)
        self.home_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        self._landed_since_s = t_s
        self._ever_airborne = False
        self._capture_hold(state)
        if self.mode == FlightMode.MISSION:
            self.mission.activate(state, self.home_ned_m, t_s)
        self.notify(Severity.INFO, "Armed")
        return ACCEPTED

    def disarm(self, state: BackendState, t_s: float, force: bool = False) -> CommandOutcome:
        if not self.armed:
            return ACCEPTED
        if self.landed_state != LandedState.ON_GROUND and not force:
            return _denied("Disarming denied: in air (force with param2=21196)")
        self._disarm()
        return ACCEPTED

    def set_mode(self, mode: FlightMode, state: BackendState, t_s: float) -> CommandOutcome:
        if mode == self.mode and mode not in (FlightMode.HOLD,):
            return ACCEPTED
        if mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            return _rejected("Switching to offboard rejected: no offboard setpoint within COM_OF_LOSS_T")
        if mode == FlightMode.TAKEOFF:
            return self.takeoff(state, t_s)
        if mode == FlightMode.LAND and self.landed_state == LandedState.ON_GROUND:
            self._switch(FlightMode.LAND)
            return ACCEPTED
        if mode == FlightMode.MISSION:
            if self.mission.state == MissionState.NO_MISSION:
                return _denied("Switching to mission rejected: no mission uploaded")
            why = self.mission_infeasible(self.home_ned_m if self.armed else state.position_ned_m)
            if why:
                return _denied(f"Switching to mission rejected: {why}")
            self._switch(FlightMode.MISSION)
            if self.armed:
                self.mission.activate(state, self.home_ned_m, t_s)
            return ACCEPTED
        if mode == FlightMode.RTL:
            return self.return_to_launch(state, t_s)
        if mode == FlightMode.ORBIT:
            return _denied("Orbit is entered with MAV_CMD_DO_ORBIT")
        if mode in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL):
            self._capture_hold(state)
        if mode.is_manual:
            self.manual.enter(mode, state)
        self._switch(mode)
        return ACCEPTED

    def mission_infeasible(self, home_ned_m) -> str | None:
        """Why PX4's feasibility checker rejects the stored mission with this home (None: feasible)."""
        from px4mix.mavlink.feasibility import check_mission

        return check_mission(self.mission.items, home_ned_m=home_ned_m,
                             landed=self.landed_state == LandedState.ON_GROUND, params=self.params,
                             fence=self.failsafes.fence)

    def return_to_launch(self, state: BackendState, t_s: float) -> CommandOutcome:
        if not self.armed:
            return _rejected("RTL rejected: not armed")
        if self.landed_state == LandedState.ON_GROUND:
            return _rejected("RTL rejected: landed")
        self.rtl.activate(state, self.rtl_destination(state), t_s)
        self._switch(FlightMode.RTL)
        return ACCEPTED

    def rtl_destination(self, state: BackendState) -> np.ndarray:
        """Home, or the nearest rally point when one is closer (PX4 RTL_TYPE 0 with rally points)."""
        pos = np.asarray(state.position_ned_m, dtype=float)
        best = np.array(self.home_ned_m, dtype=float)
        for r in self.rally_ned:
            cand = np.array([r[0], r[1], r[2] if np.isfinite(r[2]) else best[2]])
            if np.hypot(*(cand - pos)[:2]) < np.hypot(*(best - pos)[:2]):
                best = cand
        return best

    def reposition(self, state: BackendState, target_ned, speed_mps: float, yaw_rad: float) -> CommandOutcome:
        """DO_REPOSITION / SET_POSITION_TARGET_GLOBAL_INT in hold: fly there at the given (or cruise) speed, hold."""
        if not self.armed or self.landed_state == LandedState.ON_GROUND:
            return _rejected("Reposition rejected: not flying")
        if self.mode not in (FlightMode.HOLD, FlightMode.MISSION, FlightMode.RTL, FlightMode.ORBIT,
                             FlightMode.POSCTL, FlightMode.TAKEOFF):
            return _rejected(f"Reposition rejected in {self.mode.name}")
        pos = np.asarray(state.position_ned_m, dtype=float)
        tgt = np.where(np.isfinite(target_ned), target_ned, pos)
        if self.mode != FlightMode.HOLD:
            self._capture_hold(state)
            self._switch(FlightMode.HOLD)
        start = self.hold.leg.step(pos, 0.0)[0] if self.hold.leg is not None else self.hold.hold_ned
        speed = speed_mps if math.isfinite(speed_mps) and speed_mps > 0 else None
        self.hold.new_leg(start, tgt, speed, velocity_ned=state.velocity_ned_mps)
        if math.isfinite(yaw_rad):
            self.hold.yaw_target = yaw_rad
        return ACCEPTED

    def change_speed(self, speed_mps: float) -> CommandOutcome:
        if not (math.isfinite(speed_mps) and (speed_mps == -2.0 or 0 < speed_mps <= 20.0)):
            return _denied(f"Speed change rejected: {speed_mps} m/s not in (0, 20]")
        value = math.nan if speed_mps == -2.0 else float(speed_mps)
        for nav in (self.mission, self.rtl, self.hold):
            nav.cruise_mps = value
            if nav.leg is not None and math.isfinite(value):
                nav.leg.set_speed(value)
        return ACCEPTED

    def start_orbit(self, state: BackendState, center_ned, radius_m: float, speed_mps: float) -> CommandOutcome:
        if not self.armed or self.landed_state == LandedState.ON_GROUND:
            return _rejected("Orbit rejected: not flying")
        if not (math.isfinite(radius_m) and 1.0 <= abs(radius_m) <= 1000.0):
            return _denied(f"Orbit rejected: radius {radius_m} m not in [1, 1000]")
        speed = speed_mps if math.isfinite(speed_mps) and speed_mps != 0 else 1.0
        if abs(speed) > 10.0:
            return _denied(f"Orbit rejected: speed {speed} m/s above 10")
        pos = np.asarray(state.position_ned_m, dtype=float)
        center = np.where(np.isfinite(center_ned), center_ned, pos)
        self.orbit = Orbit(center, radius_m * (1.0 if speed > 0 else -1.0), abs(speed), pos)
        self._switch(FlightMode.ORBIT)
        return ACCEPTED

    def failsafe_action(self, action: FailsafeAction) -> None:
        state = self._last_state
        if action in (FailsafeAction.NONE, FailsafeAction.WARN) or state is None:
            return
        if action in (FailsafeAction.TERMINATE, FailsafeAction.DISARM):
            if self.armed:
                self._disarm()
            return
        if not self.armed:
            return
        if action == FailsafeAction.RTL and self.landed_state != LandedState.ON_GROUND:
            if self.mode != FlightMode.RTL:
                self.return_to_launch(state, self._last_t_s)
            return
        if action == FailsafeAction.HOLD or (action == FailsafeAction.RTL):
            self._leave_mode()
            self._capture_hold(state)
            self._switch(FlightMode.HOLD)
            return
        if action == FailsafeAction.LAND and self.mode != FlightMode.LAND:
            self._leave_mode()
            self._capture_hold(state)
            self._switch(FlightMode.LAND)

    def reset(self) -> None:
        """After a reboot: disarmed in hold, failsafes and crash flag cleared (the backend is reset separately)."""
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.failsafes.reset()
        self.mission.pause()
        self.orbit = None

    @property
    def in_air(self) -> bool:
        return self.landed_state != LandedState.ON_GROUND

    def takeoff(self, state: BackendState, t_s: float, altitude_above_home_m: float = math.nan) -> CommandOutcome:
        if not self.armed:
            return _rejected("Takeoff rejected: not armed")
        min_alt = self.params.get("MIS_TAKEOFF_ALT", 2.5)
        alt = altitude_above_home_m if math.isfinite(altitude_above_home_m) else min_alt
        if not alt < 1000.0:
            return _denied(f"Takeoff rejected: altitude {alt:.1f} m above home out of range")
        if alt < min_alt:  # PX4 navigator: a takeoff below the minimum climbs to MIS_TAKEOFF_ALT and says so
            self.notify(Severity.WARNING, f"Using minimum takeoff altitude: {min_alt:.2f} m "
                                          f"(requested {alt:.2f} m above home)")
            alt = min_alt
        self._takeoff_target_down_m = float(self.home_ned_m[2] - alt)
        self._takeoff_z_sp_m = float(state.position_ned_m[2])
        self._hold_ned_m = np.array(state.position_ned_m, dtype=float)
        self._hold_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        self._switch(FlightMode.TAKEOFF)
        return ACCEPTED

    def land(self, state: BackendState, t_s: float) -> CommandOutcome:
        if not self.armed:
            return _rejected("Land rejected: not armed")
        self._leave_mode()
        self._capture_hold(state)
        self._switch(FlightMode.LAND)
        return ACCEPTED

    def offboard_setpoint(self, setpoint: Setpoint, control: OffboardControl, t_s: float) -> None:
        self._offboard_sp = setpoint
        self.offboard_control = control
        self._offboard_sp_t_s = t_s

    # --- the per-tick update ------------------------------------------------------------------------------------

    def update(self, state: BackendState, t_s: float, dt_s: float) -> Setpoint | None:
        """Advance detectors and failsafes; the setpoint for the backend (None while disarmed)."""
        self._last_t_s = t_s
        self._last_state = state
        self._update_landed(state, t_s)
        self.failsafes.update(state, t_s, dt_s)
        if not self.armed:
            return None
        if self.mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            self.events.offboard_failsafes += 1
            action = int(self.params.get("COM_OBL_RC_ACT", 0))
            log.info("offboard lost at t=%.2f s: failsafe %s", t_s, "land" if action == 4 else "hold")
            self.notify(Severity.CRITICAL, f"Failsafe: offboard setpoints lost: {'landing' if action in (3, 4) else 'holding'}")
            self._capture_hold(state)
            self._switch(FlightMode.LAND if action in (3, 4) else FlightMode.HOLD)
        if self._auto_disarm_due(t_s):
            self.events.auto_disarms += 1
            self._disarm()
            return None
        mode = self.mode
        landed = self.landed_state == LandedState.ON_GROUND
        if mode == FlightMode.OFFBOARD:
            return self._offboard_sp
        if mode == FlightMode.MISSION:
            if self.mission.state in (MissionState.NOT_STARTED, MissionState.PAUSED):
                self.mission.activate(state, self.home_ned_m, t_s)
            sp = self.mission.update(state, self.home_ned_m, landed, t_s, dt_s)
            if self.mission.wants_rtl:
                self.mission.wants_rtl = False
                if not landed:
                    self.return_to_launch(state, t_s)
            return sp if sp is not None else IdleSetpoint()
        if mode == FlightMode.RTL:
            sp = self.rtl.update(state, landed, t_s, dt_s)
            return sp if sp is not None else IdleSetpoint()
        if mode.is_manual and self.manual.active:
            return self.manual.setpoint(mode, state, landed, t_s, dt_s)
        if landed and mode != FlightMode.TAKEOFF:
            return IdleSetpoint()
        yaw = self._hold_yaw_rad
        if mode == FlightMode.TAKEOFF:
            speed = max(0.1, self.params.get("MPC_TKO_SPEED", 1.5))
            target = self._takeoff_target_down_m
            self._takeoff_z_sp_m = max(target, self._takeoff_z_sp_m - speed * dt_s)
            climbing = self._takeoff_z_sp_m > target
            if not climbing and abs(state.position_ned_m[2] - target) < TAKEOFF_DONE_M:
                self._hold_ned_m = np.array([self._hold_ned_m[0], self._hold_ned_m[1], target])
                self._set_hold_nav(self._hold_ned_m, yaw)
                self._switch(FlightMode.HOLD)
            vz = -speed if climbing else 0.0
            x, y = self._hold_ned_m[:2]
            return PositionSetpoint((x, y, self._takeoff_z_sp_m), (0.0, 0.0, vz), yaw)
        if mode == FlightMode.LAND:
            speed = land_speed_mps(self.params, max(0.0, float(self.home_ned_m[2] - state.position_ned_m[2])))
            x, y = self._hold_ned_m[:2]
            return PositionSetpoint((x, y, math.nan), (0.0, 0.0, speed), yaw)
        if mode == FlightMode.ORBIT and self.orbit is not None:
            pos, vel, acc, oyaw = self.orbit.step(dt_s)
            return PositionSetpoint(tuple(pos), tuple(vel), oyaw, tuple(acc))
        if mode == FlightMode.HOLD:
            return self.hold.follow(state, dt_s)
        return PositionSetpoint(tuple(self._hold_ned_m), (0.0, 0.0, 0.0), yaw)

    # --- helpers -----------------------------------------------------------------------------------------------

    def _offboard_alive(self, t_s: float) -> bool:
        timeout = self.params.get("COM_OF_LOSS_T", 1.0)
        return self._offboard_sp is not None and t_s - self._offboard_sp_t_s <= timeout

    def _capture_hold(self, state: BackendState) -> None:
        """Hold where the vehicle stops: its position plus the horizontal braking distance v|v| / (2 MPC_ACC_HOR)."""
        pos = np.array(state.position_ned_m, dtype=float)
        v = np.asarray(state.velocity_ned_mps, dtype=float)
        speed = float(np.hypot(v[0], v[1]))
        self._hold_ned_m = pos.copy()
        self._hold_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        moving = self.armed and self.landed_state != LandedState.ON_GROUND and speed > 0.3
        if moving:
            self._hold_ned_m[:2] += v[:2] * speed / (2.0 * self.params.get("MPC_ACC_HOR", 3.0))
        self._set_hold_nav(self._hold_ned_m, self._hold_yaw_rad)
        if moving:  # brake along a leg that starts at the current speed (no position step)
            self.hold.new_leg(pos, self._hold_ned_m, speed, velocity_ned=v)
            self.hold.yaw_target = self._hold_yaw_rad

    def _set_hold_nav(self, ned, yaw: float) -> None:
        self.hold.leg = None
        self.hold.hold_ned = np.array(ned, dtype=float)
        self.hold.yaw.yaw = float(yaw)
        self.hold.yaw_target = float(yaw)

    def _leave_mode(self) -> None:
        if self.mode == FlightMode.MISSION:
            self.mission.pause()

    def _switch(self, mode: FlightMode) -> None:
        if mode != self.mode:
            if self.mode == FlightMode.MISSION:
                self.mission.pause()
            self.events.mode_changes += 1
            log.debug("mode %s -> %s", self.mode.name, mode.name)
        self.mode = mode

    def _disarm(self) -> None:
        if self.disarm_listener is not None:  # before the flag drops: who sees "disarmed" finds the log started
            self.disarm_listener()
        self.armed = False
        self.events.disarms += 1
        self.notify(Severity.INFO, "Disarmed")
        if self.mode in (FlightMode.LAND, FlightMode.TAKEOFF, FlightMode.RTL, FlightMode.ORBIT):
            self._switch(FlightMode.HOLD)

    disarm_listener = None  # called after every disarm (the vehicle closes the armed period's ULog)

    def _update_landed(self, state: BackendState, t_s: float) -> None:
        vz = float(state.velocity_ned_mps[2])
        if state.on_ground and abs(vz) < LAND_DETECT_VZ_MPS:
            self._air_since_s = None
            if self._ground_since_s is None:
                self._ground_since_s = t_s
            if self.landed_state != LandedState.ON_GROUND and t_s - self._ground_since_s >= LAND_DETECT_S:
                self.landed_state = LandedState.ON_GROUND
                self._landed_since_s = t_s
        elif not state.on_ground:
            self._ground_since_s = None
            if self._air_since_s is None:
                self._air_since_s = t_s
            if self.landed_state == LandedState.ON_GROUND and t_s - self._air_since_s >= AIRBORNE_DETECT_S:
                self._ever_airborne = True
                self.landed_state = LandedState.IN_AIR
        if self.landed_state != LandedState.ON_GROUND:
            if self.mode == FlightMode.TAKEOFF:
                self.landed_state = LandedState.TAKEOFF
            elif self.mode == FlightMode.LAND or (self.mode == FlightMode.RTL and self.rtl.phase.value == "land"):
                self.landed_state = LandedState.LANDING
            else:
                self.landed_state = LandedState.IN_AIR

    def _auto_disarm_due(self, t_s: float) -> bool:
        if self.landed_state != LandedState.ON_GROUND or self.mode == FlightMode.TAKEOFF:
            return False
        on_ground_s = t_s - self._landed_since_s
        if self._ever_airborne:
            limit = self.params.get("COM_DISARM_LAND", 2.0)
        else:
            limit = self.params.get("COM_DISARM_PRFLT", 10.0)
        return limit > 0 and on_ground_s >= limit
