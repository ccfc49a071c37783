"""MAVLink messages built from the backend state: what PX4 streams, in PX4's units and conventions."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.frames import EARTH_RADIUS_M
from px4mix.mavlink.backend import BackendState
from px4mix.mavlink.commander import Commander
from px4mix.mavlink.modes import FlightMode
from px4mix.mavlink.params import ParameterStore
from px4mix.vehicle import VehicleDescription

from px4mix.mavlink.geo import HOME_ALT_AMSL_M, HOME_LAT_DEG, HOME_LON_DEG  # noqa: E402,F401 (re-exported)

# Earth magnetic field at the SITL home, NED, gauss (WMM 2020 for 47.4 N 8.5 E: 0.216 N, 0.018 E, 0.424 D).
MAG_NED_GAUSS = np.array([0.216, 0.018, 0.424])
# ISA troposphere: p = 101325 (1 - 2.25577e-5 h)^5.25588 Pa, h in m (ICAO standard atmosphere).
ISA_P0_PA = 101325.0
PX4_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reported as PX4 v1.15.0 release
PWM_DISARMED_US = 900  # PWM_MAIN_DISn default
PWM_MIN_US, PWM_MAX_US = 1000, 2000  # PWM_MAIN_MINn / MAXn defaults: output = 1000 + 1000 * command

SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
           | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
           | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | mav.MAV_PROTOCOL_CAPABILITY_FTP | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)

_MAV_TYPE_BY_ROTORS = {3: mav.MAV_TYPE_TRICOPTER, 4: mav.MAV_TYPE_QUADROTOR, 6: mav.MAV_TYPE_HEXAROTOR,
                       8: mav.MAV_TYPE_OCTOROTOR}


_LAT0, _LON0 = math.radians(HOME_LAT_DEG), math.radians(HOME_LON_DEG)
_SIN_LAT0, _COS_LAT0 = math.sin(_LAT0), math.cos(_LAT0)


def _geodetic(n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a NED point about the SITL home: px4mix.frames.local_ned_to_geodetic's
    azimuthal-equidistant inverse on Python floats (telemetry builds it up to 100 times a simulated second)."""
    x, y = n_m / EARTH_RADIUS_M, e_m / EARTH_RADIUS_M
    c = math.sqrt(x * x + y * y)
    if c > 1e-15:
        sc, cc = math.sin(c), math.cos(c)
        lat = math.asin(max(-1.0, min(1.0, cc * _SIN_LAT0 + x * sc * _COS_LAT0 / c)))
        lon = _LON0 + math.atan2(y * sc, c * _COS_LAT0 * cc - x * _SIN_LAT0 * sc)
    else:
        lat, lon = _LAT0, _LON0
    return math.degrees(lat), math.degrees(lon), HOME_ALT_AMSL_M - d_m


def _euler(q_wxyz) -> tuple[float, float, float]:
    """ZYX (roll, pitch, yaw) rad of a unit-normalised q_wxyz (px4mix.frames.euler_from_quat on Python floats)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(min(max(2 * (w * y - z * x), -1.0), 1.0)),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _ned_to_frd(q_wxyz, v_ned) -> tuple[float, float, float]:
    """R(q)^T v: a NED vector in body FRD axes (px4mix.frames.rotate_ned_to_frd on Python floats)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    n2 = w * w + x * x + y * y + z * z
    w, x, y, z = (v / math.sqrt(n2) for v in (w, x, y, z))
    a, b, c = (float(v) for v in v_ned)
    return ((1 - 2 * (y * y + z * z)) * a + 2 * (x * y + w * z) * b + 2 * (x * z - w * y) * c,
            2 * (x * y - w * z) * a + (1 - 2 * (x * x + z * z)) * b + 2 * (y * z + w * x) * c,
            2 * (x * z + w * y) * a + 2 * (y * z - w * x) * b + (1 - 2 * (x * x + y * y)) * c)


def _i16(x: float) -> int:
    """round() into int16 range (np.clip on a scalar costs ~10x more)."""
    return min(max(int(round(x)), -32768), 32767)


def pressure_pa_at(alt_amsl_m: float) -> float:
    return ISA_P0_PA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


@dataclass
class TelemetryContext:
    vehicle: VehicleDescription
    commander: Commander
    params: ParameterStore
    sysid: int = 1
    uid: int = 0x50584D495800_0001  # "PXMIX" + instance; AUTOPILOT_VERSION.uid


