"""The MAV_CMDs and messages of the automatic modes: RTL, reposition, speed, orbit, mission start/current, fence
enable, flight termination, reboot, pause/continue, SET_POSITION_TARGET_GLOBAL_INT and MANUAL_CONTROL; STATUSTEXT,
PING, GCS heartbeats (the data-link failsafe's input) and the glue between the mission protocol and the navigator.

A mixin of px4mix.mavlink.vehicle.MavlinkVehicle (it uses the vehicle's commander, state and clock). Positions in
COMMAND_LONG are AMSL (PX4); COMMAND_INT gives the frame (relative-altitude frames measure from home).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.backend import PositionSetpoint
from px4mix.mavlink.commander import ACCEPTED, CommandOutcome
from px4mix.mavlink.geo import ned_from_global
from px4mix.mavlink.modes import FlightMode, MissionType, OffboardControl, Severity

log = logging.getLogger(__name__)

STATUSTEXT_LEN = 50

REL_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def _denied(reason: str) -> CommandOutcome:
    return CommandOutcome(mav.MAV_RESULT_DENIED, reason)


class NavigationCommands:
    def navigation_commands(self) -> dict:
        return {
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, ls, f: self.commander.return_to_launch(self._state, self._t_s),
            mav.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mav.MAV_CMD_DO_CHANGE_SPEED: lambda p, ls, f: self.commander.change_speed(p[1]),
            mav.MAV_CMD_DO_ORBIT: self._cmd_orbit,
            mav.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mav.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mav.MAV_CMD_DO_FENCE_ENABLE: self._cmd_fence_enable,
            mav.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_flight_termination,
            mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
            mav.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause_continue,
        }

    # --- geometry --------------------------------------------------------------------------------------------

    def _target_ned(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> np.ndarray:
        """NED of a command's position; NaN where it keeps the current value (NaN or 0/0 lat/lon, NaN alt)."""
        out = np.full(3, np.nan)
        if math.isfinite(lat_deg) and math.isfinite(lon_deg) and not (lat_deg == 0 and lon_deg == 0):
            if abs(lat_deg) > 90 or abs(lon_deg) > 180:
                raise ValueError(f"latitude/longitude {lat_deg}, {lon_deg} out of range")
            out[:2] = ned_from_global(lat_deg, lon_deg, 0.0)[:2]
        if math.isfinite(alt_m):
            out[2] = (float(self.commander.home_ned_m[2]) - alt_m if frame in REL_FRAMES
                      else -(alt_m - self.telemetry._geo(np.zeros(3))[2]))
        return out

    # --- commands ----------------------------------------------------------------------------------------

    def _cmd_reposition(self, p, ls, followups) -> CommandOutcome:
        tgt = self._target_ned(p[4], p[5], p[6], self._command_frame)
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
        return self.commander.reposition(self._state, tgt, p[0], yaw)

    def _cmd_orbit(self, p, ls, followups) -> CommandOutcome:
        center = self._target_ned(p[4], p[5], p[6], self._command_frame)
        return self.commander.start_orbit(self._state, center, p[0], p[1])

    def _cmd_mission_start(self, p, ls, followups) -> CommandOutcome:
        runner = self.commander.mission
        first = int(p[0]) if math.isfinite(p[0]) else 0
        if runner.items and first > 0 and not runner.set_current(first):
            return _denied(f"Mission start rejected: item {first} not in the mission")
        return self.commander.set_mode(FlightMode.MISSION, self._state, self._t_s)

    def _cmd_set_mission_current(self, p, ls, followups) -> CommandOutcome:
        runner = self.commander.mission
        seq = int(p[0]) if math.isfinite(p[0]) else -1
        if p[1] == 1.0:
            runner._jumps = {}
        if seq == -1:
            return ACCEPTED
        if not runner.set_current(seq):
            return _denied(f"Mission set current rejected: item {seq} not in the mission ({len(runner.items)} items)")
        return ACCEPTED

    def _cmd_fence_enable(self, p, ls, followups) -> CommandOutcome:
        if p[0] not in (0.0, 1.0):
            return _denied(f"Fence enable: param1 {p[0]} is neither 0 nor 1")
        self.commander.failsafes.fence_enabled = p[0] == 1.0
        self.notify(Severity.INFO, f"Geofence {'enabled' if p[0] == 1.0 else 'disabled'}")
        return ACCEPTED

    def _cmd_flight_termination(self, p, ls, followups) -> CommandOutcome:
        if not p[0] > 0.5:
            return ACCEPTED
        self.notify(Severity.EMERGENCY, "Flight termination: motors off")
        from px4mix.mavlink.failsafe import FailsafeAction

        self.commander.failsafe_action(FailsafeAction.TERMINATE)
        return ACCEPTED

    def _cmd_reboot(self, p, ls, followups) -> CommandOutcome:
        if p[0] != 1.0:
            return CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, "Only an autopilot reboot (param1 = 1) is supported")
        if self.commander.armed:
            return _denied("Reboot rejected: armed")
        self.backend.reset()
        self.commander.reset()
        self._state = self.backend.state()
        self.commander.home_ned_m = np.array(self._state.position_ned_m, dtype=float)
        self.notify(Severity.INFO, "Rebooted: vehicle reset on the ground at home")
        return ACCEPTED

    def _cmd_pause_continue(self, p, ls, followups) -> CommandOutcome:
        c = self.commander
        if p[0] == 0.0:
            return c.set_mode(FlightMode.HOLD, self._state, self._t_s)
        if p[0] == 1.0:
            return c.set_mode(FlightMode.MISSION, self._state, self._t_s)
        return _denied(f"Pause/continue: param1 {p[0]} is neither 0 nor 1")

    # --- messages ----------------------------------------------------------------------------------------

    def _on_set_position_target_global(self, ls, peer, m) -> None:
        """OFFBOARD: a position setpoint; HOLD: a reposition. Only positions (type_mask bits 0-2 clear)."""
        if m.type_mask & 0b111 or m.coordinate_frame not in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                              mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return
        tgt = self._target_ned(m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt, m.coordinate_frame)
        if not np.all(np.isfinite(tgt)):
            return
        yaw = m.yaw if not m.type_mask & (1 << 10) and math.isfinite(m.yaw) else math.nan
        c = self.commander
        if c.mode == FlightMode.OFFBOARD or c.mode != FlightMode.HOLD:
            c.offboard_setpoint(PositionSetpoint(tuple(tgt), (0.0, 0.0, 0.0), yaw), OffboardControl.POSITION, self._t_s)
        else:
            c.reposition(self._state, tgt, math.nan, yaw)

    def _on_manual_control(self, ls, peer, m) -> None:
        c = self.commander
        c.manual.on_message(m, self._t_s)
        c.failsafes.manual_s = self._t_s

    # --- PING and heartbeats ------------------------------------------------------------------------------

    def _on_ping(self, ls, peer, m) -> None:
        if m.target_system == 0 and m.target_component == 0:  # a request (a reply names its target)
            self._send(ls, mav.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()), peer)

    def _on_heartbeat(self, ls, peer, m) -> None:
        if m.type == mav.MAV_TYPE_GCS:
            self.commander.failsafes.gcs_heartbeat_s = self._t_s

    # --- STATUSTEXT ------------------------------------------------------------------------------------------

    def notify(self, severity: Severity, text: str) -> None:
        """Send ``text`` as STATUSTEXT on every link (chunked by 50 characters with a shared id when longer)."""
        self.statustexts.append((self._t_s, Severity(severity), text))
        log.info("STATUSTEXT %s: %s", Severity(severity).name, text)
        data = text.encode("ascii", "replace")
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, max(len(data), 1), STATUSTEXT_LEN)]
        sid = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1
            sid = self._statustext_id
        for i, chunk in enumerate(chunks):
            msg = mav.MAVLink_statustext_message(int(severity), chunk, sid, i)
            for ls in self._links:
                self._send(ls, msg, None)

    # --- missions ------------------------------------------------------------------------------------------

    def _on_plan_changed(self, mission_type: MissionType, current) -> None:
        items = self.missions.plans[mission_type]
        c = self.commander
        if mission_type == MissionType.MISSION:
            c.mission.set_items(items, current)
            why = c.mission_infeasible(c.home_ned_m if c.armed else self._state.position_ned_m) if items else None
            if why:  # accepted on the wire, announced, and refused when started (PX4 navigator)
                self.notify(Severity.CRITICAL, why)
        elif mission_type == MissionType.FENCE:
            c.failsafes.set_fence(items)
        else:
            c.rally_ned = [it.target_ned(c.home_ned_m) for it in items]

    def _mission_current_message(self, s):
        r = self.commander.mission
        total = len(r.items)
        mode = 1 if self.commander.mode == FlightMode.MISSION else 2
        return mav.MAVLink_mission_current_message(min(r.current, 0xFFFF), total, int(r.state), mode)

    def _on_mission_current(self) -> None:
        self.missions.current_seq = self.commander.mission.current
        self._broadcast(mav.MAVLINK_MSG_ID_MISSION_CURRENT)

    def _on_mission_reached(self, seq: int) -> None:
        for ls in self._links:
            self._send(ls, mav.MAVLink_mission_item_reached_message(seq), None)

    def _on_mission_set_current(self, ls, peer, m) -> None:
        if not self.commander.mission.set_current(int(m.seq)):
            self.notify(Severity.CRITICAL, f"Mission set current rejected: item {m.seq} not in the mission "
                                           f"({len(self.commander.mission.items)} items)")
            self._send_built(ls, mav.MAVLINK_MSG_ID_MISSION_CURRENT, peer)

    def _on_disarmed(self) -> None:
        if self.log_store is not None:
            self.log_store.close_period(self, self._t_s)


def hardware_uid(vehicle_name: str, sysid: int) -> int:
    """AUTOPILOT_VERSION.uid: 64 bits of SHA-256("px4mix/<vehicle>/<sysid>"), the same every run of that vehicle."""
    import hashlib

    digest = hashlib.sha256(f"px4mix/{vehicle_name}/{sysid}".encode()).digest()
    return int.from_bytes(digest[:8], "little") or 1
