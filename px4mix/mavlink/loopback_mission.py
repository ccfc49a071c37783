"""The loopback-test mission and the MAVLink client that flies it, in lockstep with the vehicle loop.

The client is an ordinary MAVLink 2 peer on its own UDP socket (127.0.0.1): it only sees what arrives over the
wire (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, ACTUATOR_OUTPUT_STATUS, COMMAND_ACK) and only acts by sending
messages (COMMAND_LONG, SET_MESSAGE_INTERVAL, SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET). It runs as
the server's ``on_tick`` hook, so a run is step-for-step reproducible and runs faster than real time.
Mission: arm, takeoff, hover low in ground effect, waypoints at speed, offboard attitude steps, land.
"""

from __future__ import annotations

import math
import socket
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.errors import ConfigError, InputFileError
from px4mix.frames import euler_from_quat, quat_from_euler
from px4mix.mavlink.modes import FlightMode
from px4mix.mavlink.telemetry import HOME_ALT_AMSL_M

POS_MASK = 0b0000_1000_0000_0000  # position + velocity and acceleration feed-forward + yaw (ignore yaw rate)
ATT_MASK = 0b0000_0111  # attitude quaternion + thrust, ignore body rates
SETPOINT_PERIOD_S = 0.02  # 50 Hz offboard stream (PX4 needs > 2 Hz)


@dataclass(frozen=True)
class LoopbackMission:
    takeoff_alt_m: float = 2.5  # above home
    ge_height_m: float = 0.25  # rotor-plane height for the ground-effect hover (about 2 R on a 10-inch quad)
    ge_hold_s: float = 4.0
    waypoints_m: tuple = ((6.0, 0.0), (6.0, 6.0), (0.0, 6.0), (0.0, 0.0))  # north, east at takeoff altitude
    speed_mps: float = 4.0
    pause_s: float = 1.0
    att_step_deg: float = 10.0
    att_step_s: float = 0.8
    settle_s: float = 2.0
    timeout_s: float = 180.0  # simulated seconds before the run is declared failed

    @classmethod
    def short(cls) -> "LoopbackMission":
        return cls(ge_hold_s=2.0, waypoints_m=((4.0, 0.0), (4.0, 3.0)), pause_s=0.5, att_step_s=0.6, settle_s=1.0)


def load_mission(spec: str | None) -> LoopbackMission:
    """None or 'standard', 'short', or a TOML file overriding LoopbackMission fields."""
    if spec in (None, "standard"):
        return LoopbackMission()
    if spec == "short":
        return LoopbackMission.short()
    path = Path(spec)
    if not path.is_file():
        raise InputFileError(f"{path}: mission file not found (or use 'standard' / 'short')")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    known = {f.name for f in fields(LoopbackMission)}
    bad = set(doc) - known
    if bad:
        raise ConfigError(f"{path}: unknown keys {sorted(bad)} (known: {', '.join(sorted(known))})")
    if "waypoints_m" in doc:
        doc["waypoints_m"] = tuple(tuple(float(c) for c in p) for p in doc["waypoints_m"])
    m = replace(LoopbackMission(), **doc)
    if m.takeoff_alt_m <= m.ge_height_m or m.speed_mps <= 0 or m.ge_height_m <= 0:
        raise ConfigError(f"{path}: needs takeoff_alt_m > ge_height_m > 0 and speed_mps > 0")
    return m


@dataclass
class Samples:
    """What the client logged, per phase: (t_s, value, setpoint) rows."""

    pos: list = field(default_factory=list)  # (t, phase, pos(3), sp(3))
    att: list = field(default_factory=list)  # (t, phase, rpy(3), sp_rpy(3))
    motors: list = field(default_factory=list)  # (t, pwm(n))
    events: list = field(default_factory=list)  # (t, text)
    att_steps: list = field(default_factory=list)  # (t_start, t_end) of each attitude step


