"""MAVSDK-Python 4.1.0 (native asyncio API) against the simulated vehicle over UDP on 127.0.0.1 in lockstep:
a 4-waypoint mission with a speed change and a loiter flown in AUTO.MISSION (uploaded, downloaded back, paused,
resumed), RTL and the landing at home, then the flight's ULog downloaded with the log_files plugin, checked against
the FTP-served file (CRC32) and read with pyulog; and the geofence (hold) and low-battery (land) failsafes,
announced in STATUSTEXT."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.ftp import FtpAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point
from mavsdk.plugins.mission_raw import MissionItem
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.geo import global_from_ned
from px4mix.mavlink.modes import FlightMode
from test_mavlink_support import served_vehicle, until as _until

SPEED = 4.0  # simulated seconds per wall second (MAVSDK's own timeouts are wall-clock)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


async def _until_true(pred, timeout_s: float, what: str):
    """Poll a condition on the in-process vehicle (its state, not telemetry) until it holds."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _item(seq, cmd, n=0.0, e=0.0, alt=6.0, p1=0.0, p2=0.0, p4=math.nan, frame=REL):
    lat, lon, _ = global_from_ned([n, e, 0.0])
    return MissionItem(seq, frame, cmd, 1 if seq == 0 else 0, 1, p1, p2, 0.0, p4, int(round(lat * 1e7)),
                       int(round(lon * 1e7)), alt, 0)


MISSION = [_item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=6.0),
           _item(1, mav.MAV_CMD_NAV_WAYPOINT, 15, 0, p2=1.0),
           _item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=4.0, frame=mav.MAV_FRAME_MISSION),
           _item(3, mav.MAV_CMD_NAV_WAYPOINT, 15, 12, p2=1.0, p4=90.0),
           _item(4, mav.MAV_CMD_NAV_LOITER_TIME, 5, 12, p1=2.0),
           _item(5, mav.MAV_CMD_NAV_WAYPOINT, 5, 4, 7.0, p2=1.0),
           _item(6, mav.MAV_CMD_NAV_WAYPOINT, 2, 2, 7.0, p2=1.0),
           _item(7, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mav.MAV_FRAME_MISSION)]


async def _connect(port):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.__aenter__()
    await m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=10.0)
    assert system is not None
    return m, system


@pytest.mark.slow
def test_mavsdk_mission_rtl_and_log_download(tmp_path):
    with served_vehicle(speed=SPEED, log_dir=tmp_path / "vehicle_logs") as (port, holder):
        asyncio.run(asyncio.wait_for(_mission(port, holder, tmp_path), 150))
    veh = holder["vehicle"]
    assert veh.stats.internal_errors == 0 and veh.stats.bad_data == 0


async def _mission(port, holder, tmp_path):
    m, system = await _connect(port)
    try:
        tel, act, par = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        raw, logs, ftp = MissionRawAsync(system), LogFilesAsync(system), FtpAsync(system)
        veh = holder["vehicle"]
        await _until(tel.health_all_ok, bool, 10, "health")
        for name, value in (("RTL_RETURN_ALT", 10.0), ("RTL_DESCEND_ALT", 5.0), ("NAV_ACC_RAD", 2.0)):
            await par.set_param_float(name, value)
        await raw.upload_mission(MISSION)
        back = await raw.download_mission()
        assert [(i.command, i.x, i.y, i.z, i.param2) for i in back] == \
            [(i.command, i.x, i.y, i.z, i.param2) for i in MISSION]
        await act.arm()
        await raw.start_mission()
        await _until(tel.flight_mode, lambda fm: fm.name == "MISSION", 5, "mission mode")
        # pause on the leg to waypoint 3 (after the speed change), resume
        await _until(raw.mission_progress, lambda p: p.current == 3, 40, "item 3 current")
        await asyncio.sleep(1.0)
        await raw.pause_mission()
        await _until(tel.flight_mode, lambda fm: fm.name == "HOLD", 5, "paused")
        await asyncio.sleep(1.0)
        v = await tel.velocity_ned()
        assert math.hypot(v.north_m_s, v.east_m_s) < 0.8
        await raw.start_mission()
        await _until(tel.flight_mode, lambda fm: fm.name == "RETURN_TO_LAUNCH", 60, "RTL item")
        await _until(tel.in_air, lambda a: not a, 60, "landed")
        await _until(tel.armed, lambda a: not a, 15, "disarmed")
        home = await tel.home()
        pos = await tel.position()
        c = veh.commander
        reached = [r.seq for r in c.mission.reached]
        assert reached == list(range(len(MISSION)))
        for r in c.mission.reached:
            if r.target_ned_m:
                assert np.hypot(*(np.array(r.position_ned_m) - r.target_ned_m)[:2]) <= r.acceptance_m + 1e-6, r
        north_east = veh.state.position_ned_m[:2] - c.home_ned_m[:2]
        assert np.hypot(*north_east) < 1.0  # landed at home
        assert abs(pos.relative_altitude_m) < 0.1 and abs(pos.latitude_deg - home.latitude_deg) < 1e-5

        # the armed period's ULog: log protocol, then FTP; pyulog reads it
        await asyncio.get_running_loop().run_in_executor(None, holder["log_store"].wait)
        entries = await asyncio.wait_for(logs.get_entries(), 20)
        assert len(entries) == 1 and entries[0].size_bytes > 10_000
        path = tmp_path / "flight.ulg"
        async for result, progress in logs.download_log_file(entries[0], str(path)):
            pass
        listing = await ftp.list_directory("/fs/microsd/log")
        day = [e.name for e in listing.entries]
        assert len(day) == 1
        files = (await ftp.list_directory(f"/fs/microsd/log/{day[0]}")).entries
        assert len(files) == 1 and files[0].size_bytes == entries[0].size_bytes
        # the file FTP serves is the one the log protocol delivered (MAVLink FTP CRC32)
        assert await ftp.are_files_identical(str(path), f"/fs/microsd/log/{day[0]}/{files[0].name}")
    finally:
        await m.__aexit__(None, None, None)
    assert path.read_bytes() == holder["log_store"].entries[0].path.read_bytes()
    from pyulog import ULog

    ulog = ULog(str(path), ["vehicle_local_position"])
    lp = ulog.get_dataset("vehicle_local_position").data
    t = lp["timestamp"] * 1e-6
    height = -(lp["z"] - lp["z"][0])
    assert height.max() == pytest.approx(10.0, abs=0.5)  # RTL_RETURN_ALT
    assert lp["x"].max() == pytest.approx(15.0, abs=1.5) and lp["y"].max() == pytest.approx(12.0, abs=1.5)
    assert 30.0 < t[-1] - t[0] < 120.0 and abs(height[-1]) < 0.1  # the armed period, ending on the ground


