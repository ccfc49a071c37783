"""ArduPilot DataFlash (.bin) logs -> FlightLog, parsed with pymavlink's DFReader.

Time base: ``TimeUS`` (or ``TimeMS`` in ArduPilot < 3.4 logs) as seconds from the first timed message. Messages
without a time field (PARM, MSG, EV in old logs) take the time of the last timed message before them.

Message -> signal (ArduPilot uses NED world and FRD body, like PX4):
  IMU (instance 0: ``I == 0`` or the un-numbered IMU of old logs)  AccX.. -> specific_force_frd, GyrX.. -> angular_velocity_frd
  ATT             Roll/Pitch/Yaw (deg) -> euler (wrapped to [-pi, pi)) and attitude_q
  XKF1 > NKF1 > EKF1 (core 0)  PN/PE/PD, VN/VE/VD -> position_ned / velocity_ned (EKF origin)
  POS             Lat/Lng/Alt about the first fix -> position_ned, only without any EKF message
  RCOU            C1.. (Ch1.. in old logs) -> motor_output with MOT_PWM_MIN/MAX, else RC3_MIN/MAX, else
                  1000-2000 us (multicopters only: on planes and rovers RCOU drives servos)
  CTUN            ThO (or ThrOut/1000 in old copter logs) -> thrust_setpoint z = -ThO (assumption recorded);
                  Alt, DAlt, BarAlt, CRt ... -> meta.extra["CTUN"]
  RATE            all columns -> meta.extra["RATE"] as logged (desired/actual rates: centidegrees/s in
                  ArduCopter 3.3, deg/s later); ROut/POut/YOut -> torque_setpoint when normalised (|x| <= 1,
                  ArduCopter >= 3.4), else not mapped (3.3 logs them in a +-4500..5000 scale)
  CURR / BAT      Volt, Curr (centi-units when logged as integers: old CURR) -> battery_voltage / battery_current
  ESC             RPM, Volt, Curr per instance -> esc_rpm / esc_voltage / esc_current
  PARM -> meta.params;  MSG -> meta.messages (firmware, hardware, frame);  MODE -> meta.extra["modes"]
  GPS             the first 3-D fix's GPS week and time of week (GWk/GMS; Week/TimeMS with the boot time in T in
                  old logs), less the leap seconds and the time since the log's start -> meta.start_time_utc_s
  ARM (ArmState) or EV 10/11 (ARMED/DISARMED) -> armed; EV 18/28 (LAND_COMPLETE/NOT_LANDED) -> landed, in_air
Damage: pymavlink's indexer resynchronises on the next message header; the gaps between consecutive messages
and a final message cut short are reported with byte offsets, and everything around them is read. What
pymavlink cannot get past (a header of a type no FMT record defines, where its indexer stops; an FMT length
under the 3-byte header, where its parser loops) is taken out of a private copy first. A message type whose
FMT record is corrupt (its length does not match its fields, bad column names, a format char pymavlink does
not know) or lacks the fields its mapping above needs is skipped with a report naming the FMT record's byte
offset (px4mix.logs.dataflash.damage).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import traceback
from collections import defaultdict
from pathlib import Path

import numpy as np

from px4mix.errors import LogFormatError
from px4mix.flightlog import FlightLog, LogMessage, LogMetadata, Signal, SignalName
from px4mix.frames import geodetic_to_local_ned, quat_from_euler, wrap_pi
from px4mix.logs import DATAFLASH_MAGIC, check_input_file
from px4mix.logs.dataflash.damage import (NP_CODES, fields_missing, find_gaps, fmt_offset, format_problem,
                                           open_reader, text)
from px4mix.logs.common import attach_segments, motor_channels, normalise_pwm, report_damage

WANTED = ["PARM", "MSG", "MODE", "EV", "ARM", "RCOU", "IMU", "ATT", "RATE", "CTUN", "CURR", "BAT", "POS", "EKF1",
          "NKF1", "XKF1", "ESC", "GPS"]
GPS_EPOCH_POSIX_S = 315964800.0  # 1980-01-06T00:00:00Z, the start of GPS week 0
# GPS time runs ahead of UTC by the leap seconds since 1980: (UTC POSIX time from which it holds, GPS - UTC in s)
GPS_LEAP_SECONDS = ((1136073600, 14), (1230768000, 15), (1341100800, 16), (1435708800, 17), (1483228800, 18))
EV_ARMED, EV_DISARMED, EV_LAND_COMPLETE, EV_NOT_LANDED = 10, 11, 18, 28  # ArduPilot LogEvent ids
FRAME_CLASS_ROTORS = {1: 4, 2: 6, 3: 8, 4: 8, 5: 6, 7: 3, 12: 12, 14: 10}  # ArduCopter FRAME_CLASS -> motors
FRAME_TEXT_ROTORS = {"QUAD": 4, "HEXA": 6, "OCTA": 8, "OCTA_QUAD": 8, "Y6": 6, "TRI": 3, "DODECAHEXA": 12, "DECA": 10}
_INT_FORMATS = set("bBhHiIqQ")  # DataFlash format chars stored as raw integers (no multiplier applied)


@contextlib.contextmanager
def _quiet_fd2():
    """pymavlink's C indexer prints one line per bad byte to fd 2; damage is reported here instead."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, AttributeError, ValueError):  # no usable fd 2 (daemon, closed stderr): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_dataflash(path: str | Path, *, imu_instance: int = 0, ekf_core: int = 0) -> FlightLog:
    """Read an ArduPilot DataFlash .bin log; ``imu_instance`` and ``ekf_core`` choose among redundant sensors."""
    path = check_input_file(path)
    with path.open("rb") as f:
        if f.read(2) != DATAFLASH_MAGIC:
            raise LogFormatError(f"{path}: not an ArduPilot DataFlash log (no 0xA3 0x95 message header at byte 0)")
    from pymavlink import DFReader

    meta = LogMetadata(path=str(path), source_format="dataflash", autopilot="ardupilot")
    with _quiet_fd2(), contextlib.redirect_stdout(None), contextlib.redirect_stderr(None):
        reader, fmt_damage = open_reader(path, DFReader)
        try:
            damage = fmt_damage + find_gaps(reader, meta)
            tables, texts, events = _collect(reader, damage)
        finally:
            reader.close()
    del reader  # its message index is as large as the decoded data
    for text in damage:  # reported here, not inside the fd-2 redirect, so log handlers on stderr show them
        report_damage(meta, text)
    if not any(tables.values()):
        why = f" ({damage[0]}{' ...' if len(damage) > 1 else ''})" if damage else ""
        raise LogFormatError(f"{path}: no timed DataFlash messages found{why}")
    meta.params.update({n: v for _, n, v in texts["PARM"]})
    meta.start_time_utc_s = gps_start_utc_s(tables.get("GPS"))
    if meta.start_time_utc_s is not None:
        meta.extra["start_time_source"] = "gps"
    for t, text in texts["MSG"]:
        meta.messages.append(LogMessage(t, "info", text))
    _vehicle_meta(meta)
    flog = FlightLog({}, meta)
    for sig in _signals(tables, meta, imu_instance, ekf_core):
        flog.add(sig)
    for sig in _states(tables, events, meta):
        flog.add(sig)
    return attach_segments(flog)


