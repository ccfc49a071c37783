"""The MAVLink side of the vehicle: parse what arrives on each link, answer like PX4, stream telemetry.

``MavlinkVehicle`` owns no sockets and never blocks: it is driven by ``tick(t_s, dt_s)`` (receive, control,
transmit) from px4mix.mavlink.server or a test. Every datagram is parsed on its own (UDP frames do not span
datagrams), with pymavlink's robust parser; anything malformed, unknown, addressed to another system or
failing the signing policy is counted in ``stats`` and dropped. At most ``rx_budget`` datagrams are taken
per link per tick, so a flood cannot starve the control loop or telemetry.
"""

from __future__ import annotations

import collections
import logging
import math
import struct
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink import offboard
from px4mix.mavlink.backend import VehicleBackend
from px4mix.mavlink.commander import ACCEPTED, Commander, CommandOutcome, FORCE_DISARM_MAGIC
from px4mix.mavlink.failsafe import BatteryEstimator
from px4mix.mavlink.mission_protocol import MissionProtocol
from px4mix.mavlink.modes import FlightMode, Severity
from px4mix.mavlink.vehicle_commands import NavigationCommands, hardware_uid  # noqa: F401 (re-exported)
from px4mix.mavlink.params import build_parameter_store, decode_wire_value, encode_wire_value, wire_name
from px4mix.mavlink.signing import MessageSigner
from px4mix.mavlink.streams import StreamTable
from px4mix.mavlink.telemetry import TelemetryBuilder, TelemetryContext
from px4mix.mavlink.transport import Link, Peer
from px4mix.errors import ConfigError

log = logging.getLogger(__name__)

PARAM_BURST_PER_TICK = 25  # PARAM_VALUEs sent per tick while answering PARAM_REQUEST_LIST
RX_BUDGET_PER_TICK = 64
Recorder = Callable[[float, str, object], None]  # (t_s, "rx" | "tx", pymavlink message)


@dataclass
class VehicleStats:
    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0  # bad CRC, bad prefix, truncated, wrong length
    unknown_ids: int = 0
    other_target: int = 0  # addressed to another system or component
    signing_rejected: int = 0
    internal_errors: int = 0  # a handler raised on odd field values; counted, never propagated
    rx_deferred_ticks: int = 0  # ticks where the receive budget left datagrams queued
    unsupported_commands: int = 0
    handled: collections.Counter = field(default_factory=collections.Counter)
    command_results: collections.Counter = field(default_factory=collections.Counter)
    sent: collections.Counter = field(default_factory=collections.Counter)


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC16 = struct.Struct("<H")
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx  # what pymavlink itself uses when it is installed
except ImportError:  # pragma: no cover - pymavlink's pure-Python CRC then
    _mcrf4xx = None


def _capture_payload(mav_, crc_extra, payload, force_mavlink1=False):
    return crc_extra, payload


def _payload_of(msg) -> tuple[bytes, bytes]:
    """(crc_extra byte, payload with MAVLink 2's trailing zeros cut) of a message, packed once however many
    links send it: pymavlink's own field packing (the message's ``pack`` with its ``_pack`` step intercepted)."""
    cached = msg.__dict__.get("_pxm_payload")
    if cached is None:
        msg._pack = _capture_payload
        try:
            crc_extra, payload = msg.pack(None)
        finally:
            del msg._pack
        cached = msg._pxm_payload = (bytes((crc_extra,)), payload.rstrip(b"\0") or payload[:1])
    return cached


def frame_v2(encoder: mav.MAVLink, msg) -> bytes:
    """The unsigned MAVLink 2 frame pymavlink's ``encoder.send(msg)`` would write, advancing its sequence number
    the same way: header + payload + CRC-16/MCRF4XX with the message's CRC extra (tested byte for byte)."""
    crc_extra, payload = _payload_of(msg)
    msg_id = msg._header.msgId
    seq = encoder.seq
    body = _HEADER_V2.pack(253, len(payload), 0, 0, seq, encoder.srcSystem, encoder.srcComponent, msg_id & 0xFFFF,
                           msg_id >> 16) + payload
    frame = body + _CRC16.pack(_mcrf4xx(body[1:] + crc_extra, 0xFFFF))
    encoder.seq = (seq + 1) % 256
    encoder.total_packets_sent += 1
    encoder.total_bytes_sent += len(frame)
    return frame


