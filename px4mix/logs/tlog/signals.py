"""MAVLink messages of one sender -> canonical signals (the autopilot meaning of a tlog).

Storage: while reading, high-rate numeric messages go into a float64 column store (``Columns``), the rest
into small named tuples holding only the fields used here; ``store_message`` does either.

Message -> signal (frames as MAVLink defines them; MAVLink and PX4 agree on NED/FRD). PARAM_VALUE, STATUSTEXT,
AUTOPILOT_VERSION and the HEARTBEAT's autopilot/type become metadata in px4mix.logs.tlog.reader:
  ATTITUDE                 roll/pitch/yaw -> euler; rollspeed.. (body FRD rates) -> angular_velocity_frd;
                           attitude_q from the Euler angles only when there is no ATTITUDE_QUATERNION
  ATTITUDE_QUATERNION      q1..q4 (w, x, y, z; FRD -> NED) -> attitude_q (rates used if no ATTITUDE)
  LOCAL_POSITION_NED       x, y, z / vx, vy, vz -> position_ned / velocity_ned
  GLOBAL_POSITION_INT      only without LOCAL_POSITION_NED: lat/lon/alt -> position_ned about the first fix
                           (px4mix.frames.geodetic_to_local_ned), vx/vy/vz cm/s -> velocity_ned
  HIGHRES_IMU              xacc.. -> specific_force_frd (rows whose fields_updated has the accel bits);
                           xgyro.. -> angular_velocity_frd only when no ATTITUDE* carries rates
  SERVO_OUTPUT_RAW         servoN_raw (port 0) -> motor_output via the log's PWM params (readers_common)
  ACTUATOR_OUTPUT_STATUS   PX4 streams actuator_outputs here: values above 10 are PWM-like -> motor_output
                           (only when there is no SERVO_OUTPUT_RAW); values all within [-1, 1] are a
                           normalised allocator output (px4mix's own recorder writes motor_demand there)
                           -> motor_demand
  BATTERY_STATUS           sum of valid voltages[] + voltages_ext[] (mV; UINT16_MAX / 0 unused) -> battery_voltage;
                           current_battery (cA, -1 unknown) -> battery_current; lowest battery id
  SYS_STATUS               voltage_battery (mV) / current_battery (cA), only without BATTERY_STATUS
  HEARTBEAT                base_mode & MAV_MODE_FLAG_SAFETY_ARMED -> armed; autopilot -> meta.autopilot;
                           type -> meta.vehicle_type, meta.rotor_count
  EXTENDED_SYS_STATE       landed_state ON_GROUND -> landed; IN_AIR/TAKEOFF/LANDING -> in_air
  PARAM_VALUE              -> meta.params (int types decoded bytewise from the float, PX4 style, when the
                           autopilot is PX4 or the float is not an integer)
  ESC_TELEMETRY_1_TO_4..   ArduPilot rpm / voltage (cV) / current (cA) -> esc_rpm / esc_voltage / esc_current
  DISTANCE_SENSOR          downward (orientation PITCH_270) current_distance cm within [min, max] -> distance_to_ground
  ATTITUDE_TARGET          thrust (unless type_mask ignores it) -> thrust_setpoint z = -thrust
  STATUSTEXT               -> meta.messages;  AUTOPILOT_VERSION -> meta.autopilot_version
"""

from __future__ import annotations

from array import array
from collections import namedtuple

import numpy as np

from px4mix.flightlog import LogMetadata, Signal, SignalName
from px4mix.frames import euler_from_quat, geodetic_to_local_ned, quat_from_euler
from px4mix.logs.common import motor_channels, normalise_pwm

UINT16_MAX = 65535
MAV_MODE_FLAG_SAFETY_ARMED = 128
LANDED_STATES = {1: (True, False), 2: (False, True), 3: (False, True), 4: (False, True)}  # -> (landed, in_air)