def _decode(data: np.ndarray, fmt, offsets: np.ndarray) -> dict[str, np.ndarray]:
    """All complete messages of one type at ``offsets`` as columns, decoded at once with a numpy record view.

    ``fmt`` must have passed ``format_problem``: the record view relies on its length matching its fields."""
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    offsets = offsets[offsets + fmt.len <= data.size]
    dtype = np.dtype([(c, "<" + NP_CODES[FORMAT_TO_STRUCT[ch][0]]) for c, ch in zip(fmt.columns, fmt.format)])
    body = np.empty((offsets.size, fmt.len - 3), dtype=np.uint8)
    cols = np.arange(3, fmt.len)
    for i in range(0, offsets.size, 4096):  # chunks keep the (rows x bytes) index matrix small
        body[i : i + 4096] = data[offsets[i : i + 4096, None] + cols]
    rec = body.view(dtype).reshape(-1)
    out = {}
    for c, ch in zip(fmt.columns, fmt.format):
        mult = FORMAT_TO_STRUCT[ch][1]
        col = rec[c]
        out[c] = col * mult if mult is not None else (col if col.dtype.kind == "S" else col.astype(np.float64))
    return out


def _collect(reader, damage: list[str]):
    """Per wanted message type, columns as float arrays (plus 't_s', '_int'); text messages and events as lists.

    Decodes straight from pymavlink's message index (offsets per type) with numpy, which is ~5x faster than
    pymavlink's per-message objects. Untimed messages take the time of the last timed message before them.
    A type whose FMT record is broken or lacks the fields its mapping needs is skipped and added to ``damage``."""
    data = np.frombuffer(reader.data_map, dtype=np.uint8)
    try:
        cols: dict[str, tuple[np.ndarray, dict]] = {}
        used_fmts: dict = {}
        for name in WANTED:
            tid = reader.name_to_id.get(name)
            if tid is None or tid >= len(reader.offsets) or not len(reader.offsets[tid]) or tid not in reader.formats:
                continue
            fmt = reader.formats[tid]
            problem = format_problem(fmt)
            if problem is None and (missing := fields_missing(name, fmt)):
                problem = f"no {', '.join(missing)} field"
            if problem is not None:
                at = fmt_offset(reader, tid)
                where = f"at byte offset {at}" if at is not None else "(byte offset unknown)"
                damage.append(f"corrupt FMT record for {name} {where}: {problem}; "
                              f"{len(reader.offsets[tid])} {name} messages not read")
                continue
            offs = np.asarray(reader.offsets[tid], dtype=np.int64)
            decoded = _decode(data, fmt, offs)
            n = len(next(iter(decoded.values())))
            if n:
                cols[name] = (offs[:n], decoded)
                used_fmts[name] = fmt  # the FMT these were decoded with (a damaged FMT can rename another type)
    except BaseException as e:
        traceback.clear_frames(e.__traceback__)  # the finished frames below hold views of the mmap
        raise
    finally:
        del data  # release the buffer so the reader's mmap can close
    timed = {}
    for name, (offs, c) in cols.items():
        if "TimeUS" in c:
            timed[name] = (offs, c["TimeUS"].astype(np.float64))
        elif name == "GPS" and "T" in c:  # old logs: TimeMS is the GPS time of week, T the boot time in ms
            continue
        elif "TimeMS" in c:
            timed[name] = (offs, c["TimeMS"] * 1000.0)
    if timed:
        all_offs = np.concatenate([o for o, _ in timed.values()])
        all_us = np.concatenate([u for _, u in timed.values()])
        order = np.argsort(all_offs, kind="stable")
        all_offs, all_us = all_offs[order], all_us[order]
        t0 = all_us[0]
    fmts = used_fmts
    tables: dict[str, dict] = {}
    texts: dict[str, list] = defaultdict(list)
    events: list[tuple[float, int]] = []
    for name, (offs, c) in cols.items():
        if name in timed:
            t_s = (timed[name][1] - t0) * 1e-6
        elif name == "GPS" and "T" in c and timed:
            t_s = (c["T"] * 1000.0 - t0) * 1e-6
        elif timed:
            i = np.searchsorted(all_offs, offs) - 1
            t_s = np.where(i >= 0, (all_us[np.clip(i, 0, None)] - t0) * 1e-6, 0.0)
        else:
            t_s = np.zeros(offs.size)
        if name == "PARM":
            texts["PARM"] = [(t, text(n), float(v)) for t, n, v in zip(t_s, c["Name"], c["Value"])]
        elif name == "MSG":
            texts["MSG"] = [(t, text(m)) for t, m in zip(t_s, c["Message"])]
        elif name == "EV":
            events = [(t, int(e)) for t, e in zip(t_s, c["Id"])]
        elif name in timed or name == "GPS":
            tab = {k: v for k, v in c.items() if v.dtype.kind != "S" and k not in ("TimeUS", "TimeMS")}
            tab["t_s"] = t_s
            if name == "GPS" and "GMS" not in c and "TimeMS" in c:
                tab["GMS"], tab["GWk"] = c["TimeMS"], c.get("Week", np.zeros_like(t_s))
            tab["_int"] = {k for k, ch in zip(fmts[name].columns, fmts[name].format) if ch in _INT_FORMATS}
            tables[name] = tab
    return tables, texts, events


