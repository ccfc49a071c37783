"""MAVSDK-Python 4.1.0 (native binding, asyncio API: mavsdk.asyncio.Mavsdk + mavsdk.asyncio.plugins.*) flies the
simulated vehicle over UDP on 127.0.0.1. Every step checks the vehicle really did what was commanded."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

import mavsdk  # a core dependency: never skipped

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import Attitude, PositionNedYaw  # noqa: E402

from px4mix.mavlink.modes import FlightMode  # noqa: E402
from test_mavlink_support import served_vehicle, until as _until  # noqa: E402

SPEED = 2.0  # simulated seconds per wall second: MAVSDK's own timeouts are wall-clock


def test_mavsdk_version_is_the_pinned_native_binding():
    assert mavsdk.__version__ == "4.1.0"


def test_mavsdk_full_flight():
    with served_vehicle(speed=SPEED) as (port, holder):
        asyncio.run(asyncio.wait_for(_flight(port, holder), 90))
    veh = holder["vehicle"]
    assert veh.stats.bad_data == 0 and veh.stats.internal_errors == 0


async def _flight(port: int, holder: dict) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None, "no autopilot discovered"
        tel, act, par, off = TelemetryAsync(system), ActionAsync(system), ParamAsync(system), OffboardAsync(system)
        veh = holder["vehicle"]

        # telemetry: position at the PX4 SITL home, level attitude, full battery, motors at the disarmed PWM
        pos = await _until(tel.position, lambda p: math.isfinite(p.latitude_deg), 10, "position")
        assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6)
        assert pos.longitude_deg == pytest.approx(8.545594, abs=1e-6)
        assert abs(pos.relative_altitude_m) < 0.05
        att = await _until(tel.attitude_euler, lambda a: math.isfinite(a.roll_deg), 5, "attitude")
        assert abs(att.roll_deg) < 0.5 and abs(att.pitch_deg) < 0.5
        bat = await _until(tel.battery, lambda b: b.voltage_v > 0, 5, "battery")
        assert bat.voltage_v == pytest.approx(4 * 4.05, abs=0.05) and bat.remaining_percent > 99
        aos = await _until(tel.actuator_output_status, lambda a: a.active > 0, 5, "actuator outputs")
        assert list(aos.actuator[:4]) == [900.0] * 4

        # parameters: int32 bytewise and float, get and set; the set value changes the flight below
        assert await par.get_param_int("CA_ROTOR_COUNT") == 4
        assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        await par.set_param_float("MIS_TAKEOFF_ALT", 3.0)
        assert veh.params["MIS_TAKEOFF_ALT"] == pytest.approx(3.0)
        assert await act.get_takeoff_altitude() == pytest.approx(3.0)

        # arm + takeoff: climbs to the new MIS_TAKEOFF_ALT and holds
        await act.arm()
        await _until(tel.armed, bool, 5, "armed")
        await act.takeoff()
        await _until(tel.in_air, bool, 10, "in air")
        pos = await _until(tel.position, lambda p: abs(p.relative_altitude_m - 3.0) < 0.15, 15, "takeoff altitude")
        await _until(tel.flight_mode, lambda fm: fm.name == "HOLD", 5, "hold after takeoff")
        aos = await _until(tel.actuator_output_status, lambda a: all(1300 < x < 1700 for x in a.actuator[:4]), 3,
                           "hover PWM")  # 1000 + 1000 * ~0.49

        # offboard position: 3 m north, 1 m east at 3 m altitude
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.08, 0.0))
        await off.start()
        await _until(tel.flight_mode, lambda fm: fm.name == "OFFBOARD", 5, "offboard mode")
        await off.set_position_ned(PositionNedYaw(3.0, 1.0, -3.08, 0.0))
        pv = await _until(tel.position_velocity_ned,
                          lambda p: abs(p.position.north_m - 3.0) < 0.1 and abs(p.position.east_m - 1.0) < 0.1
                          and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.1, 20, "offboard position")
        assert abs(pv.position.down_m + 3.08) < 0.15

        # offboard attitude: 10 deg roll at hover thrust -> the vehicle rolls and accelerates east
        hover = float(veh.backend.vehicle.hover_thrust)
        east0 = pv.velocity.east_m_s
        await off.set_attitude(Attitude(10.0, 0.0, 0.0, hover))
        att = await _until(tel.attitude_euler, lambda a: abs(a.roll_deg - 10.0) < 1.0, 5, "roll 10 deg")
        assert abs(att.pitch_deg) < 1.0
        await _until(tel.velocity_ned, lambda v: v.east_m_s - east0 > 0.5, 5, "eastward acceleration")
        await off.set_position_ned(PositionNedYaw(3.0, 1.0, -3.08, 0.0))  # back to a position hold
        await asyncio.sleep(1.0)
        await off.stop()
        await _until(tel.flight_mode, lambda fm: fm.name == "HOLD", 5, "hold after offboard stop")

        # land: descends, lands, auto-disarms (COM_DISARM_LAND); disarm is then accepted too
        await act.land()
        await _until(tel.flight_mode, lambda fm: fm.name == "LAND", 5, "land mode")
        await _until(tel.in_air, lambda a: not a, 25, "landed")
        pos = await tel.position()
        assert abs(pos.relative_altitude_m) < 0.1
        await _until(tel.armed, lambda a: not a, 10, "disarmed")
        await act.disarm()
        assert veh.commander.mode == FlightMode.HOLD and not veh.commander.armed
        assert veh.commander.events.offboard_failsafes == 0