_RATES = ("rollspeed", "pitchspeed", "yawspeed")
# the fields kept per message type (as small named tuples: a decoded pymavlink message costs ~10x the memory)
FIELDS = {
    "HEARTBEAT": ("type", "autopilot", "base_mode"),
    "ATTITUDE": ("roll", "pitch", "yaw") + _RATES,
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4") + _RATES,
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "GLOBAL_POSITION_INT": ("lat", "lon", "alt", "vx", "vy", "vz"),
    "HIGHRES_IMU": ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "fields_updated", "id"),
    "SERVO_OUTPUT_RAW": ("port",) + tuple(f"servo{k}_raw" for k in range(1, 17)),
    "ACTUATOR_OUTPUT_STATUS": ("active", "actuator"),
    "BATTERY_STATUS": ("id", "voltages", "current_battery", "voltages_ext"),
    "SYS_STATUS": ("voltage_battery", "current_battery"),
    "EXTENDED_SYS_STATE": ("landed_state",),
    "PARAM_VALUE": ("param_id", "param_value", "param_type"),
    "STATUSTEXT": ("severity", "text"),
    "DISTANCE_SENSOR": ("min_distance", "max_distance", "current_distance", "orientation", "id"),
    "ATTITUDE_TARGET": ("type_mask", "thrust"),
    **{f"ESC_TELEMETRY_{a}_TO_{a + 3}": ("voltage", "current", "rpm") for a in (1, 5, 9)},
    "AUTOPILOT_VERSION": ("flight_sw_version",),
}
_DEFAULTS = {"voltages_ext": (0, 0, 0, 0)}  # extension fields a MAVLink 1 sender leaves out
# high-rate numeric messages go to a column store; the rest to small named tuples
COLUMNAR = {"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HIGHRES_IMU",
            "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "BATTERY_STATUS", "SYS_STATUS", "DISTANCE_SENSOR",
            "ATTITUDE_TARGET", "ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8", "ESC_TELEMETRY_9_TO_12"}
MAV_SENSOR_ROTATION_PITCH_270 = 25  # a downward-facing distance sensor
ATTITUDE_TARGET_IGNORE_THRUST = 64  # type_mask bit: thrust field not valid
_SLIM = {name: namedtuple(name.title().replace("_", ""), fields) for name, fields in FIELDS.items()}
USED_TYPES = set(FIELDS)


class Columns:
    """One message type from one sender as float64 columns (array fields flattened row by row)."""

    __slots__ = ("t", "fields", "data", "width")

    def __init__(self, fields: tuple[str, ...]) -> None:
        self.t = array("d")
        self.fields = fields
        self.data = {f: array("d") for f in fields}
        self.width: dict[str, int] = {}

    def append(self, t_s: float, msg) -> None:
        self.t.append(t_s)
        for f in self.fields:
            v = getattr(msg, f, _DEFAULTS.get(f, 0))
            if isinstance(v, (list, tuple)):
                self.width[f] = len(v)
                self.data[f].extend(v)
            else:
                self.data[f].append(v)

    def __len__(self) -> int:
        return len(self.t)

    def col(self, f: str) -> np.ndarray:
        a = np.array(self.data[f], dtype=np.float64)
        return a.reshape(len(self), self.width[f]) if f in self.width else a

    def table(self, fields) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.t), np.column_stack([self.col(f) for f in fields])


_EMPTY = Columns(())


def store_message(store: dict, t_s: float, msg) -> None:
    """Keep what the mapping needs of ``msg`` (a used type) in ``store`` (message type -> rows)."""
    mtype = msg.get_type()
    if mtype in COLUMNAR:
        if mtype not in store:
            store[mtype] = Columns(FIELDS[mtype])
        store[mtype].append(t_s, msg)
    else:
        store.setdefault(mtype, []).append((t_s, _SLIM[mtype](*[getattr(msg, f, _DEFAULTS.get(f, 0)) for f in FIELDS[mtype]])))