def gps_start_utc_s(gps: dict | None) -> float | None:
    """POSIX UTC time of the log's t = 0 from its first GPS message with a 3-D fix, None without one."""
    if not gps or not all(k in gps for k in ("GWk", "GMS", "Status", "t_s")):
        return None
    fix = np.flatnonzero((gps["Status"] >= 3) & (gps["GWk"] > 0))
    if fix.size == 0:
        return None
    i = fix[0]
    gps_s = GPS_EPOCH_POSIX_S + float(gps["GWk"][i]) * 604800.0 + float(gps["GMS"][i]) * 1e-3
    leap = next((sec for since, sec in reversed(GPS_LEAP_SECONDS) if gps_s - sec >= since), 13)
    return gps_s - leap - float(gps["t_s"][i])


def _vehicle_meta(meta: LogMetadata) -> None:
    text = " ".join(m.text for m in meta.messages)
    if re.search(r"Copter|ArduCopter|Heli", text):
        meta.vehicle_type = "multicopter"
    elif re.search(r"Plane", text):
        meta.vehicle_type = "vtol" if meta.params.get("Q_ENABLE", 0) > 0 else "fixed_wing"
    elif re.search(r"Rover|Boat", text):
        meta.vehicle_type = "ground"
    if (v := re.search(r"V(\d+\.\d+(?:\.\d+)?(?:-dev)?)", text)) is not None:
        meta.autopilot_version = v.group(1)
    for m in meta.messages:
        if re.match(r"(PX4v\d|Pixhawk|fmuv|CubeOrange|CubeBlack|ChibiOS)", m.text):
            meta.hardware = m.text
            break
    frame = re.search(r"Frame: (\w+)", text)
    if meta.vehicle_type == "multicopter":
        fc = int(meta.params.get("FRAME_CLASS", 0))
        if fc in FRAME_CLASS_ROTORS:
            meta.rotor_count = FRAME_CLASS_ROTORS[fc]
        elif frame and frame.group(1) in FRAME_TEXT_ROTORS:
            meta.rotor_count = FRAME_TEXT_ROTORS[frame.group(1)]


