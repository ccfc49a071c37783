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

Message -> signal: see px4mix.logs.tlog.signals (frames as MAVLink defines them: NED/FRD, like PX4).
"""

from __future__ import annotations

import mmap
import struct
from array import array
from collections import defaultdict
from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError, LogFormatError
from px4mix.flightlog import Dropout, FlightLog, LogMessage, LogMetadata, Signal
from px4mix.logs import check_input_file
from px4mix.logs.common import attach_segments, report_damage
from px4mix.logs.tlog.framing import FramingReport, dialect_module, iter_records
from px4mix.logs.tlog.signals import USED_TYPES, signals_from_messages, store_message

MAV_AUTOPILOT_INVALID = 8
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
PARAM_INT_TYPES = {1, 2, 3, 4, 5, 6}  # MAV_PARAM_TYPE_UINT8 .. INT32
_STATUSTEXT_LEVELS = ["emergency", "alert", "critical", "error", "warning", "notice", "info", "debug"]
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
            store_message(by_sender[key], t_s, msg)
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
    for signal in signals_from_messages(msgs, meta, src):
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
