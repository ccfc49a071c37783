"""Mission feasibility as PX4's navigator checks it (navigator/MissionFeasibility, multicopter checks).

A mission upload is acknowledged MAV_MISSION_ACCEPTED whatever its content (the protocol only checks each
item); the plan is then checked as a whole and, if infeasible, PX4 says why with a critical STATUSTEXT and
refuses to start it: switching to AUTO.MISSION, or arming in it, is denied with the same reason. The checks
run on the stored plan with the current home, landed state, parameters and fence, so they are repeated when the
mission is started (home moves to where the vehicle arms).

Checks, in PX4's order per item: a mission that starts with a landing while landed; a takeoff whose altitude
is less than 1 m above its acceptance radius (NAV_ACC_RAD: it would be reached at once); a takeoff that is not
the first item with a position; the first item with a position farther than MIS_DIST_1WP from home; after the
last item, the takeoff / landing items MIS_TKO_LAND_REQ requires; and (PX4's geofence check of a mission, with
GF_ACTION not 0) a waypoint outside the uploaded fence or beyond GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home.
Item numbers in the messages are 1-based, as PX4 prints them.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.geo import HOME_ALT_AMSL_M
from px4mix.mavlink.mission_items import GLOBAL_AMSL_FRAMES, NAV_POSITION_COMMANDS, MissionItem

_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
_LAND = mav.MAV_CMD_NAV_LAND


def _has_position(it: MissionItem) -> bool:
    """PX4 MissionBlock::item_contains_position for the commands flown here."""
    return it.command in NAV_POSITION_COMMANDS


def _rel_alt_m(it: MissionItem, home_down_m: float) -> float:
    """Altitude above home of an item (AMSL frames through the SITL home altitude)."""
    if it.frame in GLOBAL_AMSL_FRAMES:
        return it.z - (HOME_ALT_AMSL_M - home_down_m)
    return it.z


def check_mission(items: list[MissionItem], *, home_ned_m, landed: bool, params, fence=None) -> str | None:
    """The reason PX4 would reject ``items`` (first failed check), or None when the mission is feasible."""
    home_n, home_e, home_d = (float(v) for v in home_ned_m)
    acc_rad = params.get("NAV_ACC_RAD", 2.0)
    dist_1wp = params.get("MIS_DIST_1WP", 900.0)
    has_takeoff = has_land = found_position = first_wp_checked = False
    for i, it in enumerate(items):
        k = i + 1
        if i == 0 and it.command == _LAND and landed:
            return "Mission rejected: starts with landing"
        if it.command == _TAKEOFF:
            alt = _rel_alt_m(it, home_d)
            if alt - 1.0 < acc_rad:
                return f"Mission rejected: Takeoff altitude too low! ({alt:.1f} m, minimum {acc_rad + 1.0:.1f} m)"
            has_takeoff = True
            if found_position:
                return "Mission rejected: takeoff not first waypoint item"
        has_land |= it.command == _LAND
        if _has_position(it):
            found_position = True
            target = it.target_ned((home_n, home_e, home_d))
            if dist_1wp > 0 and not first_wp_checked and math.isfinite(target[0]):  # "here" items are at home
                first_wp_checked = True
                d = math.hypot(target[0] - home_n, target[1] - home_e)
                if d >= dist_1wp:
                    return f"First waypoint too far away: {int(d)}m, {int(dist_1wp)} max"
            why = _fence_violation(target, (home_n, home_e, home_d), params, fence)
            if why:
                return f"Mission rejected: Geofence violation for waypoint {k} ({why})"
    req = int(params.get("MIS_TKO_LAND_REQ", 0))
    if req == 1 and not has_takeoff:
        return "Mission rejected: Takeoff waypoint required."
    if req == 2 and not has_land:
        return "Mission rejected: Landing waypoint/pattern required."
    if req == 3 and not (has_takeoff and has_land):
        return "Mission rejected: Takeoff or Landing item missing."
    if req == 4 and has_takeoff != has_land:
        return ("Mission rejected: Add Landing item or remove Takeoff." if has_takeoff else
                "Mission rejected: Add Takeoff item or remove Landing.")
    return None


def _fence_violation(target, home, params, fence) -> str:
    if int(params.get("GF_ACTION", 2)) == 0:
        return ""
    n, e, d = (float(v) for v in target)
    hor, ver = params.get("GF_MAX_HOR_DIST", 0.0), params.get("GF_MAX_VER_DIST", 0.0)
    if math.isfinite(n):
        dist = math.hypot(n - home[0], e - home[1])
        if hor > 0 and dist > hor:
            return f"{dist:.0f} m from home > GF_MAX_HOR_DIST {hor:g} m"
        if fence is not None:
            import numpy as np

            if fence.breached(np.array([n, e])):
                return "outside the uploaded fence"
    if math.isfinite(d) and ver > 0 and home[2] - d > ver:
        return f"{home[2] - d:.0f} m above home > GF_MAX_VER_DIST {ver:g} m"
    return ""