class MissionClient:
    """Lockstep MAVLink client; ``tick(vehicle, t_s)`` is the server's on_tick hook (vehicle is not used)."""

    def __init__(self, mission: LoopbackMission, n_motors: int, sysid: int = 255, compid: int = 190):
        self.mission = mission
        self.n_motors = n_motors
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.vehicle_addr: tuple | None = None
        self.enc = mav.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.dec = mav.MAVLink(None)
        self.dec.robust_parsing = True
        self.samples = Samples()
        self.t = 0.0
        self.lpos = None
        self.att = None
        self.hb = None
        self.landed_state = None
        self.acks: dict[int, int] = {}
        self.phase = "connect"
        self.done = False
        self.failed: str | None = None
        self._sp_pos = None
        self._sp_att = None
        self._last_sp_t = -1.0
        self._script = self._run()

    # pymavlink "file"
    def write(self, data: bytes) -> None:
        if self.vehicle_addr is not None:
            self.sock.sendto(bytes(data), self.vehicle_addr)

    def close(self) -> None:
        self.sock.close()

    # --- the tick ----------------------------------------------------------------------------------------------

    def tick(self, _vehicle, t_s: float) -> None:
        self.t = t_s
        self._receive()
        if self.done:
            return
        if t_s > self.mission.timeout_s:
            self._fail(f"mission not finished after {self.mission.timeout_s} s (phase {self.phase})")
            return
        self._stream_setpoint()
        try:
            next(self._script)
        except StopIteration:
            self.done = True

    def _fail(self, why: str) -> None:
        self.failed = why
        self.done = True
        self.samples.events.append((self.t, f"FAILED: {why}"))

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return
            self.vehicle_addr = self.vehicle_addr or addr
            for m in self.dec.parse_buffer(data) or []:
                self._on_message(m)
            self.dec.buf, self.dec.buf_index = bytearray(), 0

    def _on_message(self, m) -> None:
        name = m.get_type()
        if name == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.hb = m
        elif name == "LOCAL_POSITION_NED":
            self.lpos = m
            sp = self._sp_pos if self._sp_pos is not None else (math.nan,) * 3
            self.samples.pos.append((m.time_boot_ms / 1e3, self.phase, (m.x, m.y, m.z), tuple(sp[:3])))
        elif name == "ATTITUDE":
            self.att = m
            sp = euler_from_quat(np.array(self._sp_att[0])) if self._sp_att is not None else (math.nan,) * 3
            self.samples.att.append((m.time_boot_ms / 1e3, self.phase, (m.roll, m.pitch, m.yaw), tuple(sp)))
        elif name == "ACTUATOR_OUTPUT_STATUS":
            self.samples.motors.append((m.time_usec / 1e6, tuple(m.actuator[: self.n_motors])))
        elif name == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif name == "COMMAND_ACK":
            self.acks[m.command] = m.result

    # --- sending -------------------------------------------------------------------------------------------

    def _command(self, cmd: int, *p: float) -> None:
        p = list(p) + [math.nan] * (7 - len(p))
        self.acks.pop(cmd, None)
        self.enc.send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def _stream_setpoint(self) -> None:
        if self.t - self._last_sp_t < SETPOINT_PERIOD_S - 1e-9:
            return
        ms = int(self.t * 1000)
        if self._sp_pos is not None:
            n, e, d, vn, ve, vd, yaw = self._sp_pos[:7]
            an, ae, ad = self._sp_pos[7:10] if len(self._sp_pos) >= 10 else (0.0, 0.0, 0.0)
            self.enc.send(mav.MAVLink_set_position_target_local_ned_message(
                ms, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS_MASK, n, e, d, vn, ve, vd, an, ae, ad, yaw, 0))
            self._last_sp_t = self.t
        elif self._sp_att is not None:
            q, thrust = self._sp_att
            self.enc.send(mav.MAVLink_set_attitude_target_message(ms, 1, 1, ATT_MASK, list(q), 0, 0, 0, thrust))
            self._last_sp_t = self.t

    # --- the script (a generator: one step per tick) --------------------------------------------------------

    def _wait(self, pred, timeout_s: float, what: str):
        t_end = self.t + timeout_s
        while not pred():
            if self.t > t_end:
                self._fail(f"timed out waiting for {what}")
                return
            yield

    def _sleep(self, seconds: float):
        t_end = self.t + seconds
        while self.t < t_end - 1e-9:
            yield

    def _mode(self) -> FlightMode | None:
        return FlightMode.from_custom_mode(self.hb.custom_mode) if self.hb is not None else None

    def _goto(self, target_ned, speed: float, accel: float = 3.0):
        """Stream a straight-line position + velocity setpoint to ``target_ned``: trapezoidal speed profile with
        ``speed`` and ``accel`` (PX4 MPC_XY_CRUISE-like speed, MPC_ACC_HOR = 3 m/s^2 default)."""
        start = np.array(self._sp_pos[:3])
        target = np.asarray(target_ned, dtype=float)
        dist = float(np.linalg.norm(target - start))
        if dist < 1e-6:
            return
        direction = (target - start) / dist
        v = min(speed, math.sqrt(dist * accel))  # triangle profile when the leg is too short to reach speed
        t_acc = v / accel
        d_acc = 0.5 * accel * t_acc ** 2
        dur = 2 * t_acc + (dist - 2 * d_acc) / v
        t0 = self.t
        while self.t - t0 < dur:
            s = self.t - t0
            if s < t_acc:
                d, vel, acc = 0.5 * accel * s * s, accel * s, accel
            elif s > dur - t_acc:
                r = dur - s
                d, vel, acc = dist - 0.5 * accel * r * r, accel * r, -accel
            else:
                d, vel, acc = d_acc + v * (s - t_acc), v, 0.0
            self._sp_pos = (*(start + direction * d), *(direction * vel), 0.0, *(direction * acc))
            yield
        self._sp_pos = (*target, 0.0, 0.0, 0.0, 0.0)

    def _run(self):
        m = self.mission
        ev = self.samples.events
        yield from self._wait(lambda: self.hb is not None and self.lpos is not None, 5.0, "heartbeat and position")
        if self.done:
            return
        for msg_id, hz in ((mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50), (mav.MAVLINK_MSG_ID_ATTITUDE, 50),
                           (mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 50), (mav.MAVLINK_MSG_ID_HIGHRES_IMU, -1),
                           (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1), (mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, -1)):
            self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz if hz > 0 else -1)
        home_down = self.lpos.z
        self.phase = "takeoff"
        # PX4 climbs to at least MIS_TAKEOFF_ALT: lower it first when the mission takes off lower than that
        self.enc.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", min(m.takeoff_alt_m, 2.5), 9))
        self._command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        yield from self._wait(lambda: self.acks.get(mav.MAV_CMD_COMPONENT_ARM_DISARM) == 0, 1.0, "arm ACK")
        self._command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                      HOME_ALT_AMSL_M - home_down + m.takeoff_alt_m)
        alt_down = home_down - m.takeoff_alt_m
        yield from self._wait(lambda: self._mode() == FlightMode.HOLD and abs(self.lpos.z - alt_down) < 0.2,
                              m.takeoff_alt_m / 1.0 + 10.0, "takeoff altitude")
        if self.done:
            return
        ev.append((self.t, "takeoff done"))
        self._sp_pos = (self.lpos.x, self.lpos.y, alt_down, 0.0, 0.0, 0.0, 0.0)
        yield from self._sleep(0.2)
        self._command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        yield from self._wait(lambda: self._mode() == FlightMode.OFFBOARD, 2.0, "offboard mode")
        if self.done:
            return
        # hover low in ground effect
        self.phase = "descend"
        ge_down = -m.ge_height_m
        yield from self._goto((self._sp_pos[0], self._sp_pos[1], ge_down), 0.7)
        yield from self._sleep(m.settle_s)
        self.phase = "ground_effect"
        yield from self._sleep(m.ge_hold_s)
        self.phase = "climb"
        yield from self._goto((self._sp_pos[0], self._sp_pos[1], alt_down), 1.0)
        yield from self._sleep(m.settle_s)
        # waypoints at speed
        self.phase = "waypoints"
        for n, e in m.waypoints_m:
            yield from self._goto((n, e, alt_down), m.speed_mps)
            yield from self._sleep(m.pause_s)
        self.phase = "settle"
        yield from self._sleep(m.settle_s)
        # attitude steps at hover thrust (estimated from the collective PX4 reports: MPC_THR_HOVER is not read
        # here, the client stays a pure MAVLink peer and uses the nominal value it was given)
        hold = self._sp_pos
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            self.phase = "attitude_steps"
            rpy = np.zeros(3)
            rpy[axis] = sign * math.radians(m.att_step_deg)
            self._sp_pos = None
            self._sp_att = (tuple(quat_from_euler(rpy)), self.hover_thrust / math.cos(math.radians(m.att_step_deg)))
            t_step = self.t
            yield from self._sleep(m.att_step_s)
            self.samples.att_steps.append((t_step, self.t))
            self._sp_att = None
            self.phase = "recover"
            self._sp_pos = (self.lpos.x, self.lpos.y, hold[2], 0.0, 0.0, 0.0, 0.0)
            yield from self._sleep(m.settle_s)
        # land
        self.phase = "land"
        self._command(mav.MAV_CMD_NAV_LAND)
        yield from self._wait(lambda: self._mode() == FlightMode.LAND, 2.0, "land mode")
        self._sp_pos = None
        yield from self._wait(lambda: self.hb is not None and not self.hb.base_mode & 128,
                              m.takeoff_alt_m / 0.7 + 10.0, "disarm after landing")
        ev.append((self.t, "landed and disarmed"))

    hover_thrust: float = 0.5  # normalised collective for the attitude steps; set by the runner
