"""PX4's failsafes for the loopback vehicle: data link, manual control, battery, geofence, crash.

Each check latches when it triggers (one action and one STATUSTEXT per event) and re-arms when the condition
clears. Actions by parameter, with PX4's codes and defaults (commander_params.c, navigator/geofence_params.c,
battery_params.c):

* NAV_DLL_ACT (0 off, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm; default 0) after COM_DL_LOSS_T s
  (default 10) without a HEARTBEAT from a ground station (MAV_TYPE_GCS), armed, once a GCS was seen;
* NAV_RCL_ACT (same codes; default 2) after COM_RC_LOSS_T s (0.5) without MANUAL_CONTROL while a stick-driven
  mode (POSCTL, ALTCTL, STABILIZED, MANUAL) is flown on MAVLink sticks;
* battery: state of charge integrated from the measured current over BAT1_CAPACITY (mAh);
  BAT_LOW_THR (0.15) warns, BAT_CRIT_THR (0.07) and BAT_EMERGEN_THR (0.05) act by COM_LOW_BAT_ACT
  (0 warn, 2 land at critical, 3 return at critical and land at emergency; default 0);
* geofence: GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home (0 = off) and the uploaded fence (inside at least one
  inclusion polygon/circle if there are any, inside no exclusion), GF_ACTION (0 none, 1 warn, 2 hold,
  3 return, 4 terminate, 5 land; default 2), only while armed and in the air, DO_FENCE_ENABLE switches it;
* a touchdown faster than CRASH_TOUCHDOWN_MPS marks the vehicle crashed: disarmed and not armable until a
  MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN resets it.
"""

from __future__ import annotations

import enum
import logging
import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.mission_items import FENCE_CIRCLE, FENCE_POLYGON, MissionItem
from px4mix.mavlink.modes import Severity

log = logging.getLogger(__name__)

CRASH_TOUCHDOWN_MPS = 3.0  # a multicopter landing gear survives ~2 m/s; PX4 lands at <= MPC_LAND_SPEED (0.7)


class FailsafeAction(enum.Enum):
    NONE = "none"
    WARN = "warn"
    HOLD = "hold"
    RTL = "rtl"
    LAND = "land"
    TERMINATE = "terminate"
    DISARM = "disarm"


_NAV_ACT = {0: FailsafeAction.NONE, 1: FailsafeAction.HOLD, 2: FailsafeAction.RTL, 3: FailsafeAction.LAND,
            5: FailsafeAction.TERMINATE, 6: FailsafeAction.DISARM}
_GF_ACT = {0: FailsafeAction.NONE, 1: FailsafeAction.WARN, 2: FailsafeAction.HOLD, 3: FailsafeAction.RTL,
           4: FailsafeAction.TERMINATE, 5: FailsafeAction.LAND}


class BatteryEstimator:
    """Charge used, integrated from the measured current (PX4 battery.cpp's discharged_mah)."""

    def __init__(self, params, capacity_mah: float):
        self.params = params
        self.default_capacity_mah = capacity_mah
        self.used_mah = 0.0

    @property
    def capacity_mah(self) -> float:
        c = self.params.get("BAT1_CAPACITY", self.default_capacity_mah)
        return c if c > 0 else self.default_capacity_mah

    def update(self, current_a: float, dt_s: float) -> float:
        if math.isfinite(current_a) and current_a > 0:
            self.used_mah += current_a * dt_s / 3.6
        self.last_remaining = r = self.remaining
        return r

    last_remaining = 1.0  # what the last update() returned (the vehicle's telemetry reads it once a tick)

    @property
    def remaining(self) -> float:
        cap = self.capacity_mah
        return float(min(max(1.0 - self.used_mah / cap, 0.0), 1.0)) if cap > 0 else 1.0

    def reset(self) -> None:
        self.used_mah = 0.0
        self.last_remaining = self.remaining


