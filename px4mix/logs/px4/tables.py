"""FlightLog -> PX4 topic tables: the columns of each PX4 >= 1.14 topic, computed from canonical signals.

The mapping itself is documented in px4mix.logs.px4.ulog_writer, which writes these tables. Each table is a dict of
field path -> numpy array (one row per record) or scalar (same for every record), ready for ULogWriter.write_data.
"""

from __future__ import annotations

import logging
from typing import Mapping

import numpy as np

from px4mix.errors import ConfigError
from px4mix.flightlog import SIGNAL_SPECS, FlightLog, Signal, SignalName as S, interpolate_signal
from px4mix.frames import euler_from_quat, local_ned_to_geodetic
from px4mix.logs.px4.formats import (
    ACTUATOR_FUNCTION_MOTOR1, DIST_BOTTOM_SENSOR_RANGE, ESC_MAX, MAV_TYPE_BY_ROTORS, MOTORS_MAX, OUTPUTS_MAX,
    RELATIVE_TIMESTAMP_INVALID, VEHICLE_TYPE_ROTARY_WING, ArmingState, NavState,
)
from px4mix.logs.px4.params import motor_outputs
from px4mix.vehicle import PX4_DEFAULTS

_logger = logging.getLogger(__name__)

DEFAULT_HOME_LLA = (47.397742, 8.545594, 488.0)  # deg, deg, m AMSL: PX4 SITL default home (PX4_HOME_LAT/LON/ALT)

SIGNAL_TOPIC = {
    S.POSITION_NED: "vehicle_local_position", S.VELOCITY_NED: "vehicle_local_position",
    S.ACCELERATION_NED: "vehicle_local_position", S.DISTANCE_TO_GROUND: "vehicle_local_position",
    S.ATTITUDE_Q: "vehicle_attitude", S.ANGULAR_VELOCITY: "vehicle_angular_velocity",
    S.ANGULAR_ACCELERATION: "vehicle_angular_velocity", S.SPECIFIC_FORCE: "vehicle_acceleration",
    S.THRUST_SETPOINT: "vehicle_thrust_setpoint", S.TORQUE_SETPOINT: "vehicle_torque_setpoint",
    S.MOTOR_DEMAND: "actuator_motors", S.MOTOR_OUTPUT: "actuator_outputs", S.BATTERY_VOLTAGE: "battery_status",
    S.BATTERY_CURRENT: "battery_status", S.BATTERY_SCALE: "battery_status", S.ESC_RPM: "esc_status",
    S.ESC_VOLTAGE: "esc_status", S.ESC_CURRENT: "esc_status", S.LANDED: "vehicle_land_detected",
    S.IN_AIR: "vehicle_land_detected", S.ARMED: "vehicle_status",
}  # the topic each canonical signal primarily becomes (EULER is derived from attitude_q and not written)