class TelemetryBuilder:
    """Turns (state, commander) into MAVLink messages; one method per message id."""

    def __init__(self, ctx: TelemetryContext):
        self.ctx = ctx
        self.mav_type = _MAV_TYPE_BY_ROTORS.get(ctx.vehicle.rotor_count, mav.MAV_TYPE_QUADROTOR)
        self._cache = None
        self._home_cache = None
        self.builders = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mav.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mav.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self.actuator_output_status,
            mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.servo_output_raw,
            mav.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def build(self, msg_id: int, s: BackendState):
        fn = self.builders.get(msg_id)
        return fn(s) if fn is not None else None

    def _derived(self, s: BackendState) -> tuple:
        """(lat, lon, alt_amsl, euler rpy, home alt) of a state, computed once per state (several messages use them)."""
        cache = self._cache
        if cache is not None and cache[0] is s and cache[2] == s.t_s:
            return cache[1]
        lat, lon, alt = self._geo(s.position_ned_m)
        home = self.ctx.commander.home_ned_m
        if self._home_cache is None or not np.array_equal(self._home_cache[0], home):
            self._home_cache = (np.array(home, dtype=float), self._geo(home))
        vals = (lat, lon, alt, _euler(s.q_wxyz), self._home_cache[1][2])
        self._cache = (s, vals, s.t_s)
        return vals

    # --- helpers -------------------------------------------------------------------------------------------

    @staticmethod
    def _boot_ms(s: BackendState) -> int:
        return int(s.t_s * 1000.0) & 0xFFFFFFFF

    @staticmethod
    def _usec(s: BackendState) -> int:
        return int(s.t_s * 1e6)

    def _geo(self, ned_m) -> tuple[float, float, float]:
        n, e, d = (float(v) for v in ned_m)
        return _geodetic(n, e, d)

    def _pwm(self, s: BackendState) -> list[float]:
        cmds = s.motor_commands
        if not s.armed:
            return [float(PWM_DISARMED_US)] * len(cmds)
        return [PWM_MIN_US + (PWM_MAX_US - PWM_MIN_US) * min(max(float(c), 0.0), 1.0) if c == c else float(PWM_MIN_US)
                for c in cmds]

    # --- messages ------------------------------------------------------------------------------------------

    def heartbeat(self, s: BackendState):
        c = self.ctx.commander
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode.is_auto:
            base |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        elif c.mode in (FlightMode.OFFBOARD, FlightMode.ORBIT):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if c.mode.is_manual:
            base |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if c.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if c.armed else mav.MAV_STATE_STANDBY
        if c.failsafes.crashed:
            status = mav.MAV_STATE_EMERGENCY
        elif c.failsafes.active:
            status = mav.MAV_STATE_CRITICAL
        return mav.MAVLink_heartbeat_message(self.mav_type, mav.MAV_AUTOPILOT_PX4, base, c.mode.custom_mode, status, 3)

    def sys_status(self, s: BackendState):
        fs = self.ctx.commander.failsafes
        gf = mav.MAV_SYS_STATUS_GEOFENCE
        present = SENSORS | gf
        enabled = SENSORS | (gf if fs.fence_enabled else 0)
        health = SENSORS | (0 if fs.fence_breached else gf)
        return mav.MAVLink_sys_status_message(
            present, enabled, health, 100, int(round(s.battery_voltage_v * 1000)) & 0xFFFF,
            min(max(int(round(s.battery_current_a * 100)), -1), 32767), min(max(int(round(s.battery_remaining * 100)), 0), 100),
            0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, s: BackendState):
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, int(self.ctx.commander.landed_state))

    def attitude(self, s: BackendState):
        r, p, y = self._derived(s)[3]
        w = s.angular_velocity_frd_radps
        return mav.MAVLink_attitude_message(self._boot_ms(s), r, p, y, w[0], w[1], w[2])

    def attitude_quaternion(self, s: BackendState):
        q, w = s.q_wxyz, s.angular_velocity_frd_radps
        return mav.MAVLink_attitude_quaternion_message(self._boot_ms(s), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)

    def local_position_ned(self, s: BackendState):
        p, v = s.position_ned_m, s.velocity_ned_mps
        return mav.MAVLink_local_position_ned_message(self._boot_ms(s), p[0], p[1], p[2], v[0], v[1], v[2])

    def global_position_int(self, s: BackendState):
        lat, lon, alt, rpy, home_alt = self._derived(s)
        v = s.velocity_ned_mps
        yaw = float(rpy[2])
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        return mav.MAVLink_global_position_int_message(
            self._boot_ms(s), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round((alt - home_alt) * 1000)), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), hdg)

    def home_position(self, s: BackendState):
        h = self.ctx.commander.home_ned_m
        lat, lon, alt = self._geo(h)
        return mav.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                                 h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._usec(s))

    def highres_imu(self, s: BackendState):
        a, w = s.specific_force_frd_mps2, s.angular_velocity_frd_radps
        m = _ned_to_frd(s.q_wxyz, MAG_NED_GAUSS)
        alt = self._derived(s)[2]
        return mav.MAVLink_highres_imu_message(self._usec(s), a[0], a[1], a[2], w[0], w[1], w[2], m[0], m[1], m[2],
                                               pressure_pa_at(alt) / 100.0, 0.0, alt, 25.0, 0x1FFF, 0)

    def battery_status(self, s: BackendState):
        n = self.ctx.vehicle.battery.n_cells
        cell_mv = int(round(s.battery_voltage_v / n * 1000))
        cells = [cell_mv] * min(n, 10) + [0xFFFF] * (10 - min(n, 10))
        ext = [cell_mv] * min(max(n - 10, 0), 4) + [0] * (4 - min(max(n - 10, 0), 4))
        used_mah = (1.0 - s.battery_remaining) * self.ctx.vehicle.battery.capacity_mah
        return mav.MAVLink_battery_status_message(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
            int(np.clip(round(s.battery_current_a * 100), -1, 32767)), int(round(used_mah)), -1,
            int(np.clip(round(s.battery_remaining * 100), 0, 100)), 0, 0, ext)

    def actuator_output_status(self, s: BackendState):
        pwm = self._pwm(s)[:32]
        return mav.MAVLink_actuator_output_status_message(self._usec(s), (1 << len(pwm)) - 1, pwm + [0.0] * (32 - len(pwm)))

    def servo_output_raw(self, s: BackendState):
        pwm = [int(round(x)) for x in self._pwm(s)[:16]]
        pwm += [0] * (16 - len(pwm))
        return mav.MAVLink_servo_output_raw_message(self._usec(s) & 0xFFFFFFFF, 0, *pwm)

    def altitude(self, s: BackendState):
        alt = self._derived(s)[2]
        z = float(s.position_ned_m[2])
        rel = float(self.ctx.commander.home_ned_m[2] - z)
        return mav.MAVLink_altitude_message(self._usec(s), alt, alt, -z, rel, float("nan"), max(0.0, -z))

    def gps_raw_int(self, s: BackendState):
        lat, lon, alt = self._derived(s)[:3]
        v = s.velocity_ned_mps
        gs = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100)) % 36000 if gs > 0.2 else 0xFFFF
        return mav.MAVLink_gps_raw_int_message(self._usec(s), mav.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                               int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                               int(round(gs * 100)), cog, 12)

    def system_time(self, s: BackendState):
        return mav.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms(s))

    def autopilot_version(self, s: BackendState):
        uid2 = list(self.ctx.uid.to_bytes(8, "little")) + [0] * 10
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, PX4_FLIGHT_SW_VERSION, 0, 0, 0, list(software_hash()), [0] * 8, [0] * 8, 0, 0, self.ctx.uid,
            uid2)


_SOFTWARE_HASH: bytes | None = None


def software_hash() -> bytes:
    """AUTOPILOT_VERSION.flight_custom_version: the first 8 bytes of px4mix's git commit (PX4 sends its own git
    hash there), or of SHA-256 over px4mix's version when not run from a git checkout."""
    global _SOFTWARE_HASH
    if _SOFTWARE_HASH is None:
        import hashlib
        import subprocess
        from pathlib import Path

        try:
            out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                                 text=True, timeout=2.0)
            raw = bytes.fromhex(out.stdout.strip()[:16]) if out.returncode == 0 else b""
        except (OSError, subprocess.SubprocessError, ValueError):
            raw = b""
        if len(raw) != 8:
            from px4mix import __version__

            raw = hashlib.sha256(f"px4mix {__version__}".encode()).digest()[:8]
        _SOFTWARE_HASH = raw
    return _SOFTWARE_HASH

