"""Write MAVLink .tlog files: ``[8-byte big-endian microseconds][packet]`` records, written atomically.

``TlogWriter`` is the low-level part: feed it pymavlink message objects and a time (the MAVLink vehicle and the
simulator recorder use it). ``write_tlog`` turns a FlightLog's canonical signals into the messages
``px4mix.logs.tlog.reader.read_tlog`` reads, each at its signal's own sample times, so a written log reads back to
the same signals within MAVLink's field quantisation:

  signal              message.field                          quantisation on read-back
  euler, rates        ATTITUDE roll.. rollspeed..            float32 (~6e-8 relative)
  attitude_q          ATTITUDE_QUATERNION q1..q4             float32
  position/velocity   LOCAL_POSITION_NED x.. vx..            float32
  (also)              GLOBAL_POSITION_INT lat/lon/alt        1e-7 deg, 1 mm, vx.. 1 cm/s (read only without LPOS)
  specific_force      HIGHRES_IMU xacc.. (+ gyro)            float32
  motor_output        SERVO_OUTPUT_RAW servoN_raw            1 us of the PWM range -> 1/(max-min), e.g. 1e-3
  motor_demand        ACTUATOR_OUTPUT_STATUS actuator[]      float32 (MAVLink 2 only: message id 375 > 255)
  battery_voltage     BATTERY_STATUS voltages[], SYS_STATUS  1 mV
  battery_current     BATTERY_STATUS/SYS_STATUS current      10 mA (int16 cA, so |I| <= 327.67 A)
  armed               HEARTBEAT base_mode (1 Hz + every armed sample)
  landed / in_air     EXTENDED_SYS_STATE landed_state
  esc_rpm/voltage/cur ESC_TELEMETRY_1_TO_4, 5_TO_8, 9_TO_12 1 rpm, 10 mV, 10 mA (uint16; ardupilotmega, MAVLink 2)
  distance_to_ground  DISTANCE_SENSOR current_distance     1 cm (uint16), orientation PITCH_270 (down)
  thrust_setpoint     ATTITUDE_TARGET thrust                 float32 of |thrust_setpoint| (read back as pure -z)
  meta.params         PARAM_VALUE (PX4: int-valued params as INT32 bytewise in the float; else REAL32)
  meta.messages       STATUSTEXT (50 characters)
  time                8-byte timestamp, 1 us; the first record is at log time 0
A signal sampled at other times than its message partner (e.g. rates vs euler) is interpolated linearly onto
the partner's times. pymavlink packs extension fields in MAVLink 1 packets too; MAVLink 1 cannot carry ids > 255.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np

from px4mix.errors import ConfigError
from px4mix.flightlog import SIGNAL_SPECS, FlightLog, Signal, SignalName, interpolate_signal
from px4mix.frames import euler_from_quat, local_ned_to_geodetic, quat_from_euler
from px4mix.io import atomic_output_file
from px4mix.logs.common import motor_channels, pwm_range
from px4mix.logs.tlog.framing import dialect_module

log_ = logging.getLogger(__name__)

DEFAULT_START_TIME_US = 1_700_000_000_000_000  # 2023-11-14T22:13:20Z: fixed so written files are reproducible
# PX4 SITL default home (PX4_HOME_LAT / PX4_HOME_LON / PX4_HOME_ALT), used when the log has no geodetic origin
DEFAULT_HOME = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
_MAV_TYPE = {("multicopter", 2): 3, ("multicopter", 3): 15, ("multicopter", 4): 2, ("multicopter", 6): 13,
             ("multicopter", 8): 14, ("multicopter", 10): 35, ("multicopter", 12): 29}
_MAV_TYPE_BY_KIND = {"fixed_wing": 1, "ground": 10, "vtol": 22, "multicopter": 2}
_AUTOPILOT = {"px4": 12, "ardupilot": 3}
_SEVERITY = {"emergency": 0, "alert": 1, "critical": 2, "error": 3, "warning": 4, "notice": 5, "info": 6, "debug": 7}
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9


class TlogWriter:
    """Timestamped MAVLink records into a binary stream. One sequence counter per (sysid, compid)."""

    def __init__(self, stream: BinaryIO, *, sysid: int = 1, compid: int = 1, mavlink2: bool = True,
                 start_time_us: int = DEFAULT_START_TIME_US, dialect: str = "ardupilotmega") -> None:
        self.stream = stream
        self.sysid, self.compid, self.mavlink2 = sysid, compid, mavlink2
        self.start_time_us = int(start_time_us)
        self.mod = dialect_module(dialect)
        self._links: dict[tuple[int, int], object] = {}
        self.counts: dict[str, int] = {}

    @classmethod
    @contextlib.contextmanager
    def create(cls, path: str | Path, **kwargs) -> Iterator["TlogWriter"]:
        """A writer on ``path``; the file appears (atomically) only if the block completes."""
        with atomic_output_file(path, "wb") as (f, _tmp):
            yield cls(f, **kwargs)

    def _link(self, sysid: int, compid: int):
        key = (sysid, compid)
        if key not in self._links:
            self._links[key] = self.mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return self._links[key]

    def write(self, msg, t_s: float, *, sysid: int | None = None, compid: int | None = None) -> int:
        """Pack ``msg`` (a pymavlink message object) as from (sysid, compid) at log time ``t_s``; returns bytes written."""
        if not self.mavlink2 and msg.id > 255:
            raise ConfigError(f"{msg.get_type()} (id {msg.id}) cannot be sent in MAVLink 1 (ids <= 255)")
        link = self._link(self.sysid if sysid is None else sysid, self.compid if compid is None else compid)
        packet = msg.pack(link, force_mavlink1=not self.mavlink2)
        link.seq = (link.seq + 1) % 256
        return self.write_packet(packet, t_s, mtype=msg.get_type())

    def write_packet(self, packet: bytes, t_s: float, *, mtype: str = "raw") -> int:
        """Write an already packed MAVLink packet at log time ``t_s`` (seconds, >= 0)."""
        if not (t_s >= 0):
            raise ConfigError(f"tlog record time must be >= 0 s, got {t_s}")
        ts = self.start_time_us + int(round(t_s * 1e6))
        self.stream.write(ts.to_bytes(8, "big") + bytes(packet))
        self.counts[mtype] = self.counts.get(mtype, 0) + 1
        return 8 + len(packet)


def _time_base(log: FlightLog, *names: SignalName) -> np.ndarray | None:
    """Sample times of the first of ``names`` the log has: a message built from several signals is sent at those."""
    return next((log[n].t_s for n in names if log.has(n)), None)


def _at(log: FlightLog, name: SignalName, t_s: np.ndarray) -> np.ndarray | None:
    """Signal ``name`` linearly interpolated onto ``t_s`` (held at the ends), or None if absent."""
    if not log.has(name):
        return None
    s = log[name]
    if np.array_equal(s.t_s, t_s):
        return s.values
    method = "previous" if name in (SignalName.ARMED, SignalName.LANDED, SignalName.IN_AIR) else "linear"
    v, _ = interpolate_signal(s.t_s, s.values, t_s, method, max_gap_s=np.inf)
    if method == "linear":  # hold the end values rather than leave NaN outside the signal's span
        v[t_s < s.t_s[0]] = s.values[0]
        v[t_s > s.t_s[-1]] = s.values[-1]
    return v


def _nan3(n: int) -> np.ndarray:
    return np.full((n, 3), np.nan)


def _mav_type(meta) -> int:
    return _MAV_TYPE.get((meta.vehicle_type, meta.rotor_count), _MAV_TYPE_BY_KIND.get(meta.vehicle_type, 0))


def build_messages(log: FlightLog, mod, *, mavlink2: bool = True, heartbeat_hz: float = 1.0) -> list[tuple[float, int, object]]:
    """(t_s, order, message) for everything write_tlog writes, unsorted."""
    meta, out = log.meta, []
    M = mod
    dur = log.duration_s
    # HEARTBEAT: 1 Hz from 0 plus every armed sample
    hb_t = np.arange(0.0, dur + 1e-9, 1.0 / heartbeat_hz)
    if log.has(SignalName.ARMED):
        hb_t = np.union1d(hb_t, log[SignalName.ARMED].t_s)
    armed = _at(log, SignalName.ARMED, hb_t)
    armed = np.zeros(hb_t.size) if armed is None else np.nan_to_num(armed[:, 0], nan=0.0)
    vtype, ap = _mav_type(meta), _AUTOPILOT.get(meta.autopilot, 0)
    for t, a in zip(hb_t, armed):
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if a > 0.5 else 0)
        out.append((t, 0, M.MAVLink_heartbeat_message(type=vtype, autopilot=ap, base_mode=base, custom_mode=0,
                                                      system_status=MAV_STATE_ACTIVE if a > 0.5 else MAV_STATE_STANDBY,
                                                      mavlink_version=3)))
    out += _param_messages(meta, M)
    for m in meta.messages:
        sev = _SEVERITY.get(m.level, 6)
        out.append((max(m.t_s, 0.0), 2, M.MAVLink_statustext_message(severity=sev, text=m.text[:50].encode())))
    _attitude(log, M, out)
    _position(log, M, out)
    if log.has(SignalName.SPECIFIC_FORCE):
        s = log[SignalName.SPECIFIC_FORCE]
        gyro = _at(log, SignalName.ANGULAR_VELOCITY, s.t_s)
        upd = 0b111 | (0b111000 if gyro is not None else 0)
        gyro = np.zeros((len(s), 3)) if gyro is None else gyro
        for t, f, g in zip(s.t_s, s.values, gyro):
            out.append((t, 5, M.MAVLink_highres_imu_message(
                time_usec=int(round(t * 1e6)), xacc=f[0], yacc=f[1], zacc=f[2], xgyro=g[0], ygyro=g[1], zgyro=g[2],
                xmag=0, ymag=0, zmag=0, abs_pressure=0, diff_pressure=0, pressure_alt=0, temperature=0,
                fields_updated=upd, id=0)))
    _motors(log, M, out, mavlink2)
    _battery(log, M, out)
    _landed(log, M, out)
    if mavlink2 and hasattr(M, "MAVLink_esc_telemetry_1_to_4_message"):
        _esc(log, M, out)
    if log.has(SignalName.DISTANCE_TO_GROUND):
        s = log[SignalName.DISTANCE_TO_GROUND]
        for t, d in zip(s.t_s, s.values[:, 0]):
            if np.isfinite(d):
                out.append((t, 9, M.MAVLink_distance_sensor_message(
                    time_boot_ms=int(t * 1e3), min_distance=0, max_distance=65534,
                    current_distance=int(np.clip(round(d * 100), 0, 65534)), type=0, id=0, orientation=25,
                    covariance=255, horizontal_fov=0.0, vertical_fov=0.0, quaternion=[0.0] * 4, signal_quality=0)))
    if log.has(SignalName.THRUST_SETPOINT):
        s = log[SignalName.THRUST_SETPOINT]
        for t, f in zip(s.t_s, np.linalg.norm(s.values, axis=1)):
            if np.isfinite(f):  # type_mask: ignore body rates (1|2|4) and attitude (128)
                out.append((t, 9, M.MAVLink_attitude_target_message(
                    time_boot_ms=int(t * 1e3), type_mask=135, q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.0,
                    body_pitch_rate=0.0, body_yaw_rate=0.0, thrust=float(f))))
    return out


def _param_messages(meta, M) -> list:
    out, names = [], sorted(meta.params)
    for i, name in enumerate(names):
        v = float(meta.params[name])
        ptype, value = MAV_PARAM_TYPE_REAL32, v
        if v == int(v) and abs(v) < 2**31 and meta.autopilot in ("px4", "ardupilot"):
            ptype = MAV_PARAM_TYPE_INT32
            if meta.autopilot == "px4":  # the int32's bytes sent inside the float
                value = float(np.array([int(v)], dtype="<i4").view("<f4")[0])
        out.append((0.0, 1, M.MAVLink_param_value_message(param_id=name[:16].encode(), param_value=value,
                                                          param_type=ptype, param_count=len(names), param_index=i)))
    return out


def _attitude(log: FlightLog, M, out: list) -> None:
    eul_src = SignalName.EULER if log.has(SignalName.EULER) else SignalName.ATTITUDE_Q if log.has(SignalName.ATTITUDE_Q) else None
    if eul_src is not None:
        s = log[eul_src]
        eul = s.values if eul_src == SignalName.EULER else euler_from_quat(s.values)
        rates = _at(log, SignalName.ANGULAR_VELOCITY, s.t_s)
        rates = _nan3(len(s)) if rates is None else rates
        for t, e, w in zip(s.t_s, eul, rates):
            out.append((t, 3, M.MAVLink_attitude_message(time_boot_ms=int(t * 1e3), roll=e[0], pitch=e[1], yaw=e[2],
                                                         rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2])))
    q_src = SignalName.ATTITUDE_Q if log.has(SignalName.ATTITUDE_Q) else SignalName.EULER if log.has(SignalName.EULER) else None
    if q_src is not None:
        s = log[q_src]
        q = s.values if q_src == SignalName.ATTITUDE_Q else quat_from_euler(s.values)
        rates = _at(log, SignalName.ANGULAR_VELOCITY, s.t_s)
        rates = _nan3(len(s)) if rates is None else rates
        for t, qq, w in zip(s.t_s, q, rates):
            out.append((t, 3, M.MAVLink_attitude_quaternion_message(
                time_boot_ms=int(t * 1e3), q1=qq[0], q2=qq[1], q3=qq[2], q4=qq[3], rollspeed=w[0], pitchspeed=w[1],
                yawspeed=w[2], repr_offset_q=[0.0, 0.0, 0.0, 0.0])))


def _position(log: FlightLog, M, out: list) -> None:
    t_s = _time_base(log, SignalName.POSITION_NED, SignalName.VELOCITY_NED)
    if t_s is None:
        return
    pos = _at(log, SignalName.POSITION_NED, t_s)
    vel = _at(log, SignalName.VELOCITY_NED, t_s)
    pos = _nan3(t_s.size) if pos is None else pos
    vel = _nan3(t_s.size) if vel is None else vel
    for t, p, v in zip(t_s, pos, vel):
        out.append((t, 4, M.MAVLink_local_position_ned_message(time_boot_ms=int(t * 1e3), x=p[0], y=p[1], z=p[2],
                                                               vx=v[0], vy=v[1], vz=v[2])))
    if not log.has(SignalName.POSITION_NED):  # no position: no global position either
        return
    home = log.meta.extra.get("geodetic_origin", DEFAULT_HOME)
    lat, lon, alt = local_ned_to_geodetic(pos, home["lat_deg"], home["lon_deg"], home["alt_m"])
    yaw = _at(log, SignalName.EULER, t_s)
    hdg = np.full(t_s.size, 65535)  # UINT16_MAX: heading unknown
    if yaw is not None:
        ok = np.isfinite(yaw[:, 2])
        hdg[ok] = np.round(np.degrees(yaw[ok, 2]) % 360 * 100).astype(int) % 36000
    vcm = np.clip(np.round(np.nan_to_num(vel) * 100), -32767, 32767).astype(int)
    for i in np.flatnonzero(np.isfinite(pos).all(axis=1)):  # no fix, no message
        t = t_s[i]
        out.append((t, 4, M.MAVLink_global_position_int_message(
            time_boot_ms=int(t * 1e3), lat=int(round(lat[i] * 1e7)), lon=int(round(lon[i] * 1e7)),
            alt=int(round(alt[i] * 1e3)), relative_alt=int(round(-pos[i, 2] * 1e3)), vx=int(vcm[i, 0]),
            vy=int(vcm[i, 1]), vz=int(vcm[i, 2]), hdg=int(hdg[i]))))


def _motors(log: FlightLog, M, out: list, mavlink2: bool) -> None:
    if log.has(SignalName.MOTOR_OUTPUT):
        s = log[SignalName.MOTOR_OUTPUT]
        n = min(s.values.shape[1], 16)
        ch, _ = motor_channels(log.meta.params, 16, n)
        lohi = [pwm_range(log.meta.params, c)[:2] for c in ch]
        for t, u in zip(s.t_s, s.values):
            pwm = [0] * 16
            for k, c in enumerate(ch):
                lo, hi = lohi[k]
                pwm[c] = int(round(lo + (hi - lo) * float(np.clip(np.nan_to_num(u[k]), 0.0, 1.0))))
            out.append((t, 6, M.MAVLink_servo_output_raw_message(time_usec=int(round(t * 1e6)) & 0xFFFFFFFF, port=0,
                                                                 **{f"servo{j + 1}_raw": pwm[j] for j in range(16)})))
    if log.has(SignalName.MOTOR_DEMAND) and mavlink2:
        s = log[SignalName.MOTOR_DEMAND]
        n = min(s.values.shape[1], 32)
        for t, u in zip(s.t_s, s.values):
            act = [0.0] * 32
            act[:n] = [float(x) for x in u[:n]]
            out.append((t, 6, M.MAVLink_actuator_output_status_message(time_usec=int(round(t * 1e6)), active=n,
                                                                       actuator=act)))


def _battery(log: FlightLog, M, out: list) -> None:
    t_s = _time_base(log, SignalName.BATTERY_VOLTAGE, SignalName.BATTERY_CURRENT)
    if t_s is None:
        return
    volt = _at(log, SignalName.BATTERY_VOLTAGE, t_s)
    cur = _at(log, SignalName.BATTERY_CURRENT, t_s)
    mv = None if volt is None else np.round(np.nan_to_num(volt[:, 0], nan=-1.0) * 1e3).astype(np.int64)  # < 0: unknown
    ca = np.full(t_s.size, -1)  # -1: current not measured
    if cur is not None:
        ok = np.isfinite(cur[:, 0])
        ca[ok] = np.clip(np.round(cur[ok, 0] * 100), -32767, 32767).astype(int)
    for i, t in enumerate(t_s):
        cells = [65535] * 10
        if mv is not None and mv[i] >= 0:  # PX4 style: the total in chunks of at most 65534 mV
            rest, k = int(mv[i]), 0
            while k < 10 and (rest > 0 or k == 0):
                cells[k] = min(rest, 65534)
                rest -= cells[k]
                k += 1
        out.append((t, 7, M.MAVLink_battery_status_message(
            id=0, battery_function=0, type=0, temperature=32767, voltages=cells, current_battery=int(ca[i]),
            current_consumed=-1, energy_consumed=-1, battery_remaining=-1, time_remaining=0, charge_state=0,
            voltages_ext=[0, 0, 0, 0], mode=0, fault_bitmask=0)))
        out.append((t, 7, M.MAVLink_sys_status_message(
            onboard_control_sensors_present=0, onboard_control_sensors_enabled=0, onboard_control_sensors_health=0,
            load=0, voltage_battery=65535 if mv is None or mv[i] < 0 else int(min(mv[i], 65534)), current_battery=int(ca[i]),
            battery_remaining=-1, drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0, errors_count3=0,
            errors_count4=0)))


def _esc(log: FlightLog, M, out: list) -> None:
    names = [n for n in (SignalName.ESC_RPM, SignalName.ESC_VOLTAGE, SignalName.ESC_CURRENT) if log.has(n)]
    if not names:
        return
    t_s = log[names[0]].t_s
    n = log[names[0]].values.shape[1]
    cols = {}
    for name, scale in ((SignalName.ESC_RPM, 1.0), (SignalName.ESC_VOLTAGE, 100.0), (SignalName.ESC_CURRENT, 100.0)):
        v = _at(log, name, t_s)
        v = np.zeros((t_s.size, n)) if v is None else v[:, :n]
        cols[name] = np.clip(np.round(np.nan_to_num(v) * scale), 0, 65535).astype(int)
    for first in range(0, min(n, 12), 4):
        cls = getattr(M, f"MAVLink_esc_telemetry_{first + 1}_to_{first + 4}_message")
        for i, t in enumerate(t_s):
            block = {k: [int(x) for x in c[i, first : first + 4]] + [0] * max(0, first + 4 - n) for k, c in cols.items()}
            out.append((t, 9, cls(temperature=[0] * 4, voltage=block[SignalName.ESC_VOLTAGE],
                                  current=block[SignalName.ESC_CURRENT], totalcurrent=[0] * 4,
                                  rpm=block[SignalName.ESC_RPM], count=[0] * 4)))


def _landed(log: FlightLog, M, out: list) -> None:
    names = [n for n in (SignalName.LANDED, SignalName.IN_AIR) if log.has(n)]
    if not names:
        return
    t_s = np.unique(np.concatenate([log[n].t_s for n in names]))
    landed = _at(log, SignalName.LANDED, t_s)
    in_air = _at(log, SignalName.IN_AIR, t_s)
    for i, t in enumerate(t_s):
        if landed is not None:
            state = 1 if landed[i, 0] > 0.5 else 2  # MAV_LANDED_STATE_ON_GROUND / IN_AIR
        else:
            state = 2 if in_air[i, 0] > 0.5 else 1
        out.append((t, 8, M.MAVLink_extended_sys_state_message(vtol_state=0, landed_state=state)))


def _from_time_zero(log: FlightLog) -> FlightLog:
    if all(not len(s) or s.t_s[0] >= 0 for s in log.signals.values()):
        return log
    out = FlightLog({}, log.meta, log.segments)
    for s in log.signals.values():
        if not len(s) or s.t_s[0] >= 0:
            out.add(s)
            continue
        keep = s.t_s >= 0
        t, v = s.t_s[keep], s.values[keep]
        if SIGNAL_SPECS[s.name].kind == "state" and not (t.size and t[0] == 0):
            last = np.flatnonzero(~keep)[-1]
            t, v = np.r_[0.0, t], np.vstack([s.values[last], v])
        log_.info("%s: %s: %d samples before t = 0 s not written", log.meta.path, s.name.value, int((~keep).sum()))
        if t.size:
            out.add(Signal.make(s.name, t, v, s.source))
    return out


def write_tlog(path: str | Path, log: FlightLog, *, sysid: int = 1, compid: int = 1, mavlink2: bool = True,
               heartbeat_hz: float = 1.0, dialect: str = "ardupilotmega") -> dict[str, int]:
    """Write ``log``'s canonical signals as a .tlog (atomically); returns message counts by type.

    A tlog starts at t = 0: samples before it are dropped (logged), except that a state signal's last sample at
    or before 0 becomes its state at t = 0."""
    log = _from_time_zero(log)
    mod = dialect_module(dialect)
    if not mavlink2 and log.has(SignalName.MOTOR_DEMAND):
        log_.warning("%s: motor_demand not written: ACTUATOR_OUTPUT_STATUS (id 375) needs MAVLink 2", path)
    msgs = build_messages(log, mod, mavlink2=mavlink2, heartbeat_hz=heartbeat_hz)
    msgs.sort(key=lambda r: (r[0], r[1]))
    start = int(round(log.meta.start_time_utc_s * 1e6)) if log.meta.start_time_utc_s else DEFAULT_START_TIME_US
    with TlogWriter.create(path, sysid=sysid, compid=compid, mavlink2=mavlink2, start_time_us=start,
                           dialect=dialect) as w:
        for t, _, m in msgs:
            w.write(m, float(t))
    return dict(w.counts)