def _point_in_polygon(p_ne, poly_ne: np.ndarray) -> bool:
    x, y = p_ne
    inside = False
    n = len(poly_ne)
    for i in range(n):
        x1, y1 = poly_ne[i]
        x2, y2 = poly_ne[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < (x2 - x1) * (y - y1) / (y2 - y1) + x1:
            inside = not inside
    return inside


class Fence:
    """An uploaded geofence in NED: inclusion/exclusion polygons and circles."""

    def __init__(self, items: list[MissionItem]):
        from px4mix.mavlink.geo import ned_from_global

        self.inclusions: list = []
        self.exclusions: list = []
        i = 0
        while i < len(items):
            it = items[i]
            ne = ned_from_global(it.lat_deg, it.lon_deg, 0.0)[:2]
            if it.command in FENCE_POLYGON:
                k = int(it.param1)
                poly = np.array([ned_from_global(v.lat_deg, v.lon_deg, 0.0)[:2] for v in items[i:i + k]])
                (self.inclusions if it.command == mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                 else self.exclusions).append(("polygon", poly))
                i += k
                continue
            if it.command in FENCE_CIRCLE:
                (self.inclusions if it.command == mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                 else self.exclusions).append(("circle", (ne, float(it.param1))))
            i += 1

    @staticmethod
    def _contains(shape, p_ne) -> bool:
        kind, geom = shape
        if kind == "circle":
            c, r = geom
            return float(np.hypot(*(np.asarray(p_ne) - c))) <= r
        return _point_in_polygon(p_ne, geom)

    def breached(self, p_ne) -> bool:
        if self.inclusions and not any(self._contains(s, p_ne) for s in self.inclusions):
            return True
        return any(self._contains(s, p_ne) for s in self.exclusions)


class Failsafes:
    def __init__(self, commander, notify):
        self.c = commander
        self.params = commander.params
        self.notify = notify
        self.fence: Fence | None = None
        self.fence_enabled = True
        self.gcs_heartbeat_s: float | None = None
        self.manual_s: float | None = None
        self.battery: BatteryEstimator | None = None
        self.crashed = False
        self.events: list[tuple[float, str, FailsafeAction]] = []
        self._latched: set[str] = set()
        self._air_vz = 0.0
        self._was_on_ground = True

    @property
    def active(self) -> bool:
        """A failsafe is in effect (HEARTBEAT system_status CRITICAL)."""
        return bool(self._latched & {"dll", "rcl", "fence", "bat_critical", "bat_emergency"})

    @property
    def fence_breached(self) -> bool:
        return "fence" in self._latched

    def set_fence(self, items: list[MissionItem]) -> None:
        self.fence = Fence(items) if items else None

    def reset(self) -> None:
        self.crashed = False
        self._latched.clear()
        if self.battery is not None:
            self.battery.reset()

    # --- the per-tick checks ----------------------------------------------------------------------------

    def update(self, state, t_s: float, dt_s: float) -> None:
        p = self.params
        rem = None
        if self.battery is not None:
            state.battery_remaining = rem = self.battery.update(state.battery_current_a, dt_s)
        self._check_crash(state, t_s)
        if not self.c.armed:
            self._latched.discard("dll")
            self._latched.discard("rcl")
            self._latched.discard("fence")
            return
        if self.gcs_heartbeat_s is not None:
            lost = t_s - self.gcs_heartbeat_s > p.get("COM_DL_LOSS_T", 10.0)
            self._edge("dll", lost, t_s, _NAV_ACT.get(int(p.get("NAV_DLL_ACT", 0)), FailsafeAction.NONE),
                       "Connection to ground station lost", "Data link regained")
        if self.manual_s is not None and self.c.mode.is_manual:
            lost = t_s - self.manual_s > p.get("COM_RC_LOSS_T", 0.5)
            self._edge("rcl", lost, t_s, _NAV_ACT.get(int(p.get("NAV_RCL_ACT", 2)), FailsafeAction.RTL),
                       "Manual control lost", "Manual control regained")
        if rem is not None:
            self._check_battery(t_s, rem)
        if self.c.in_air:
            self._check_fence(state, t_s)

    def _edge(self, key: str, cond: bool, t_s: float, action: FailsafeAction, text: str, cleared: str) -> None:
        if cond and key not in self._latched:
            self._latched.add(key)
            self._act(t_s, key, action, text)
        elif not cond and key in self._latched:
            self._latched.discard(key)
            self.notify(Severity.INFO, cleared)

    def _act(self, t_s: float, key: str, action: FailsafeAction, text: str) -> None:
        self.events.append((t_s, key, action))
        suffix = {FailsafeAction.NONE: "", FailsafeAction.WARN: "", FailsafeAction.HOLD: ": holding",
                  FailsafeAction.RTL: ": returning", FailsafeAction.LAND: ": landing",
                  FailsafeAction.TERMINATE: ": terminating flight", FailsafeAction.DISARM: ": disarming"}[action]
        sev = Severity.WARNING if action in (FailsafeAction.NONE, FailsafeAction.WARN) else Severity.CRITICAL
        self.notify(sev, f"Failsafe: {text}{suffix}")
        log.info("failsafe %s at t=%.2f s: %s", key, t_s, action.value)
        self.c.failsafe_action(action)

    def _check_battery(self, t_s: float, rem: float) -> None:
        p = self.params
        act = int(p.get("COM_LOW_BAT_ACT", 0))
        if rem <= p.get("BAT_EMERGEN_THR", 0.05) and "bat_emergency" not in self._latched:
            self._latched |= {"bat_emergency", "bat_critical", "bat_low"}
            action = FailsafeAction.LAND if act in (2, 3) else FailsafeAction.WARN
            self._act(t_s, "bat_emergency", action, f"Emergency battery level {100 * rem:.0f} %")
        elif rem <= p.get("BAT_CRIT_THR", 0.07) and "bat_critical" not in self._latched:
            self._latched |= {"bat_critical", "bat_low"}
            action = {2: FailsafeAction.LAND, 3: FailsafeAction.RTL}.get(act, FailsafeAction.WARN)
            self._act(t_s, "bat_critical", action, f"Critical battery level {100 * rem:.0f} %")
        elif rem <= p.get("BAT_LOW_THR", 0.15) and "bat_low" not in self._latched:
            self._latched.add("bat_low")
            self._act(t_s, "bat_low", FailsafeAction.WARN, f"Low battery level {100 * rem:.0f} %, return advised")

    def _check_fence(self, state, t_s: float) -> None:
        if not self.fence_enabled:
            return
        p = self.params
        n, e, d = (float(v) for v in state.position_ned_m)  # every tick in the air: Python floats, not numpy
        hn, he, hd = (float(v) for v in self.c.home_ned_m)
        why = ""
        hor, ver = p.get("GF_MAX_HOR_DIST", 0.0), p.get("GF_MAX_VER_DIST", 0.0)
        dist = math.hypot(n - hn, e - he)
        if hor > 0 and dist > hor:
            why = f"{dist:.1f} m from home > GF_MAX_HOR_DIST {hor:g} m"
        elif ver > 0 and hd - d > ver:
            why = f"{hd - d:.1f} m above home > GF_MAX_VER_DIST {ver:g} m"
        elif self.fence is not None and self.fence.breached(np.array([n, e])):
            why = "outside the uploaded fence"
        if why and "fence" not in self._latched:
            action = _GF_ACT.get(int(p.get("GF_ACTION", 2)), FailsafeAction.HOLD)
            self._latched.add("fence")
            self._act(t_s, "fence", action, f"Geofence breached ({why})")
        elif not why and "fence" in self._latched:
            self._latched.discard("fence")
            self.notify(Severity.INFO, "Geofence: back inside")

    def _check_crash(self, state, t_s: float) -> None:
        on_ground = bool(state.on_ground)
        if not on_ground:
            self._air_vz = float(state.velocity_ned_mps[2])
        elif not self._was_on_ground and self._air_vz > CRASH_TOUCHDOWN_MPS and not self.crashed:
            self.crashed = True
            self.events.append((t_s, "crash", FailsafeAction.DISARM))
            self.notify(Severity.EMERGENCY, f"Crash detected: touchdown at {self._air_vz:.1f} m/s; "
                                            "reboot the vehicle to reset")
            self.c.failsafe_action(FailsafeAction.DISARM)
        self._was_on_ground = on_ground