def _arr(tab: dict, cols: list[str]) -> np.ndarray:
    return np.column_stack([np.asarray(tab[c], dtype=np.float64) for c in cols])


def _instance(tab: dict, field: str, want: int) -> np.ndarray:
    n = len(tab["t_s"])
    if field not in tab:
        return np.ones(n, dtype=bool)
    inst = np.asarray(tab[field])
    return inst == (want if (inst == want).any() else inst.min())


def _sig(name, tab, sel, values, source):
    if sel.all():
        return Signal.make(name, tab["t_s"], values, source)
    return Signal.make(name, np.asarray(tab["t_s"])[sel], values[sel], source)


def _signals(tables: dict, meta: LogMetadata, imu_instance: int, ekf_core: int):
    if "IMU" in tables:
        tab = tables["IMU"]
        sel = _instance(tab, "I", imu_instance)
        which = f"IMU I={imu_instance}" if "I" in tab else "IMU (first IMU; IMU2/IMU3 are the others)"
        yield _sig(SignalName.SPECIFIC_FORCE, tab, sel, _arr(tab, ["AccX", "AccY", "AccZ"]), f"{which} AccX..")
        yield _sig(SignalName.ANGULAR_VELOCITY, tab, sel, _arr(tab, ["GyrX", "GyrY", "GyrZ"]), f"{which} GyrX..")
    if "ATT" in tables:
        tab = tables["ATT"]
        rpy = wrap_pi(np.radians(_arr(tab, ["Roll", "Pitch", "Yaw"])))  # Yaw is logged 0..360, Roll can pass 180
        sel = np.ones(len(rpy), dtype=bool)
        yield _sig(SignalName.EULER, tab, sel, rpy, "ATT Roll/Pitch/Yaw (deg)")
        yield _sig(SignalName.ATTITUDE_Q, tab, sel, quat_from_euler(rpy), "ATT Roll/Pitch/Yaw -> q")
    ekf = next((n for n in ("XKF1", "NKF1", "EKF1") if n in tables), None)
    if ekf:
        tab = tables[ekf]
        sel = _instance(tab, "C", ekf_core)
        yield _sig(SignalName.POSITION_NED, tab, sel, _arr(tab, ["PN", "PE", "PD"]), f"{ekf} PN/PE/PD")
        yield _sig(SignalName.VELOCITY_NED, tab, sel, _arr(tab, ["VN", "VE", "VD"]), f"{ekf} VN/VE/VD")
    elif "POS" in tables:
        tab = tables["POS"]
        lla = _arr(tab, ["Lat", "Lng", "Alt"])
        sel = (lla[:, 0] != 0) | (lla[:, 1] != 0)
        if sel.any():
            o = lla[sel][0]
            meta.extra["geodetic_origin"] = {"lat_deg": o[0], "lon_deg": o[1], "alt_m": o[2]}
            meta.assumptions.append("no EKF position: position_ned is POS Lat/Lng/Alt projected about the first fix")
            yield _sig(SignalName.POSITION_NED, tab, sel, geodetic_to_local_ned(*lla.T, *o), "POS Lat/Lng/Alt")
    yield from _outputs(tables, meta)
    yield from _power(tables)