@pytest.mark.slow
def test_mavsdk_geofence_and_battery_failsafes():
    with served_vehicle(speed=SPEED) as (port, holder):
        asyncio.run(asyncio.wait_for(_failsafes(port, holder), 120))


async def _failsafes(port, holder):
    m, system = await _connect(port)
    texts: list[str] = []
    try:
        tel, act, par, fence = TelemetryAsync(system), ActionAsync(system), ParamAsync(system), GeofenceAsync(system)
        veh = holder["vehicle"]

        async def collect():
            async for st in tel.subscribe_status_text():
                texts.append(st.text)

        task = asyncio.ensure_future(collect())
        await _until(tel.health_all_ok, bool, 10, "health")
        home = await tel.position()
        # geofence: a 20 m inclusion circle around home, GF_ACTION 2 (hold)
        await fence.upload_geofence(GeofenceData([], [Circle(Point(home.latitude_deg, home.longitude_deg), 20.0,
                                                                  FenceType.INCLUSION)]))
        await par.set_param_float("MIS_TAKEOFF_ALT", 4.0)
        await act.arm()
        await act.takeoff()
        await _until(tel.position, lambda p: p.relative_altitude_m > 3.8, 20, "takeoff")
        lat, lon, _ = global_from_ned([40.0, 0.0, 0.0])
        await act.goto_location(lat, lon, home.absolute_altitude_m + 4.0, 0.0)
        fs = veh.commander.failsafes
        await _until_true(lambda: any(k == "fence" for _, k, _ in fs.events), 30, "fence breach")
        # the breach stops the vehicle short of the target, just outside the 20 m circle
        await _until_true(lambda: abs(float(veh.state.velocity_ned_mps[0])) < 0.2, 20, "stopped")
        await asyncio.sleep(0.5)
        n = veh.state.position_ned_m[0] - veh.commander.home_ned_m[0]
        assert 20.0 < n < 26.0 and veh.commander.mode == FlightMode.HOLD
        assert any(t.startswith("Failsafe: Geofence breached") for _, _, t in veh.statustexts)
        # back inside; then a small battery drains to the critical level -> land (COM_LOW_BAT_ACT 2)
        await act.goto_location(*global_from_ned([5.0, 0.0, 0.0])[:2], home.absolute_altitude_m + 4.0, 0.0)
        await _until_true(lambda: abs(veh.state.position_ned_m[0] - 5.0) < 0.5, 30, "back inside")
        await par.set_param_int("COM_LOW_BAT_ACT", 2)
        used = veh.commander.failsafes.battery.used_mah
        await par.set_param_float("BAT1_CAPACITY", used / 0.8)  # 20 % left
        await _until(tel.battery, lambda b: b.remaining_percent < 15.0, 30, "low battery")
        await _until(tel.flight_mode, lambda fm: fm.name == "LAND", 40, "battery failsafe landing")
        await _until(tel.armed, lambda a: not a, 60, "landed and disarmed")
        await asyncio.sleep(0.5)
        task.cancel()
    finally:
        await m.__aexit__(None, None, None)
    joined = " | ".join(texts)
    assert "Geofence breached" in joined and "Low battery level" in joined and "Critical battery level" in joined
    keys = [k for _, k, _ in veh.commander.failsafes.events]
    assert keys[:3] == ["fence", "bat_low", "bat_critical"]
    landed = veh.state.position_ned_m - veh.commander.home_ned_m
    assert np.hypot(landed[0] - 5.0, landed[1]) < 1.0 and abs(landed[2]) < 0.05  # landed where it was
    assert veh.commander.mode == FlightMode.HOLD and not veh.commander.armed