class _Sink:
    """File-like target for a pymavlink encoder: keeps the last packed frame."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, data: bytes) -> None:
        self.last = bytes(data)


@dataclass
class _LinkState:
    link: Link
    encoder: mav.MAVLink
    sink: _Sink
    decoder: mav.MAVLink
    streams: StreamTable
    param_queues: dict = field(default_factory=dict)  # peer -> deque of parameter indices


MAX_INTERVAL_US = 100e6  # SET_MESSAGE_INTERVAL above 100 s is refused (MESSAGE_INTERVAL carries an int32)


class MavlinkVehicle(NavigationCommands):
    def __init__(self, backend: VehicleBackend, links: Sequence[Link], *, sysid: int = 1, compid: int = 1,
                 signer: MessageSigner | None = None, recorder: Recorder | None = None,
                 extra_params: dict[str, float] | None = None, rx_budget: int = RX_BUDGET_PER_TICK,
                 log_store=None, coalesce_datagrams: bool = True):
        if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
            raise ConfigError(f"sysid/compid must be 1..255, got {sysid}/{compid}")
        self.backend = backend
        self.sysid, self.compid = sysid, compid
        self.signer = signer
        self.recorder = recorder
        self.rx_budget = rx_budget
        self.stats = VehicleStats()
        self.params = build_parameter_store(backend, extra_params)
        self.params.listeners.append(self._on_param_changed)
        self.statustexts: collections.deque = collections.deque(maxlen=500)  # (t_s, severity, text) sent
        self._statustext_id = 0
        self.commander = Commander(self.params, notify=self.notify)
        self.commander.failsafes.battery = BatteryEstimator(self.params, backend.vehicle.battery.capacity_mah)
        self.commander.on_mission_reached = self._on_mission_reached
        self.commander.on_mission_current = self._on_mission_current
        self.missions = MissionProtocol(self._send, self.notify, self._on_plan_changed)
        self.log_store = log_store
        self.telemetry = TelemetryBuilder(TelemetryContext(backend.vehicle, self.commander, self.params, sysid,
                                                           uid=hardware_uid(backend.vehicle.name, sysid)))
        self.telemetry.builders[mav.MAVLINK_MSG_ID_MISSION_CURRENT] = self._mission_current_message
        self._links = [self._make_link_state(link) for link in links]
        for link in links:  # one datagram per run of frames a tick (UdpLink.coalesce), flushed at the tick's end
            if coalesce_datagrams and hasattr(link, "coalesce") and hasattr(link, "flush"):
                link.coalesce = True
        self._flush = [link.flush for link in links if getattr(link, "coalesce", False)]
        self._state = backend.state()
        self.commander.home_ned_m = np.array(self._state.position_ned_m, dtype=float)  # until arming sets it
        self._t_s = 0.0
        self._built: dict = {}
        self._handlers = {
            "HEARTBEAT": lambda ls, peer, m: None,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_SET": self._on_param_set,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_ACTUATOR_CONTROL_TARGET": self._on_set_actuator_control_target,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "MANUAL_CONTROL": self._on_manual_control,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global,
            "MISSION_COUNT": lambda ls, peer, m: self.missions.on_count(ls, peer, m, self._t_s),
            "MISSION_WRITE_PARTIAL_LIST": lambda ls, peer, m: self.missions.on_partial_list(ls, peer, m, self._t_s),
            "MISSION_ITEM_INT": lambda ls, peer, m: self.missions.on_item(ls, peer, m, self._t_s),
            "MISSION_ITEM": lambda ls, peer, m: self.missions.on_item(ls, peer, m, self._t_s),
            "MISSION_REQUEST_LIST": lambda ls, peer, m: self.missions.on_request_list(ls, peer, m, self._t_s),
            "MISSION_REQUEST_INT": lambda ls, peer, m: self.missions.on_request(ls, peer, m, self._t_s, True),
            "MISSION_REQUEST": lambda ls, peer, m: self.missions.on_request(ls, peer, m, self._t_s, False),
            "MISSION_ACK": lambda ls, peer, m: self.missions.on_ack(ls, peer, m, self._t_s),
            "MISSION_CLEAR_ALL": lambda ls, peer, m: self.missions.on_clear_all(ls, peer, m, self._t_s),
            "MISSION_SET_CURRENT": self._on_mission_set_current,
        }
        self._handlers["HEARTBEAT"] = self._on_heartbeat
        if log_store is not None:
            self._handlers.update(log_store.handlers(self))
        self._commands = {
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mav.MAV_CMD_DO_SET_MODE: self._cmd_do_set_mode,
            mav.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: self._cmd_land,
        }
        self._commands.update(self.navigation_commands())
        self.commander.disarm_listener = self._on_disarmed

    # --- links -------------------------------------------------------------------------------------------------

    def _make_link_state(self, link: Link) -> _LinkState:
        sink = _Sink()
        enc = mav.MAVLink(sink, srcSystem=self.sysid, srcComponent=self.compid)
        if self.signer is not None:
            self.signer.configure_encoder(enc)
        dec = mav.MAVLink(None)
        dec.robust_parsing = True
        return _LinkState(link, enc, sink, dec, StreamTable())

    @property
    def links(self) -> list[Link]:
        return [ls.link for ls in self._links]

    def stream_table(self, link_index: int = 0) -> StreamTable:
        return self._links[link_index].streams

    # --- the tick ------------------------------------------------------------------------------------------------

    def tick(self, t_s: float, dt_s: float) -> None:
        self.receive(t_s)
        self.control(t_s, dt_s)
        self.missions.update(t_s)
        self.transmit(t_s)
        if self.log_store is not None:
            self.log_store.update(self, t_s)
        self.flush_links()

    def flush_links(self) -> None:
        for flush in self._flush:
            flush()

    def receive(self, t_s: float) -> None:
        self._t_s = t_s
        before = (self.commander.mode, self.commander.armed)
        for ls in self._links:
            packets = ls.link.recv(self.rx_budget)
            if len(packets) >= self.rx_budget:
                self.stats.rx_deferred_ticks += 1
            for data, peer in packets:
                self._handle_datagram(ls, data, peer)
        if (self.commander.mode, self.commander.armed) != before:
            self._broadcast(mav.MAVLINK_MSG_ID_HEARTBEAT)  # show mode/arming changes at once

    def control(self, t_s: float, dt_s: float) -> None:
        before = (self.commander.mode, self.commander.armed)
        sp = self.commander.update(self._state, t_s, dt_s)
        self.backend.set_armed(self.commander.armed)
        if sp is not None:
            self.backend.set_setpoint(sp)
        self.backend.step(dt_s)
        self._state = self.backend.state()
        self._state.armed = self.commander.armed
        battery = self.commander.failsafes.battery
        if battery is not None:  # the estimate of commander.update above (nothing changes it in between)
            self._state.battery_remaining = battery.last_remaining
        if (self.commander.mode, self.commander.armed) != before:
            self._broadcast(mav.MAVLINK_MSG_ID_HEARTBEAT)

    def transmit(self, t_s: float) -> None:
        for ls in self._links:
            for msg_id in ls.streams.due(t_s):
                self._send_built(ls, msg_id, None)
            for peer, queue in list(ls.param_queues.items()):
                for _ in range(min(PARAM_BURST_PER_TICK, len(queue))):
                    self._send_param(ls, peer, self.params.by_index(queue.popleft()))
                if not queue:
                    del ls.param_queues[peer]

    @property
    def state(self):
        return self._state

    # --- send ------------------------------------------------------------------------------------------------

    @property
    def _fast_frames(self) -> bool:
        return self.signer is None and self.recorder is None and _mcrf4xx is not None

    def _send(self, ls: _LinkState, msg, peer: Peer | None) -> None:
        try:
            if self._fast_frames:
                data = frame_v2(ls.encoder, msg)
            else:  # signing or a recorder (it reads the frame back from the message): pymavlink packs
                ls.encoder.send(msg)
                data = ls.sink.last
        except Exception as e:  # a value out of a field's range: a bug, but never worth stopping the loop
            self.stats.internal_errors += 1
            log.warning("cannot pack %s: %s", msg.get_type(), e)
            return
        ls.link.send(data, peer)
        self.stats.sent[msg.get_type()] += 1
        if self.recorder is not None:
            self.recorder(self._t_s, "tx", msg)

    def _send_built(self, ls: _LinkState, msg_id: int, peer: Peer | None) -> bool:
        # one message object per (id, state) however many links stream it; each link packs it with its own seq
        key = (msg_id, id(self._state), self._state.t_s, self.commander.mode, self.commander.armed)
        msg = self._built.get(key) if msg_id != mav.MAVLINK_MSG_ID_MISSION_CURRENT else None
        if msg is None:
            msg = self.telemetry.build(msg_id, self._state)
            if len(self._built) > 64:
                self._built.clear()
            self._built[key] = msg
        if msg is None:
            return False
        self._send(ls, msg, peer)
        return True

    def _broadcast(self, msg_id: int) -> None:
        for ls in self._links:
            self._send_built(ls, msg_id, None)

    def _send_param(self, ls: _LinkState, peer: Peer, entry) -> None:
        if entry is None:
            return
        msg = mav.MAVLink_param_value_message(wire_name(entry.name), encode_wire_value(entry.value, entry.ptype),
                                             int(entry.ptype), len(self.params), self.params.index_of(entry.name))
        self._send(ls, msg, peer)

    # --- receive --------------------------------------------------------------------------------------------------

    def _handle_datagram(self, ls: _LinkState, data: bytes, peer: Peer) -> None:
        self.stats.datagrams += 1
        dec = ls.decoder
        try:
            msgs = dec.parse_buffer(data) or []
        except Exception:  # pymavlink raised despite robust parsing: count and drop the datagram
            self.stats.bad_data += 1
            msgs = []
        # a truncated frame must not merge with the next datagram
        dec.buf = bytearray()
        dec.buf_index = 0
        dec.expected_length = mav.HEADER_LEN_V1 + 2
        for m in msgs:
            self._handle_message(ls, m, peer)

    def _handle_message(self, ls: _LinkState, m, peer: Peer) -> None:
        name = m.get_type()
        if name == "BAD_DATA":
            self.stats.bad_data += 1
            return
        if name == "UNKNOWN" or isinstance(m, mav.MAVLink_unknown):
            self.stats.unknown_ids += 1
            return
        if self.signer is not None:
            verdict = self.signer.verify(bytes(m.get_msgbuf()), m.get_msgId(), m.get_srcSystem(), m.get_srcComponent())
            if not verdict.accepted:
                self.stats.signing_rejected += 1
                return
        self.stats.messages += 1
        if self.recorder is not None:
            self.recorder(self._t_s, "rx", m)
        handler = self._handlers.get(name)
        if handler is None:
            return
        ts = getattr(m, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.stats.other_target += 1
            return
        tc = getattr(m, "target_component", None)
        if tc is not None and name.startswith(("COMMAND_", "PARAM_", "MISSION_", "LOG_", "FILE_")) and tc not in (0, self.compid):
            self.stats.other_target += 1
            return
        self.stats.handled[name] += 1
        try:
            handler(ls, peer, m)
        except Exception as e:  # odd values (NaN indices, huge ints) must not take the vehicle down
            self.stats.internal_errors += 1
            log.warning("handling %s from %s failed: %s: %s", name, peer, type(e).__name__, e)

    # --- commands --------------------------------------------------------------------------------------------

    def _on_command_long(self, ls, peer, m) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._run_command(ls, peer, m, m.command, params)

    def _on_command_int(self, ls, peer, m) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
        self._command_frame = int(m.frame)
        try:
            self._run_command(ls, peer, m, m.command, params)
        finally:
            self._command_frame = mav.MAV_FRAME_GLOBAL

    _command_frame = mav.MAV_FRAME_GLOBAL  # COMMAND_LONG: positions are AMSL (PX4)

    def _run_command(self, ls, peer, m, command: int, params: tuple) -> None:
        fn = self._commands.get(command)
        followups: list = []
        if fn is None:
            self.stats.unsupported_commands += 1
            outcome = CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, f"Command {command} unsupported")
        else:
            try:
                outcome = fn(params, ls, followups)
            except Exception as e:  # odd parameter values: answer FAILED rather than stay silent
                self.stats.internal_errors += 1
                log.warning("command %d failed: %s: %s", command, type(e).__name__, e)
                outcome, followups = CommandOutcome(mav.MAV_RESULT_FAILED, str(e)), []
        self.stats.command_results[(command, outcome.result)] += 1
        if outcome.reason and not outcome.accepted:
            log.info("command %d from %d/%d: result %d (%s)", command, m.get_srcSystem(), m.get_srcComponent(),
                     outcome.result, outcome.reason)
            self.notify(Severity.CRITICAL, outcome.reason)
        ack = mav.MAVLink_command_ack_message(command, outcome.result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self._send(ls, ack, peer)
        for item in followups:  # a message id to build now, or a ready message
            if isinstance(item, int):
                self._send_built(ls, item, peer)
            else:
                self._send(ls, item, peer)

    def _cmd_request_message(self, p, ls, followups) -> CommandOutcome:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id not in self.telemetry.builders:
            return CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, f"message {msg_id} not available")
        followups.append(msg_id)
        return ACCEPTED

    def _cmd_request_capabilities(self, p, ls, followups) -> CommandOutcome:
        followups.append(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return ACCEPTED

    def _cmd_set_message_interval(self, p, ls, followups) -> CommandOutcome:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if not (math.isfinite(p[1]) and p[1] <= MAX_INTERVAL_US):
            return CommandOutcome(mav.MAV_RESULT_DENIED, f"message interval {p[1]:g} us above {MAX_INTERVAL_US:g} us")
        changed = ls.streams.set_interval_us(msg_id, p[1])  # per link, as PX4 does
        return ACCEPTED if changed else CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, f"message {msg_id} not streamable")

    def _cmd_get_message_interval(self, p, ls, followups) -> CommandOutcome:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        followups.append(mav.MAVLink_message_interval_message(max(msg_id, 0) & 0xFFFF, ls.streams.interval_us(msg_id)))
        return ACCEPTED

    def _cmd_arm_disarm(self, p, ls, followups) -> CommandOutcome:
        if p[0] == 1.0:
            return self.commander.arm(self._state, self._t_s)
        if p[0] == 0.0:
            return self.commander.disarm(self._state, self._t_s, force=p[1] == FORCE_DISARM_MAGIC)
        return CommandOutcome(mav.MAV_RESULT_DENIED, f"param1 {p[0]} is neither 0 nor 1")

    def _cmd_do_set_mode(self, p, ls, followups) -> CommandOutcome:
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, "only PX4 custom modes")
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        mode = FlightMode.from_main_sub(main, sub)
        if mode is None:
            return CommandOutcome(mav.MAV_RESULT_UNSUPPORTED, f"mode main={main} sub={sub} not flown here")
        return self.commander.set_mode(mode, self._state, self._t_s)

    def _cmd_takeoff(self, p, ls, followups) -> CommandOutcome:
        alt = p[6]
        rel = math.nan
        if math.isfinite(alt):  # PX4: param7 is AMSL altitude (COMMAND_INT: by frame)
            if self._command_frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                rel = alt
            else:
                rel = alt - self.telemetry._geo(self.commander.home_ned_m)[2]
        return self.commander.takeoff(self._state, self._t_s, rel)

    def _cmd_land(self, p, ls, followups) -> CommandOutcome:
        return self.commander.land(self._state, self._t_s)

    # --- parameters --------------------------------------------------------------------------------------------

    def _on_param_request_read(self, ls, peer, m) -> None:
        name = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        entry = self.params.entry(name) if m.param_index < 0 else self.params.by_index(m.param_index)
        if entry is not None:
            self._send_param(ls, peer, entry)

    def _on_param_request_list(self, ls, peer, m) -> None:
        ls.param_queues[peer] = collections.deque(range(len(self.params)))

    def _on_param_set(self, ls, peer, m) -> None:
        name = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        entry = self.params.entry(name)
        if entry is None:
            log.info("PARAM_SET %s: no such parameter", name)
            self.notify(Severity.WARNING, f"Param set refused: no parameter {name}")
            return
        value = decode_wire_value(m.param_value, m.param_type)
        try:
            self.params.set(name, value)
        except ConfigError as e:
            log.info("PARAM_SET %s=%s refused: %s", name, value, e)
            self.notify(Severity.CRITICAL, f"Param set refused: {e}")
        self._send_param(ls, peer, entry)  # the current value: a refused set answers with the old one

    def _on_param_changed(self, name: str, value: float) -> None:
        applied = self.backend.set_param(name, value)  # may raise ConfigError: the set is refused
        log.debug("param %s=%s %s", name, value, "applied to the simulation" if applied else "stored")

    # --- offboard (conversions in px4mix.mavlink.offboard) ----------------------------------------------------

    def _offboard(self, converted) -> None:
        if converted is not None:
            self.commander.offboard_setpoint(converted[0], converted[1], self._t_s)

    def _on_set_position_target(self, ls, peer, m) -> None:
        w, x, y, z = self._state.q_wxyz
        yaw_now = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        self._offboard(offboard.position_target(m, yaw_now))

    def _on_set_attitude_target(self, ls, peer, m) -> None:
        self._offboard(offboard.attitude_target(m))

    def _on_set_actuator_control_target(self, ls, peer, m) -> None:
        self._offboard(offboard.actuator_target(m, self.backend.vehicle.rotor_count))

    # --- misc --------------------------------------------------------------------------------------------------

    def _on_timesync(self, ls, peer, m) -> None:
        if m.tc1 == 0:
            self._send(ls, mav.MAVLink_timesync_message(int(self._t_s * 1e9), m.ts1), peer)