def _outputs(tables: dict, meta: LogMetadata):
    if "RCOU" in tables:
        tab = tables["RCOU"]
        chans = [c for c in tab if re.fullmatch(r"(C|Ch)\d+", c)]
        chans.sort(key=lambda c: int(re.sub(r"\D", "", c)))
        pwm = _arr(tab, chans)
        if meta.vehicle_type != "multicopter":
            meta.warnings.append(f"{meta.vehicle_type} log: RCOU drives servos and throttle, not multicopter motors; "
                                 "no motor_output (raw PWM in meta.extra['RCOU'])")
            meta.extra["RCOU"] = {"t_s": np.asarray(tab["t_s"]), "pwm_us": pwm, "channels": chans}
        else:
            ch, how = motor_channels(meta.params, len(chans), meta.rotor_count or len(chans))
            u, assumption = normalise_pwm(pwm, ch, meta.params)  # MOT_PWM_MIN/MAX = 0 falls back to RC3_MIN/MAX
            meta.assumptions.append(f"motor_output from RCOU {[chans[c] for c in ch]}: {how}; {assumption}")
            yield Signal.make(SignalName.MOTOR_OUTPUT, tab["t_s"], u, "RCOU")
    if "CTUN" in tables:
        tab = tables["CTUN"]
        meta.extra["CTUN"] = {c: np.asarray(v, dtype=float) for c, v in tab.items() if c != "_int"}
        col = "ThO" if "ThO" in tab else "ThrOut" if "ThrOut" in tab else None
        if col and meta.vehicle_type == "multicopter":
            thr = np.asarray(tab[col], dtype=float)
            scale = 1e-3 if col in tab["_int"] else 1.0  # ArduCopter < 3.4 logs throttle as 0..1000
            z = np.zeros((thr.size, 3))
            z[:, 2] = -thr * scale
            meta.assumptions.append(f"thrust_setpoint.z = -CTUN.{col}{' / 1000' if scale != 1 else ''}: ArduCopter's "
                                    "throttle output (before MOT_THST_EXPO linearisation) as a normalised collective")
            yield Signal.make(SignalName.THRUST_SETPOINT, tab["t_s"], z, f"CTUN {col}")
    if "RATE" in tables:
        tab = tables["RATE"]
        meta.extra["RATE"] = {c: np.asarray(v, dtype=float) for c, v in tab.items() if c != "_int"}
        outs = ["ROut", "POut", "YOut"]
        if meta.vehicle_type == "multicopter" and all(c in tab for c in outs):
            v = _arr(tab, outs)
            if np.nanmax(np.abs(v)) <= 1.0 + 1e-6:
                meta.assumptions.append("torque_setpoint = RATE ROut/POut/YOut: the rate controller's normalised "
                                        "roll/pitch/yaw outputs (the mixer inputs)")
                yield Signal.make(SignalName.TORQUE_SETPOINT, tab["t_s"], v, "RATE ROut/POut/YOut")
            else:
                meta.assumptions.append(f"RATE ROut/POut/YOut reach {np.nanmax(np.abs(v)):g} (old centi-scale "
                                        "units): not mapped to torque_setpoint, kept in meta.extra['RATE']")