def signals_from_messages(msgs: dict, meta: LogMetadata, src: str):
    """Every signal the stored messages of the vehicle sender give (rows may still hold NaN)."""
    att, attq = msgs.get("ATTITUDE", _EMPTY), msgs.get("ATTITUDE_QUATERNION", _EMPTY)
    rates = list(_RATES)
    if att:
        t, v = att.table(["roll", "pitch", "yaw"] + rates)
        yield Signal.make(SignalName.EULER, t, v[:, :3], f"ATTITUDE ({src})")
        yield Signal.make(SignalName.ANGULAR_VELOCITY, t, v[:, 3:], f"ATTITUDE rollspeed.. ({src})")
        if not attq:
            yield Signal.make(SignalName.ATTITUDE_Q, t, quat_from_euler(v[:, :3]), f"ATTITUDE euler->q ({src})")
    if attq:
        t, v = attq.table(["q1", "q2", "q3", "q4"] + rates)
        yield Signal.make(SignalName.ATTITUDE_Q, t, v[:, :4], f"ATTITUDE_QUATERNION ({src})")
        if not att:
            yield Signal.make(SignalName.EULER, t, euler_from_quat(v[:, :4]), f"ATTITUDE_QUATERNION q->euler ({src})")
            yield Signal.make(SignalName.ANGULAR_VELOCITY, t, v[:, 4:], f"ATTITUDE_QUATERNION rollspeed.. ({src})")
    yield from _position(msgs, meta, src)
    imu = msgs.get("HIGHRES_IMU", _EMPTY)
    if imu:
        t, v = imu.table(["xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "fields_updated", "id"])
        inst = v[:, 7] == v[:, 7].min()
        upd = v[:, 6].astype(np.int64)
        acc = inst & ((upd == 0) | ((upd & 0b111) == 0b111))
        if acc.any():
            yield Signal.make(SignalName.SPECIFIC_FORCE, t[acc], v[acc, :3], f"HIGHRES_IMU xacc.. ({src})")
        gyr = inst & ((upd == 0) | ((upd & 0b111000) == 0b111000))
        if not (att or attq) and gyr.any():
            yield Signal.make(SignalName.ANGULAR_VELOCITY, t[gyr], v[gyr, 3:6], f"HIGHRES_IMU xgyro.. ({src})")
    yield from _motors(msgs, meta, src)
    yield from _battery(msgs, meta, src)
    yield from _states(msgs, src)
    yield from _esc(msgs, meta, src)
    dist = msgs.get("DISTANCE_SENSOR", _EMPTY)
    if dist:
        t, v = dist.table(["min_distance", "max_distance", "current_distance", "orientation"])
        ok = (v[:, 3] == MAV_SENSOR_ROTATION_PITCH_270) & (v[:, 2] >= v[:, 0]) & (v[:, 2] <= v[:, 1])
        if ok.any():
            yield Signal.make(SignalName.DISTANCE_TO_GROUND, t[ok], v[ok, 2] * 0.01,
                              f"DISTANCE_SENSOR current_distance cm, downward ({src})")
    att_sp = msgs.get("ATTITUDE_TARGET", _EMPTY)
    if att_sp:
        t, v = att_sp.table(["type_mask", "thrust"])
        ok = (v[:, 0].astype(np.int64) & ATTITUDE_TARGET_IGNORE_THRUST) == 0
        if ok.any():
            z = np.zeros((int(ok.sum()), 3))
            z[:, 2] = -v[ok, 1]
            meta.assumptions.append("thrust_setpoint.z = -ATTITUDE_TARGET.thrust: the attitude controller's "
                                    "normalised collective (PX4: |vehicle_attitude_setpoint.thrust_body|)")
            yield Signal.make(SignalName.THRUST_SETPOINT, t[ok], z, f"ATTITUDE_TARGET thrust ({src})")


def _position(msgs: dict, meta: LogMetadata, src: str):
    lpos, gpos = msgs.get("LOCAL_POSITION_NED", _EMPTY), msgs.get("GLOBAL_POSITION_INT", _EMPTY)
    if lpos:
        t, v = lpos.table(["x", "y", "z", "vx", "vy", "vz"])
        yield Signal.make(SignalName.POSITION_NED, t, v[:, :3], f"LOCAL_POSITION_NED ({src})")
        yield Signal.make(SignalName.VELOCITY_NED, t, v[:, 3:], f"LOCAL_POSITION_NED vx.. ({src})")
        return
    if not gpos:
        return
    t, v = gpos.table(["lat", "lon", "alt", "vx", "vy", "vz"])
    fix = (v[:, 0] != 0) | (v[:, 1] != 0)
    if not fix.any():
        meta.warnings.append("GLOBAL_POSITION_INT has no fix (lat = lon = 0): no position")
        return
    t, v = t[fix], v[fix]
    lat, lon, alt = v[:, 0] * 1e-7, v[:, 1] * 1e-7, v[:, 2] * 1e-3  # degE7, degE7, mm AMSL
    ned = geodetic_to_local_ned(lat, lon, alt, lat[0], lon[0], alt[0])
    meta.extra["geodetic_origin"] = {"lat_deg": float(lat[0]), "lon_deg": float(lon[0]), "alt_m": float(alt[0])}
    meta.assumptions.append("no LOCAL_POSITION_NED: position_ned is GLOBAL_POSITION_INT projected about the first fix")
    yield Signal.make(SignalName.POSITION_NED, t, ned, f"GLOBAL_POSITION_INT lat/lon/alt ({src})")
    yield Signal.make(SignalName.VELOCITY_NED, t, v[:, 3:] * 0.01, f"GLOBAL_POSITION_INT vx.. cm/s ({src})")


def _motors(msgs: dict, meta: LogMetadata, src: str):
    servo = msgs.get("SERVO_OUTPUT_RAW", _EMPTY)
    aos = msgs.get("ACTUATOR_OUTPUT_STATUS", _EMPTY)
    main = servo.col("port") == 0 if servo else np.zeros(0, dtype=bool)
    if meta.vehicle_type in ("fixed_wing", "ground") and (main.any() or aos):
        t, pwm = servo.table([f"servo{k}_raw" for k in range(1, 17)]) if main.any() else (np.zeros(0), np.zeros((0, 16)))
        meta.extra["servo_output_raw"] = {"t_s": t[main], "pwm_us": pwm[main]}
        meta.warnings.append(f"{meta.vehicle_type} vehicle: outputs drive servos and throttle, not multicopter "
                             "motors; no motor_output (raw PWM in meta.extra['servo_output_raw'])")
        return
    if main.any():
        t, pwm = servo.table([f"servo{k}_raw" for k in range(1, 17)])
        t, pwm = t[main], pwm[main]
        used = np.flatnonzero(pwm.any(axis=0))
        rotors = meta.rotor_count or (int(used[-1]) + 1 if used.size else None)
        ch, how = motor_channels(meta.params, pwm.shape[1], rotors)
        if ch:
            u, assumption = normalise_pwm(pwm, ch, meta.params)
            meta.assumptions.append(f"motor_output from SERVO_OUTPUT_RAW servo{[c + 1 for c in ch]}: {how}; {assumption}")
            yield Signal.make(SignalName.MOTOR_OUTPUT, t, u, f"SERVO_OUTPUT_RAW ({src})")
    if aos:
        t = np.array(aos.t)
        vals = aos.col("actuator")
        active = aos.col("active").astype(np.int64)
        n = int(active.max()) if active.max() <= vals.shape[1] else vals.shape[1]
        n = min(n, meta.rotor_count or n) if n else (meta.rotor_count or 0)
        if n == 0:
            return
        vals = vals[:, :n]
        finite = vals[np.isfinite(vals)]
        if finite.size and np.max(np.abs(finite)) <= 1.0:
            meta.assumptions.append(f"ACTUATOR_OUTPUT_STATUS actuator[0..{n - 1}] within [-1,1]: read as normalised "
                                    "motor_demand (NaN = stopped -> 0)")
            yield Signal.make(SignalName.MOTOR_DEMAND, t, np.nan_to_num(vals, nan=0.0), f"ACTUATOR_OUTPUT_STATUS ({src})")
        elif not main.any():
            ch, how = motor_channels(meta.params, n, n)
            u, assumption = normalise_pwm(np.nan_to_num(vals, nan=0.0), ch, meta.params)
            meta.assumptions.append(f"motor_output from ACTUATOR_OUTPUT_STATUS (PX4 actuator_outputs, PWM-like): {how}; "
                                    f"{assumption}")
            yield Signal.make(SignalName.MOTOR_OUTPUT, t, u, f"ACTUATOR_OUTPUT_STATUS ({src})")


def _battery(msgs: dict, meta: LogMetadata, src: str):
    bat = msgs.get("BATTERY_STATUS", _EMPTY)
    if bat:
        ids = bat.col("id")
        bid = int(ids.min())
        sel = ids == bid
        t = np.array(bat.t)[sel]
        cells = bat.col("voltages")[sel]
        ext = bat.col("voltages_ext")[sel]
        cells = np.concatenate([cells, np.where(ext == 0, UINT16_MAX, ext)], axis=1)
        valid = cells != UINT16_MAX
        volt = np.where(valid, cells, 0.0).sum(axis=1) * 1e-3  # mV -> V
        has_v = valid.any(axis=1)
        if has_v.any():
            yield Signal.make(SignalName.BATTERY_VOLTAGE, t[has_v], volt[has_v], f"BATTERY_STATUS id {bid} voltages ({src})")
        cur = bat.col("current_battery")[sel]
        ok = cur != -1
        if ok.any():
            yield Signal.make(SignalName.BATTERY_CURRENT, t[ok], cur[ok] * 0.01, f"BATTERY_STATUS id {bid} current ({src})")
        return
    sys_ = msgs.get("SYS_STATUS", _EMPTY)
    if sys_:
        t, v = sys_.table(["voltage_battery", "current_battery"])
        ok = (v[:, 0] != UINT16_MAX) & (v[:, 0] > 0)
        if ok.any():
            yield Signal.make(SignalName.BATTERY_VOLTAGE, t[ok], v[ok, 0] * 1e-3, f"SYS_STATUS voltage_battery ({src})")
        ok = v[:, 1] != -1
        if ok.any():
            yield Signal.make(SignalName.BATTERY_CURRENT, t[ok], v[ok, 1] * 0.01, f"SYS_STATUS current_battery ({src})")


def _esc(msgs: dict, meta: LogMetadata, src: str):
    """ArduPilot ESC_TELEMETRY_1_TO_4 / 5_TO_8 / 9_TO_12 (rpm, cV, cA) on the first block's times."""
    blocks = [msgs.get(f"ESC_TELEMETRY_{a}_TO_{a + 3}", _EMPTY) for a in (1, 5, 9)]
    blocks = blocks[: next((i for i, b in enumerate(blocks) if not b), 3)]
    if not blocks:
        return
    t = np.array(blocks[0].t)
    n = meta.rotor_count or 4 * len(blocks)
    for field, name, scale in (("rpm", SignalName.ESC_RPM, 1.0), ("voltage", SignalName.ESC_VOLTAGE, 0.01),
                               ("current", SignalName.ESC_CURRENT, 0.01)):
        cols = []
        for b in blocks:
            v, bt = b.col(field) * scale, np.array(b.t)
            cols += [v[:, j] if b is blocks[0] else np.interp(t, bt, v[:, j], left=np.nan, right=np.nan)
                     for j in range(4)]
        yield Signal.make(name, t, np.column_stack(cols[:n]), f"ESC_TELEMETRY_* {field} ({src})")


def _states(msgs: dict, src: str):
    hb = msgs.get("HEARTBEAT", [])
    if hb:
        t = np.array([r[0] for r in hb])
        armed = np.array([(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) != 0 for _, m in hb], dtype=float)
        yield Signal.make(SignalName.ARMED, t, armed, f"HEARTBEAT base_mode ({src})")
    ess = [r for r in msgs.get("EXTENDED_SYS_STATE", []) if r[1].landed_state in LANDED_STATES]
    if ess:
        t = np.array([r[0] for r in ess])
        st = np.array([LANDED_STATES[m.landed_state] for _, m in ess], dtype=float)
        yield Signal.make(SignalName.LANDED, t, st[:, 0], f"EXTENDED_SYS_STATE landed_state ({src})")
        yield Signal.make(SignalName.IN_AIR, t, st[:, 1], f"EXTENDED_SYS_STATE landed_state ({src})")
