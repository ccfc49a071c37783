"""Arming, flight modes and the setpoints they produce: the part of PX4's commander and navigator the vehicle needs.

Modes: POSCTL and HOLD keep the position they were entered at (no RC in SITL); TAKEOFF climbs to
MIS_TAKEOFF_ALT above home at MPC_TKO_SPEED, then holds; LAND descends at MPC_LAND_SPEED, detects touchdown
and disarms after COM_DISARM_LAND; OFFBOARD follows the latest offboard setpoint and falls back after
COM_OF_LOSS_T without one (PX4 failsafe, COM_OBL_RC_ACT). Parameters are read live from the store, so a
PARAM_SET takes effect on the next tick.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from px4mix.frames import euler_from_quat
from px4mix.mavlink.backend import BackendState, IdleSetpoint, PositionSetpoint, Setpoint
from px4mix.mavlink.modes import FlightMode, LandedState, OffboardControl
from px4mix.mavlink.params import ParameterStore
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


class Commander:
    def __init__(self, params: ParameterStore):
        self.params = params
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
        self._ever_airborne = False

    # --- requests (from MAVLink commands) -------------------------------------------------------------------

    def arm(self, state: BackendState, t_s: float) -> CommandOutcome:
        if self.armed:
            return ACCEPTED
        if self.landed_state != LandedState.ON_GROUND:
            return _denied("not landed")
        if self.mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            return _denied("offboard setpoints not streaming")
        self.armed = True
        self.events.arms += 1
        self.home_ned_m = np.array(state.position_ned_m, dtype=float)
        self.home_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        self._landed_since_s = t_s
        self._ever_airborne = False
        self._capture_hold(state)
        return ACCEPTED

    def disarm(self, state: BackendState, t_s: float, force: bool = False) -> CommandOutcome:
        if not self.armed:
            return ACCEPTED
        if self.landed_state != LandedState.ON_GROUND and not force:
            return _denied("in air (force with param2=21196)")
        self._disarm()
        return ACCEPTED

    def set_mode(self, mode: FlightMode, state: BackendState, t_s: float) -> CommandOutcome:
        if mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            return _rejected("no offboard setpoint within COM_OF_LOSS_T")
        if mode == FlightMode.TAKEOFF:
            return self.takeoff(state, t_s)
        if mode == FlightMode.LAND and self.landed_state == LandedState.ON_GROUND:
            self._switch(FlightMode.LAND)
            return ACCEPTED
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            self._capture_hold(state)
        self._switch(mode)
        return ACCEPTED

    def takeoff(self, state: BackendState, t_s: float, altitude_above_home_m: float = math.nan) -> CommandOutcome:
        if not self.armed:
            return _rejected("not armed")
        alt = altitude_above_home_m if math.isfinite(altitude_above_home_m) else self.params.get("MIS_TAKEOFF_ALT", 2.5)
        if not 0.0 < alt < 1000.0:
            return _denied(f"takeoff altitude {alt} m out of range")
        self._takeoff_target_down_m = float(self.home_ned_m[2] - alt)
        self._takeoff_z_sp_m = float(state.position_ned_m[2])
        self._hold_ned_m = np.array(state.position_ned_m, dtype=float)
        self._hold_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        self._switch(FlightMode.TAKEOFF)
        return ACCEPTED

    def land(self, state: BackendState, t_s: float) -> CommandOutcome:
        if not self.armed:
            return _rejected("not armed")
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
        self._update_landed(state, t_s)
        if not self.armed:
            return None
        if self.mode == FlightMode.OFFBOARD and not self._offboard_alive(t_s):
            self.events.offboard_failsafes += 1
            action = int(self.params.get("COM_OBL_RC_ACT", 0))
            log.info("offboard lost at t=%.2f s: failsafe %s", t_s, "land" if action == 4 else "hold")
            self._capture_hold(state)
            self._switch(FlightMode.LAND if action in (3, 4) else FlightMode.HOLD)
        if self._auto_disarm_due(t_s):
            self.events.auto_disarms += 1
            self._disarm()
            return None
        mode = self.mode
        if mode == FlightMode.OFFBOARD:
            return self._offboard_sp
        if self.landed_state == LandedState.ON_GROUND and mode != FlightMode.TAKEOFF:
            return IdleSetpoint()
        yaw = self._hold_yaw_rad
        if mode == FlightMode.TAKEOFF:
            speed = max(0.1, self.params.get("MPC_TKO_SPEED", 1.5))
            target = self._takeoff_target_down_m
            self._takeoff_z_sp_m = max(target, self._takeoff_z_sp_m - speed * dt_s)
            climbing = self._takeoff_z_sp_m > target
            if not climbing and abs(state.position_ned_m[2] - target) < TAKEOFF_DONE_M:
                self._hold_ned_m = np.array([self._hold_ned_m[0], self._hold_ned_m[1], target])
                self._switch(FlightMode.HOLD)
            vz = -speed if climbing else 0.0
            x, y = self._hold_ned_m[:2]
            return PositionSetpoint((x, y, self._takeoff_z_sp_m), (0.0, 0.0, vz), yaw)
        if mode == FlightMode.LAND:
            speed = max(0.1, self.params.get("MPC_LAND_SPEED", 0.7))
            x, y = self._hold_ned_m[:2]
            return PositionSetpoint((x, y, math.nan), (0.0, 0.0, speed), yaw)
        return PositionSetpoint(tuple(self._hold_ned_m), (0.0, 0.0, 0.0), yaw)

    # --- helpers -----------------------------------------------------------------------------------------------

    def _offboard_alive(self, t_s: float) -> bool:
        timeout = self.params.get("COM_OF_LOSS_T", 1.0)
        return self._offboard_sp is not None and t_s - self._offboard_sp_t_s <= timeout

    def _capture_hold(self, state: BackendState) -> None:
        self._hold_ned_m = np.array(state.position_ned_m, dtype=float)
        self._hold_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])

    def _switch(self, mode: FlightMode) -> None:
        if mode != self.mode:
            self.events.mode_changes += 1
            log.debug("mode %s -> %s", self.mode.name, mode.name)
        self.mode = mode

    def _disarm(self) -> None:
        self.armed = False
        self.events.disarms += 1
        if self.mode in (FlightMode.LAND, FlightMode.TAKEOFF):
            self._switch(FlightMode.HOLD)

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
            elif self.mode == FlightMode.LAND:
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