def _power(tables: dict):
    name = "BAT" if "BAT" in tables else "CURR" if "CURR" in tables else None
    if name:
        tab = tables[name]
        sel = _instance(tab, "Inst" if "Inst" in tab else "Instance", 0)
        for col, sig in (("Volt", SignalName.BATTERY_VOLTAGE), ("Curr", SignalName.BATTERY_CURRENT)):
            if col in tab:
                scale = 0.01 if col in tab["_int"] else 1.0  # old CURR: centivolts / centiamps as int16
                yield _sig(sig, tab, sel, np.asarray(tab[col], dtype=float) * scale,
                           f"{name}.{col}{' / 100' if scale != 1 else ''}")
    if "ESC" in tables:
        tab = tables["ESC"]
        inst = np.asarray(tab["Instance"], dtype=int)
        t = np.asarray(tab["t_s"])
        ids = np.unique(inst)
        grid = np.unique(t)
        for col, sig in (("RPM", SignalName.ESC_RPM), ("Volt", SignalName.ESC_VOLTAGE), ("Curr", SignalName.ESC_CURRENT)):
            if col not in tab:
                continue
            v = np.asarray(tab[col], dtype=float)
            out = np.full((grid.size, ids.size), np.nan)
            for j, k in enumerate(ids):
                s = inst == k
                out[:, j] = np.interp(grid, t[s], v[s], left=np.nan, right=np.nan)
            yield Signal.make(sig, grid, out, f"ESC.{col} instances {ids.tolist()} (on a common time base)")


def _states(tables: dict, events: list, meta: LogMetadata):
    if "ARM" in tables:
        tab = tables["ARM"]
        yield Signal.make(SignalName.ARMED, tab["t_s"], np.asarray(tab["ArmState"], dtype=float) > 0, "ARM ArmState")
    else:
        arm = [(t, 1.0 if e == EV_ARMED else 0.0) for t, e in events if e in (EV_ARMED, EV_DISARMED)]
        if arm:
            t, v = zip(*([(0.0, 1.0 - arm[0][1])] + arm))
            meta.assumptions.append("armed from EV 10/11 events; before the first event the opposite state is assumed")
            yield Signal.make(SignalName.ARMED, t, v, "EV ARMED/DISARMED")
    land = [(t, 1.0 if e == EV_LAND_COMPLETE else 0.0) for t, e in events if e in (EV_LAND_COMPLETE, EV_NOT_LANDED)]
    if land:
        t, v = zip(*([(0.0, 1.0 - land[0][1])] + land))
        yield Signal.make(SignalName.LANDED, t, v, "EV LAND_COMPLETE/NOT_LANDED")
        yield Signal.make(SignalName.IN_AIR, t, 1.0 - np.asarray(v), "EV LAND_COMPLETE/NOT_LANDED")
    if "MODE" in tables:
        meta.extra["modes"] = list(zip(tables["MODE"]["t_s"], map(int, tables["MODE"]["ModeNum"])))