class TopicTables:
    """Turns a FlightLog into (topic, multi_id, columns) tables; columns are numpy arrays or scalars."""

    def __init__(self, log: FlightLog, params: Mapping[str, float], pwm_min: int | None, pwm_max: int | None,
                 home_lla: tuple[float, float, float], nav_state: NavState, start_us: int):
        self.log, self.params, self.pwm_min, self.pwm_max = log, params, pwm_min, pwm_max
        self.home_lla, self.nav_state, self.start_us = home_lla, nav_state, int(start_us)
        self.extra_params: dict[str, int] = {}
        self._checked: dict[S, Signal] = {}

    def sig(self, name: S, topic: str) -> Signal | None:
        """The signal if present, validated (finite non-decreasing time, expected width); errors name the topic
        the signal primarily maps to."""
        if name in self._checked:
            return self._checked[name]
        if not self.log.has(name) or not len(self.log[name]):
            return None  # an empty signal is an absent one
        topic = SIGNAL_TOPIC.get(name, topic)
        s = self.log[name]
        t = np.asarray(s.t_s, dtype=np.float64)
        v = np.asarray(s.values, dtype=np.float64)
        if v.ndim != 2 or v.shape[0] != t.shape[0]:
            raise ConfigError(f"{topic}: signal {name.value} has {t.shape[0]} times but values of shape {v.shape}")
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ConfigError(f"{topic}.timestamp: signal {name.value} has a non-finite time at sample {bad[0]}")
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise ConfigError(f"{topic}.timestamp: signal {name.value} time goes backwards at sample {i} "
                              f"({t[i - 1]:.6f} -> {t[i]:.6f} s); refusing to reorder")
        cols = SIGNAL_SPECS[name].columns
        if cols is not None and v.shape[1] != len(cols):
            raise ConfigError(f"{topic}: signal {name.value} has {v.shape[1]} columns, expected {len(cols)} {cols}")
        self._checked[name] = s
        return s

    def us(self, t_s: np.ndarray) -> np.ndarray:
        return (self.start_us + np.rint(np.asarray(t_s) * 1e6)).astype(np.int64)

    @staticmethod
    def at(s: Signal | None, t_s: np.ndarray, width: int) -> np.ndarray:
        """Signal values at times t_s (exact when the times match); NaN where the signal is absent."""
        if s is None:
            return np.full((t_s.shape[0], width), np.nan)
        if s.t_s.shape == t_s.shape and np.array_equal(s.t_s, t_s):
            return np.asarray(s.values, dtype=np.float64)
        kind = SIGNAL_SPECS[s.name].kind
        method = "previous" if kind == "state" else "linear"
        v, _ = interpolate_signal(s.t_s, np.asarray(s.values, float), t_s, method, np.inf, kind == "quaternion")
        return v

    def primary(self, topic: str, *names: S) -> tuple[Signal | None, list[Signal | None]]:
        sigs = [self.sig(n, topic) for n in names]
        first = next((s for s in sigs if s is not None and len(s)), None)
        return first, sigs

    def build(self) -> list[tuple[str, int, dict]]:
        skipped = [n.value for n in self.log.signals if n not in SIGNAL_TOPIC and n != S.EULER]
        if skipped:
            _logger.warning("%s: no PX4 topic for %s; not written", self.log.meta.path, ", ".join(skipped))
        out = []
        for make in (self.local_position, self.global_position, self.attitude, self.angular_velocity,
                     self.acceleration, self.sensor_combined, self.setpoints, self.actuator_motors,
                     self.actuator_outputs, self.battery, self.esc, self.land_detected, self.status):
            for item in make() or ():
                out.append(item)
        return out

    def local_position(self):
        topic = "vehicle_local_position"
        p, (pos, vel, acc) = self.primary(topic, S.POSITION_NED, S.VELOCITY_NED, S.ACCELERATION_NED)
        if p is None:
            return None
        t = p.t_s
        ts = self.us(t)
        xyz, v, a = self.at(pos, t, 3), self.at(vel, t, 3), self.at(acc, t, 3)
        att = self.sig(S.ATTITUDE_Q, topic)
        heading = euler_from_quat(self.at(att, t, 4))[:, 2] if att is not None else np.full(t.shape, np.nan)
        dist = self.sig(S.DISTANCE_TO_GROUND, topic)
        dist_m, dist_ok = -xyz[:, 2], np.zeros(t.shape, dtype=bool)  # without a measurement: flat ground at z = 0
        if dist is not None and len(dist):
            # a distance sampled on a subset of these times (e.g. only while valid) stays valid only there
            k = np.searchsorted(dist.t_s, t)
            hit = (k < len(dist)) & (dist.t_s[np.clip(k, 0, len(dist) - 1)] == t)
            if np.all(np.isin(dist.t_s, t)):
                dist_m = np.where(hit, dist.values[np.clip(k, 0, len(dist) - 1), 0], dist_m)
                dist_ok = hit
            else:
                dist_m = self.at(dist, t, 1)[:, 0]
                dist_ok = np.isfinite(dist_m)
        lat0, lon0, alt0 = self.home_lla
        cols = {
            "timestamp": ts, "timestamp_sample": ts, "ref_timestamp": ts[0],
            "ref_lat": lat0, "ref_lon": lon0, "ref_alt": alt0,
            "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2],
            "z_deriv": v[:, 2], "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2], "heading": heading,
            "dist_bottom": dist_m, "dist_bottom_valid": dist_ok,
            "dist_bottom_sensor_bitfield": np.where(dist_ok, DIST_BOTTOM_SENSOR_RANGE, 0),
            "vxy_max": np.inf, "vz_max": np.inf, "hagl_min": np.inf, "hagl_max": np.inf,
            "xy_valid": pos is not None, "z_valid": pos is not None, "xy_global": pos is not None,
            "z_global": pos is not None, "v_xy_valid": vel is not None, "v_z_valid": vel is not None,
            "heading_good_for_control": att is not None,
        }
        return [(topic, 0, cols)]

    def global_position(self):
        topic = "vehicle_global_position"
        pos = self.sig(S.POSITION_NED, topic)
        if pos is None or not len(pos):
            return None
        lat0, lon0, alt0 = self.home_lla
        lat, lon, alt = local_ned_to_geodetic(np.asarray(pos.values, float), lat0, lon0, alt0)
        ts = self.us(pos.t_s)
        return [(topic, 0, {"timestamp": ts, "timestamp_sample": ts, "lat": lat, "lon": lon, "alt": alt,
                            "alt_ellipsoid": alt, "terrain_alt": alt0, "terrain_alt_valid": True})]

    def attitude(self):
        s = self.sig(S.ATTITUDE_Q, "vehicle_attitude")
        if s is None or not len(s):
            return None
        ts = self.us(s.t_s)
        return [("vehicle_attitude", 0, {"timestamp": ts, "timestamp_sample": ts, "q": s.values})]

    def angular_velocity(self):
        topic = "vehicle_angular_velocity"
        w = self.sig(S.ANGULAR_VELOCITY, topic)
        if w is None or not len(w):
            return None
        ts = self.us(w.t_s)
        return [(topic, 0, {"timestamp": ts, "timestamp_sample": ts, "xyz": w.values,
                            "xyz_derivative": self.at(self.sig(S.ANGULAR_ACCELERATION, topic), w.t_s, 3)})]

    def acceleration(self):
        f = self.sig(S.SPECIFIC_FORCE, "vehicle_acceleration")
        if f is None or not len(f):
            return None
        ts = self.us(f.t_s)
        return [("vehicle_acceleration", 0, {"timestamp": ts, "timestamp_sample": ts, "xyz": f.values})]

    def sensor_combined(self):
        """At gyro times; each accelerometer sample once, on the first gyro row at or after it, dated by
        accelerometer_timestamp_relative (other rows INVALID), as PX4's sensors module publishes it."""
        topic = "sensor_combined"
        w, f = self.sig(S.ANGULAR_VELOCITY, topic), self.sig(S.SPECIFIC_FORCE, topic)
        if w is None or f is None or not len(w) or not len(f):
            return None
        ts, ta = self.us(w.t_s), self.us(f.t_s)
        dt_us = int(np.median(np.diff(ts))) if ts.size > 1 else 0
        # latest accel sample at or before each gyro row; keep only its first row
        k = np.searchsorted(ta, ts, side="right") - 1
        new = (k >= 0) & np.r_[True, k[1:] != k[:-1]]
        kk = np.clip(k, 0, None)
        rel = np.where(new, ta[kk] - ts, RELATIVE_TIMESTAMP_INVALID)
        if np.any(rel < -(2**31)):
            rel = np.where(rel < -(2**31), RELATIVE_TIMESTAMP_INVALID, rel)
        return [(topic, 0, {"timestamp": ts, "gyro_rad": w.values, "gyro_integral_dt": dt_us,
                            "accelerometer_m_s2": np.asarray(f.values, float)[kk],
                            "accelerometer_timestamp_relative": rel, "accelerometer_integral_dt": dt_us})]

    def setpoints(self):
        out = []
        for name, topic in ((S.THRUST_SETPOINT, "vehicle_thrust_setpoint"), (S.TORQUE_SETPOINT, "vehicle_torque_setpoint")):
            s = self.sig(name, topic)
            if s is not None and len(s):
                ts = self.us(s.t_s)
                out.append((topic, 0, {"timestamp": ts, "timestamp_sample": ts, "xyz": s.values}))
        return out

    def actuator_motors(self):
        topic = "actuator_motors"
        s = self.sig(S.MOTOR_DEMAND, topic)
        if s is None or not len(s):
            return None
        n = s.values.shape[1]
        if n > MOTORS_MAX:
            raise ConfigError(f"{topic}.control: {n} motors, PX4 logs at most {MOTORS_MAX}")
        control = np.full((len(s), MOTORS_MAX), np.nan)
        control[:, :n] = s.values
        ts = self.us(s.t_s)
        return [(topic, 0, {"timestamp": ts, "timestamp_sample": ts, "control": control})]

    def actuator_outputs(self):
        topic = "actuator_outputs"
        s = self.sig(S.MOTOR_OUTPUT, topic)
        if s is None or not len(s):
            return None
        mo = motor_outputs(self.params, s.values.shape[1], self.pwm_min, self.pwm_max)
        self.extra_params.update(mo.added_params)
        lo, hi = np.array(mo.pwm_min_us, float), np.array(mo.pwm_max_us, float)
        output = np.zeros((len(s), OUTPUTS_MAX))
        output[:, list(mo.channels)] = lo + (hi - lo) * np.asarray(s.values, float)
        return [(topic, 0, {"timestamp": self.us(s.t_s), "noutputs": max(mo.channels) + 1, "output": output})]

    def battery(self):
        topic = "battery_status"
        p, (volt, cur, scale) = self.primary(topic, S.BATTERY_VOLTAGE, S.BATTERY_CURRENT, S.BATTERY_SCALE)
        if p is None:
            return None
        t = p.t_s
        v = self.at(volt, t, 1)[:, 0]
        # PX4 writes current_a = -1 when no current sensor is configured (BatteryStatus.msg)
        i = self.at(cur, t, 1)[:, 0] if cur is not None else np.full(t.shape, -1.0)
        # discharged charge: trapezoidal integral of current, A s -> mAh
        i0 = np.nan_to_num(i) if cur is not None else np.zeros(t.shape)
        mah = np.r_[0.0, np.cumsum(0.5 * (i0[1:] + i0[:-1]) * np.diff(t))] * (1000.0 / 3600.0)
        n_cells = int(self._param("BAT1_N_CELLS"))
        v_empty, v_full = self._param("BAT1_V_EMPTY"), self._param("BAT1_V_CHARGED")
        r_cell = self._param("BAT1_R_INTERNAL")
        r_cell = r_cell if r_cell > 0 else PX4_DEFAULTS["BAT1_R_INTERNAL"]
        # PX4 src/lib/battery/battery.cpp: load-compensated cell voltage, linear between V_EMPTY and V_CHARGED
        v_cell = v / n_cells + r_cell * i0
        remaining = np.clip((v_cell - v_empty) / (v_full - v_empty), 0.0, 1.0)
        cols = {
            "timestamp": self.us(t), "voltage_v": v, "voltage_filtered_v": v, "current_a": i,
            "current_filtered_a": i, "current_average_a": i, "discharged_mah": mah, "remaining": remaining,
            "scale": self.at(scale, t, 1)[:, 0] if scale is not None else -1.0,  # -1: unknown (BatteryStatus.msg)
            "time_remaining_s": np.nan, "temperature": np.nan, "connected": True, "cell_count": n_cells, "id": 1,
        }
        return [(topic, 0, cols)]

    def _param(self, name: str) -> float:
        return float(self.params.get(name, PX4_DEFAULTS[name]))

    def esc(self):
        topic = "esc_status"
        p, (rpm, volt, cur) = self.primary(topic, S.ESC_RPM, S.ESC_VOLTAGE, S.ESC_CURRENT)
        if p is None:
            return None
        n = p.values.shape[1]
        for s in (rpm, volt, cur):
            if s is not None and s.values.shape[1] != n:
                raise ConfigError(f"{topic}.esc: {s.name.value} has {s.values.shape[1]} ESCs, {p.name.value} has {n}")
        if n > ESC_MAX:
            raise ConfigError(f"{topic}.esc: {n} ESCs, PX4 logs at most {ESC_MAX}")
        t = p.t_s
        ts = self.us(t)
        r = self.at(rpm, t, n)
        online = np.isfinite(r) if rpm is not None else np.ones(r.shape, dtype=bool)
        flags = (online.astype(np.int64) << np.arange(n)).sum(axis=1)
        armed = self.sig(S.ARMED, topic)
        armed_flags = flags if armed is None else np.where(np.nan_to_num(self.at(armed, t, 1)[:, 0]) > 0.5, flags, 0)
        cols = {"timestamp": ts, "counter": np.arange(t.size) % 65536, "esc_count": n,
                "esc_online_flags": flags, "esc_armed_flags": armed_flags}
        # quantities an ESC does not report are 0 in PX4's esc_report
        rv = self.at(volt, t, n) if volt is not None else np.zeros((t.size, n))
        cv = self.at(cur, t, n) if cur is not None else np.zeros((t.size, n))
        for k in range(n):
            cols[f"esc[{k}].timestamp"] = ts
            cols[f"esc[{k}].esc_rpm"] = np.where(online[:, k], np.nan_to_num(r[:, k]), 0.0)
            cols[f"esc[{k}].esc_voltage"] = rv[:, k]
            cols[f"esc[{k}].esc_current"] = cv[:, k]
            cols[f"esc[{k}].esc_address"] = k
            cols[f"esc[{k}].actuator_function"] = ACTUATOR_FUNCTION_MOTOR1 + k
        return [(topic, 0, cols)]

    def land_detected(self):
        topic = "vehicle_land_detected"
        p, (landed, in_air) = self.primary(topic, S.LANDED, S.IN_AIR)
        if p is None:
            return None
        t = p.t_s
        if landed is not None:
            lnd = np.nan_to_num(self.at(landed, t, 1)[:, 0], nan=1.0) > 0.5
        else:
            lnd = ~(np.nan_to_num(self.at(in_air, t, 1)[:, 0]) > 0.5)
        return [(topic, 0, {"timestamp": self.us(t), "landed": lnd, "maybe_landed": lnd, "ground_contact": lnd,
                            "at_rest": lnd, "has_low_throttle": lnd, "close_to_ground_or_skipped_check": lnd})]

    def status(self):
        topic = "vehicle_status"
        armed = self.sig(S.ARMED, topic)
        if armed is None or not len(armed):
            return None
        t = armed.t_s
        ts = self.us(t)
        is_armed = np.nan_to_num(armed.values[:, 0]) > 0.5
        state = np.where(is_armed, ArmingState.ARMED, ArmingState.STANDBY)
        rise = np.flatnonzero(np.r_[is_armed[0], is_armed[1:] & ~is_armed[:-1]])
        armed_time = _latest_event(ts, ts[rise])
        takeoff_time = np.zeros(t.shape, dtype=np.int64)
        _, (landed, in_air) = self.primary(topic, S.LANDED, S.IN_AIR)
        src = landed if landed is not None and len(landed) else in_air
        if src is not None and len(src):
            air = np.nan_to_num(src.values[:, 0]) > 0.5
            air = ~air if src is landed else air
            ups = np.flatnonzero(np.r_[air[0], air[1:] & ~air[:-1]])
            takeoff_time = _latest_event(ts, self.us(src.t_s)[ups])
        n_rotors = self.log.meta.rotor_count or int(self.params.get("CA_ROTOR_COUNT", 4))
        nav, nav_ts = int(self.nav_state) if isinstance(self.nav_state, int) else 0, ts[0]
        if not isinstance(self.nav_state, int):  # a (t_s, NavState) timeline of mode changes
            change_t = np.array([c[0] for c in self.nav_state])
            k = np.clip(np.searchsorted(change_t, t, side="right") - 1, 0, None)
            nav = np.array([int(c[1]) for c in self.nav_state], dtype=np.uint8)[k]
            nav_ts = np.maximum(self.us(change_t)[k], ts[0])
        cols = {"timestamp": ts, "armed_time": armed_time, "takeoff_time": takeoff_time, "nav_state_timestamp": nav_ts,
                "arming_state": state, "nav_state": nav, "nav_state_user_intention": nav,
                "vehicle_type": VEHICLE_TYPE_ROTARY_WING, "system_type": MAV_TYPE_BY_ROTORS.get(n_rotors, 2),
                "system_id": 1, "component_id": 1, "safety_off": True, "power_input_valid": True,
                "pre_flight_checks_pass": True}
        return [(topic, 0, cols)]


def _latest_event(t_us: np.ndarray, events_us: np.ndarray) -> np.ndarray:
    """For each time, the latest event at or before it (0 if none yet), as PX4's armed_time/takeoff_time."""
    if events_us.size == 0:
        return np.zeros(t_us.shape, dtype=np.int64)
    k = np.searchsorted(events_us, t_us, side="right") - 1
    return np.where(k >= 0, events_us[np.clip(k, 0, None)], 0)
