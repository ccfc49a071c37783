"""MAVLink telemetry logs (.tlog) -> FlightLog.

Time base: each record's 8-byte big-endian microsecond timestamp (the time the ground station received the
packet), as seconds from the first record in the file. Autopilot boot times in the messages (``time_boot_ms``,
``time_usec``) are not used: they differ per sender and reset on reboot. ``meta.start_time_utc_s`` is the
first timestamp when it looks like Unix time (after 2001).

Sender choice: a tlog often holds several senders (the ground station's own HEARTBEAT as sysid 255, radios as
compid 68, companions, cameras). The vehicle is the (sysid, compid) whose HEARTBEAT names a real autopilot
(autopilot != MAV_AUTOPILOT_INVALID) and a vehicle type, and that sent the most telemetry; without any such
heartbeat, the non-GCS sender with the most telemetry. The choice is recorded in ``meta.assumptions``;
``sysid=``/``compid=`` override it. Only the chosen sender's messages become signals.

Message -> signal (frames as MAVLink defines them; MAVLink and PX4 agree on NED/FRD):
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

import mmap
import struct
from array import array
from collections import defaultdict, namedtuple
from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError, LogFormatError
from px4mix.flightlog import Dropout, FlightLog, LogMessage, LogMetadata, Signal, SignalName
from px4mix.frames import euler_from_quat, geodetic_to_local_ned, quat_from_euler
from px4mix.logs import check_input_file
from px4mix.logs.readers_common import attach_segments, motor_channels, normalise_pwm, report_damage
from px4mix.logs.tlog_framing import FramingReport, dialect_module, iter_records

UINT16_MAX = 65535
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
GCS_SYSID = 255  # QGroundControl / Mission Planner default system id
# MAV_TYPE values that are not vehicles: antenna tracker 5, GCS 6, onboard controller 18, gimbal 26, ADS-B 27,
# camera 30, charging station 31, FLARM 32, servo 33, open drone id 34, battery 36, parachute 37, log 38,
# OSD 39, IMU 40, GPS 41, winch 42, generic multirotor component 43
NON_VEHICLE_TYPES = {5, 6, 18, 26, 27, 30, 31, 32, 33, 34, 36, 37, 38, 39, 40, 41, 42, 43}
# MAV_TYPE -> (vehicle_type, rotor_count)
MAV_TYPES = {
    1: ("fixed_wing", None), 2: ("multicopter", 4), 3: ("multicopter", 2), 4: ("unknown", None),  # 4: helicopter
    10: ("ground", None), 11: ("ground", None), 13: ("multicopter", 6), 14: ("multicopter", 8),
    15: ("multicopter", 3), 19: ("vtol", 2), 20: ("vtol", 4), 21: ("vtol", None), 22: ("vtol", None),
    23: ("vtol", None), 24: ("vtol", None), 25: ("vtol", None), 29: ("multicopter", 12), 35: ("multicopter", 10),
}
AUTOPILOTS = {12: "px4", 3: "ardupilot"}
LANDED_STATES = {1: (True, False), 2: (False, True), 3: (False, True), 4: (False, True)}  # -> (landed, in_air)
PARAM_INT_TYPES = {1, 2, 3, 4, 5, 6}  # MAV_PARAM_TYPE_UINT8 .. INT32
_STATUSTEXT_LEVELS = ["emergency", "alert", "critical", "error", "warning", "notice", "info", "debug"]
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


class _Columns:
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


_EMPTY = _Columns(())
_TELEMETRY = USED_TYPES - {"HEARTBEAT", "PARAM_VALUE", "STATUSTEXT", "AUTOPILOT_VERSION"}


def read_tlog(path: str | Path, *, sysid: int | None = None, compid: int | None = None,
              dialect: str = "ardupilotmega", dropout_s: float = 1.0, ignore_messages=()) -> FlightLog:
    """Read a MAVLink .tlog; ``sysid``/``compid`` force the vehicle sender, ``dropout_s`` is the silence that
    counts as a dropout in the vehicle's stream, ``ignore_messages`` names message types not to map (e.g.
    ``("LOCAL_POSITION_NED",)`` to take position from GLOBAL_POSITION_INT)."""
    path = check_input_file(path)
    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        return _read(path, data, sysid, compid, dialect, dropout_s, ignore_messages)


def _read(path: Path, data, sysid, compid, dialect, dropout_s, ignore_messages) -> FlightLog:
    meta = LogMetadata(path=str(path), source_format="tlog")
    report = FramingReport()
    by_sender: dict[tuple[int, int], dict[str, list]] = defaultdict(lambda: defaultdict(list))
    seqs: dict[tuple[int, int], array] = defaultdict(lambda: array("B"))
    times: dict[tuple[int, int], array] = defaultdict(lambda: array("d"))
    t0_us = None
    last_us = None
    backwards = 0
    for _offset, ts_us, msg in iter_records(data, dialect_module(dialect), report):
        if t0_us is None:
            t0_us = ts_us
        elif ts_us < last_us:
            backwards += 1
        last_us = ts_us
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seqs[key].append(msg.get_seq())
        mtype = msg.get_type()
        t_s = (ts_us - t0_us) * 1e-6
        times[key].append(t_s)
        if mtype in USED_TYPES and mtype not in ignore_messages:
            store = by_sender[key]
            if mtype in COLUMNAR:
                if mtype not in store:
                    store[mtype] = _Columns(FIELDS[mtype])
                store[mtype].append(t_s, msg)
            else:
                store[mtype].append((t_s, _SLIM[mtype](*[getattr(msg, f, _DEFAULTS.get(f, 0)) for f in FIELDS[mtype]])))
    if report.n_packets == 0:
        raise LogFormatError(f"{path}: no MAVLink packets found (not a .tlog, or damaged throughout)")
    _report_framing(meta, report, len(data))
    if backwards:
        meta.warnings.append(f"{backwards} records have a timestamp earlier than the record before (sorted)")
    if t0_us is not None and t0_us > 1e15:  # microseconds after 2001-09-09: Unix time
        meta.start_time_utc_s = t0_us * 1e-6
    for k in times:
        by_sender[k]["_all"] = times[k]
    key = _choose_sender(path, by_sender, meta, sysid, compid)
    msgs = by_sender[key]
    _add_seq_loss(meta, seqs[key])
    _add_dropouts(meta, np.frombuffer(times[key], dtype=np.float64), dropout_s)
    _heartbeat_meta(meta, msgs.get("HEARTBEAT", []))
    meta.params.update(_params(msgs.get("PARAM_VALUE", []), meta.autopilot))
    for t, m in msgs.get("STATUSTEXT", []):
        level = _STATUSTEXT_LEVELS[m.severity] if 0 <= m.severity < 8 else str(m.severity)
        meta.messages.append(LogMessage(t, level, m.text.rstrip("\x00")))
    for _, m in msgs.get("AUTOPILOT_VERSION", [])[:1]:
        v = m.flight_sw_version
        meta.autopilot_version = f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"
    src = f"sysid {key[0]} compid {key[1]}"
    flog = FlightLog({}, meta)
    for signal in _signals(msgs, meta, src):
        keep = np.isfinite(signal.values).any(axis=1)  # a writer may send NaN for fields it does not have
        if keep.any():
            flog.add(signal if keep.all() else Signal.make(signal.name, signal.t_s[keep], signal.values[keep],
                                                           signal.source))
    if not flog.signals:
        raise InsufficientDataError(f"{path}: the vehicle ({src}) sent no telemetry px4mix maps to signals")
    return attach_segments(flog)


def _report_framing(meta: LogMetadata, r: FramingReport, size: int) -> None:
    meta.extra["mavlink_versions"] = {"v1": r.n_mavlink1, "v2": r.n_mavlink2}
    for off, n in r.skipped:
        if off == r.trailing_at:
            what = "truncated mid-packet" if r.truncated else "trailing garbage"
            report_damage(meta, f"{what}: {n} bytes from byte offset {off} to the end (of {size}) are not a "
                                f"complete MAVLink record; read up to offset {off}")
        else:
            report_damage(meta, f"corrupt data: skipped {n} bytes at byte offset {off}")
    if r.bad_crc:
        meta.warnings.append(f"{r.bad_crc} packet candidates failed the CRC check (counted in the skipped bytes)")
    if r.unknown_ids:
        ids = ", ".join(f"{k} x{v}" for k, v in sorted(r.unknown_ids.items()))
        meta.warnings.append(f"message ids not in the dialect, ignored: {ids}")


def _choose_sender(path, by_sender, meta: LogMetadata, sysid, compid) -> tuple[int, int]:
    def n_tele(k):
        return sum(len(v) for t, v in by_sender[k].items() if t in _TELEMETRY)

    senders = ", ".join(f"{s}/{c} ({len(by_sender[(s, c)]['_all'])} msgs)" for s, c in sorted(by_sender))
    if sysid is not None or compid is not None:
        keys = [k for k in by_sender if (sysid is None or k[0] == sysid) and (compid is None or k[1] == compid)]
        if not keys:
            raise ConfigError(f"{path}: no messages from sysid {sysid} compid {compid} (senders sysid/compid: {senders})")
        key = max(keys, key=n_tele)
        meta.assumptions.append(f"vehicle sender sysid {key[0]} compid {key[1]} chosen by the caller")
        return key
    autopilots = []
    for k, d in by_sender.items():
        hb = [m for _, m in d.get("HEARTBEAT", [])]
        if hb and hb[-1].autopilot != MAV_AUTOPILOT_INVALID and hb[-1].type not in NON_VEHICLE_TYPES:
            autopilots.append(k)
    if autopilots:
        key = max(autopilots, key=lambda k: (n_tele(k), -k[1]))
        why = "autopilot HEARTBEAT"
    else:
        others = [k for k in by_sender if k[0] != GCS_SYSID and n_tele(k) > 0]
        if not others:
            raise InsufficientDataError(
                f"{path}: no vehicle in this tlog: no autopilot HEARTBEAT and no telemetry from a non-GCS sender "
                f"(senders sysid/compid: {senders})")
        key = max(others, key=n_tele)
        why = "no autopilot HEARTBEAT; sender with the most telemetry"
    if len(by_sender) > 1:
        meta.assumptions.append(f"vehicle sender sysid {key[0]} compid {key[1]} ({why}; {n_tele(key)} telemetry "
                                f"msgs) among senders {senders}; override with sysid=/compid=")
    else:
        meta.assumptions.append(f"vehicle sender sysid {key[0]} compid {key[1]} ({why})")
    return key


def _add_seq_loss(meta: LogMetadata, seq: list[int]) -> None:
    if len(seq) < 2:
        return
    steps = np.diff(np.asarray(seq, dtype=np.int64)) % 256
    lost = int(np.sum(steps[steps > 0] - 1))
    meta.extra["packets_lost"] = lost
    if lost and lost / (lost + len(seq)) > 0.01:
        meta.warnings.append(f"{lost} packets lost by sequence number ({100 * lost / (lost + len(seq)):.1f} %)")


def _add_dropouts(meta: LogMetadata, t_s: np.ndarray, dropout_s: float) -> None:
    if t_s.size < 2:
        return
    t = np.sort(t_s)
    dt = np.diff(t)
    for i in np.flatnonzero(dt > dropout_s):
        meta.dropouts.append(Dropout(float(t[i]), float(dt[i])))


def _heartbeat_meta(meta: LogMetadata, hbs: list) -> None:
    if not hbs:
        meta.assumptions.append("no HEARTBEAT from the vehicle: autopilot, vehicle type and armed state unknown")
        return
    last = hbs[-1][1]
    meta.autopilot = AUTOPILOTS.get(last.autopilot, "unknown")
    meta.vehicle_type, meta.rotor_count = MAV_TYPES.get(last.type, ("unknown", None))
    meta.extra["mav_type"] = int(last.type)
    meta.extra["mav_autopilot"] = int(last.autopilot)


def _params(pvs: list, autopilot: str) -> dict[str, float]:
    out = {}
    for _, m in pvs:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        value = float(m.param_value)
        if m.param_type in PARAM_INT_TYPES and (autopilot == "px4" or (np.isfinite(value) and value != int(value))):
            fmt = "<I" if m.param_type in (1, 3, 5) else "<i"  # MAV_PARAM_TYPE_UINT8/16/32 vs INT8/16/32
            value = float(struct.unpack(fmt, struct.pack("<f", value))[0])
        out[name] = value
    return out


def _signals(msgs: dict, meta: LogMetadata, src: str):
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
