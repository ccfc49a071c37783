"""PX4 meaning of ULog topics: which uORB topics and fields become which canonical signals.

Generic ULog parsing lives in px4mix.logs.ulog.reader; this module only knows PX4 (topic names, field names, enums,
parameters). It receives topics already on the log's time base (seconds) and returns canonical Signals.

Time stamps: measurements (attitude, rates, accelerations) use ``timestamp_sample`` when the topic has it (the
time the underlying sensor sample was taken); commands and states (setpoints, actuator topics, status) use
``timestamp`` (the time they were published, i.e. took effect).

Mapping (PX4 >= 1.14 first, then the legacy topic it replaces):
  vehicle_local_position x,y,z / vx,vy,vz / ax,ay,az / dist_bottom -> position_ned, velocity_ned,
      acceleration_ned, distance_to_ground (NaN where the *_valid flags say invalid)
  vehicle_attitude q -> attitude_q (+ euler derived)
  vehicle_angular_velocity xyz -> angular_velocity_frd; legacy: vehicle_attitude roll/pitch/yawspeed or
      sensor_combined gyro_rad, whichever is logged faster
  vehicle_angular_velocity xyz_derivative, legacy vehicle_angular_acceleration xyz -> angular_acceleration_frd
  vehicle_acceleration xyz or sensor_combined accelerometer_m_s2 (faster one) -> specific_force_frd
  actuator_motors control[0..n-1] (NaN = stopped -> 0) -> motor_demand      (see px4mix.logs.px4.outputs)
  actuator_outputs (instance and channels that carry the motors) -> motor_output
  vehicle_thrust_setpoint / vehicle_torque_setpoint xyz -> thrust_setpoint / torque_setpoint; legacy
      actuator_controls_0 control[0..3] = roll, pitch, yaw, thrust -> torque xyz, thrust (0, 0, -thrust)
  battery_status voltage_v (else voltage_filtered_v), current_a (-1 = not measured), scale
  esc_status esc[i].esc_rpm / esc_voltage / esc_current, i < min(esc_count, rotor count)
  vehicle_status arming_state == 2 (ARMING_STATE_ARMED, same value in every PX4 version) -> armed;
      legacy fallback actuator_armed.armed
  vehicle_land_detected landed -> landed, and in_air = not landed
  VTOL: vehicle_status.vehicle_type == 2 (older: is_rotary_wing == 0) -> meta.extra["fixed_wing_intervals_s"]

Vehicle type and rotor count: MAV_TYPE (else vehicle_status.system_type, else the SYS_AUTOSTART airframe block),
vehicle_status.is_vtol makes it a VTOL, CA_ROTOR_COUNT (PX4 >= 1.13) overrides the rotor count; without any of
them the rotor count is the number of actuator_outputs channels that follow the thrust.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from px4mix.flightlog import Signal, SignalName
from px4mix.frames import euler_from_quat, quat_normalize
from px4mix.logs.segmentation import state_intervals

TOPICS = (
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "vehicle_angular_acceleration",
    "vehicle_acceleration",
    "sensor_combined",
    "actuator_motors",
    "actuator_outputs",
    "vehicle_thrust_setpoint",
    "vehicle_torque_setpoint",
    "actuator_controls_0",
    "battery_status",
    "esc_status",
    "vehicle_status",
    "actuator_armed",
    "vehicle_land_detected",
)

ARMING_STATE_ARMED = 2  # vehicle_status.arming_state (PX4 msg/VehicleStatus.msg, unchanged since 2015)
VEHICLE_TYPE_FIXED_WING = 2  # vehicle_status.vehicle_type (PX4 >= 1.11; 1 = rotary wing)
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF  # sensor_combined *_timestamp_relative "no sample" marker
BATTERY_CURRENT_UNKNOWN_A = -1.0  # PX4 battery_status.current_a when no current sensor is configured

# MAV_TYPE (MAVLink common.xml) -> (vehicle kind, rotor count or None)
MAV_TYPES: dict[int, tuple[str, int | None]] = {
    1: ("fixed_wing", None), 2: ("multicopter", 4), 3: ("multicopter", 2), 13: ("multicopter", 6),
    14: ("multicopter", 8), 15: ("multicopter", 3), 29: ("multicopter", 12),
    10: ("ground", None), 11: ("ground", None),
    19: ("vtol", 2), 20: ("vtol", 4), 21: ("vtol", None), 22: ("vtol", 4), 23: ("vtol", None),
    24: ("vtol", None), 25: ("vtol", None),
}
# SYS_AUTOSTART blocks (PX4 ROMFS/px4fmu_common/init.d/airframes numbering) -> (kind, rotor count)
AUTOSTART_BLOCKS: dict[int, tuple[str, int | None]] = {
    2: ("fixed_wing", None), 3: ("fixed_wing", None), 4: ("multicopter", 4), 5: ("multicopter", 4),
    6: ("multicopter", 6), 7: ("multicopter", 6), 8: ("multicopter", 8), 9: ("multicopter", 8),
    10: ("multicopter", 4), 11: ("multicopter", 6), 12: ("multicopter", 8), 13: ("vtol", 4),
    14: ("multicopter", 3), 50: ("ground", None), 51: ("ground", None), 52: ("ground", None),
}

MAX_ROTOR_COUNT = 12  # PX4 CA_ROTOR_COUNT range (control allocation supports up to 12 rotors)


@dataclass(frozen=True)
class Topic:
    """One instance of one topic on the log's time base; zero-timestamp rows already removed."""

    name: str
    instance: int
    t_s: np.ndarray  # from the `timestamp` field
    t_sample_s: np.ndarray | None  # from `timestamp_sample` when the topic has it
    fields: dict[str, np.ndarray]

    @property
    def label(self) -> str:
        return f"{self.name}[{self.instance}]"

    def has(self, *names: str) -> bool:
        return all(n in self.fields for n in names)

    def col(self, name: str) -> np.ndarray:
        return np.asarray(self.fields[name], dtype=np.float64)

    def cols(self, *names: str) -> np.ndarray:
        return np.column_stack([self.col(n) for n in names])

    @property
    def measured_t_s(self) -> np.ndarray:
        return self.t_sample_s if self.t_sample_s is not None else self.t_s

    def __len__(self) -> int:
        return self.t_s.shape[0]


Topics = dict[str, list[Topic]]


@dataclass
class Mapped:
    signals: list[Signal] = field(default_factory=list)
    assumptions: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    vehicle_type: str = "unknown"
    rotor_count: int | None = None
    extra: dict = field(default_factory=dict)


def get(topics: Topics, name: str, instance: int = 0) -> Topic | None:
    """Instance ``instance`` of topic ``name``; for instance 0 of a topic logged only under other instances (a
    damaged subscription, or a logger that numbered it so), the lowest of those (the reader warns about it)."""
    logged = [t for t in topics.get(name, []) if len(t)]
    exact = next((t for t in logged if t.instance == instance), None)
    if exact is not None or instance != 0:
        return exact
    return min(logged, key=lambda t: t.instance, default=None)


def instance_zero_missing(topics: Topics) -> list[str]:
    """One line per topic logged only under instances other than 0 (what ``get`` then reads instead)."""
    lines = []
    for name, logged in sorted(topics.items()):
        inst = sorted(t.instance for t in logged if len(t))
        if inst and inst[0] != 0:
            lines.append(f"{name}: no instance 0 logged, only instance(s) {', '.join(map(str, inst))}: "
                         f"instance {inst[0]} read in its place")
    return lines


def vehicle_kind(topics: Topics, params: dict[str, float]) -> tuple[str, int | None, str]:
    """(vehicle_type, rotor_count, how it was decided) from CA_ROTOR_COUNT, MAV_TYPE, vehicle_status, SYS_AUTOSTART."""
    kind, rotors, why = "unknown", None, []
    mav_type = int(params.get("MAV_TYPE", -1))
    status = get(topics, "vehicle_status")
    if mav_type in MAV_TYPES:
        kind, rotors = MAV_TYPES[mav_type]
        why.append(f"MAV_TYPE={mav_type}")
    elif status is not None and "system_type" in status.fields and int(status.fields["system_type"][0]) in MAV_TYPES:
        st = int(status.fields["system_type"][0])
        kind, rotors = MAV_TYPES[st]
        why.append(f"vehicle_status.system_type={st}")
    else:
        autostart = int(params.get("SYS_AUTOSTART", 0))
        if autostart >= 2000 and autostart // 1000 in AUTOSTART_BLOCKS:
            kind, rotors = AUTOSTART_BLOCKS[autostart // 1000]
            why.append(f"SYS_AUTOSTART={autostart}")
    if status is not None and "is_vtol" in status.fields and np.any(status.fields["is_vtol"]):
        if kind != "vtol":
            why.append("vehicle_status.is_vtol")
        kind = "vtol"
    ca = int(params.get("CA_ROTOR_COUNT", 0) or 0)
    if 0 < ca <= MAX_ROTOR_COUNT:
        rotors = ca
        why.append(f"CA_ROTOR_COUNT={ca}")
    elif ca:  # a damaged parameter: a loop over 2^31 rotors would never end
        why.append(f"CA_ROTOR_COUNT={ca} ignored (PX4 allows 0..{MAX_ROTOR_COUNT})")
    return kind, rotors, ", ".join(why) or "no MAV_TYPE, SYS_AUTOSTART or vehicle_status"


def _pick_fastest(cands: list[tuple[str, np.ndarray, np.ndarray]]) -> tuple[str, np.ndarray, np.ndarray] | None:
    def rate(c):
        dt = np.diff(c[1])
        dt = dt[dt > 0]
        return 1.0 / np.median(dt) if dt.size else 0.0

    cands = [c for c in cands if c[1].size >= 2]
    return max(cands, key=rate) if cands else None


def _invalid_to_nan(topic, ned: np.ndarray, xy_flag: str, z_flag: str) -> np.ndarray:
    """NaN where vehicle_local_position's validity flags say the horizontal or vertical estimate is invalid."""
    if xy_flag in topic.fields:
        ned[topic.fields[xy_flag] == 0, :2] = np.nan
    if z_flag in topic.fields:
        ned[topic.fields[z_flag] == 0, 2] = np.nan
    return ned


def _local_position(lp: Topic, out: Mapped) -> None:
    t = lp.measured_t_s
    src = lp.label
    if lp.has("x", "y", "z"):
        pos = _invalid_to_nan(lp, lp.cols("x", "y", "z"), "xy_valid", "z_valid")
        out.signals.append(Signal.make(SignalName.POSITION_NED, t, pos, src))
    if lp.has("vx", "vy", "vz"):
        vel = _invalid_to_nan(lp, lp.cols("vx", "vy", "vz"), "v_xy_valid", "v_z_valid")
        out.signals.append(Signal.make(SignalName.VELOCITY_NED, t, vel, src))
    if lp.has("ax", "ay", "az"):
        out.signals.append(Signal.make(SignalName.ACCELERATION_NED, t, lp.cols("ax", "ay", "az"), src))
    if lp.has("dist_bottom"):
        d = lp.col("dist_bottom")
        ok = np.isfinite(d)
        if "dist_bottom_valid" in lp.fields:
            ok &= lp.fields["dist_bottom_valid"] != 0
        if ok.any():
            out.signals.append(Signal.make(SignalName.DISTANCE_TO_GROUND, t[ok], d[ok], f"{src} dist_bottom"))


def _attitude_and_rates(topics: Topics, out: Mapped) -> None:
    att = get(topics, "vehicle_attitude")
    if att is not None and att.has("q[0]", "q[1]", "q[2]", "q[3]"):
        q = att.cols("q[0]", "q[1]", "q[2]", "q[3]")
        good = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        q = quat_normalize(q[good])
        t = att.measured_t_s[good]
        out.signals.append(Signal.make(SignalName.ATTITUDE_Q, t, q, f"{att.label} q"))
        out.signals.append(Signal.make(SignalName.EULER, t, euler_from_quat(q), f"{att.label} q (derived)"))

    avel = get(topics, "vehicle_angular_velocity")
    if avel is not None and avel.has("xyz[0]", "xyz[1]", "xyz[2]"):
        out.signals.append(Signal.make(SignalName.ANGULAR_VELOCITY, avel.measured_t_s,
                                       avel.cols("xyz[0]", "xyz[1]", "xyz[2]"), f"{avel.label} xyz"))
    else:
        cands = []
        if att is not None and att.has("rollspeed", "pitchspeed", "yawspeed"):
            cands.append((f"{att.label} rollspeed/pitchspeed/yawspeed", att.measured_t_s,
                          att.cols("rollspeed", "pitchspeed", "yawspeed")))
        sc = get(topics, "sensor_combined")
        if sc is not None and sc.has("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"):
            cands.append((f"{sc.label} gyro_rad", sc.t_s, sc.cols("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")))
        best = _pick_fastest(cands)
        if best is not None:
            out.signals.append(Signal.make(SignalName.ANGULAR_VELOCITY, best[1], best[2], best[0]))
            out.assumptions.append(f"angular_velocity_frd from {best[0]} (no vehicle_angular_velocity; fastest source)")

    if avel is not None and avel.has("xyz_derivative[0]", "xyz_derivative[1]", "xyz_derivative[2]"):
        out.signals.append(Signal.make(SignalName.ANGULAR_ACCELERATION, avel.measured_t_s,
                                       avel.cols("xyz_derivative[0]", "xyz_derivative[1]", "xyz_derivative[2]"),
                                       f"{avel.label} xyz_derivative"))
    else:
        aacc = get(topics, "vehicle_angular_acceleration")
        if aacc is not None and aacc.has("xyz[0]", "xyz[1]", "xyz[2]"):
            out.signals.append(Signal.make(SignalName.ANGULAR_ACCELERATION, aacc.measured_t_s,
                                           aacc.cols("xyz[0]", "xyz[1]", "xyz[2]"), f"{aacc.label} xyz"))

    cands = []
    vacc = get(topics, "vehicle_acceleration")
    if vacc is not None and vacc.has("xyz[0]", "xyz[1]", "xyz[2]"):
        cands.append((f"{vacc.label} xyz", vacc.measured_t_s, vacc.cols("xyz[0]", "xyz[1]", "xyz[2]")))
    sc = get(topics, "sensor_combined")
    if sc is not None and sc.has("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]"):
        t = sc.t_s.copy()
        a = sc.cols("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]")
        if "accelerometer_timestamp_relative" in sc.fields:
            rel = sc.fields["accelerometer_timestamp_relative"].astype(np.int64)
            ok = rel != RELATIVE_TIMESTAMP_INVALID
            t, a = t[ok] + rel[ok] * 1e-6, a[ok]
        cands.append((f"{sc.label} accelerometer_m_s2", t, a))
    best = _pick_fastest(cands)
    if best is not None:
        out.signals.append(Signal.make(SignalName.SPECIFIC_FORCE, best[1], best[2], best[0]))


def _setpoints(topics: Topics, out: Mapped) -> None:
    thr, tor = get(topics, "vehicle_thrust_setpoint"), get(topics, "vehicle_torque_setpoint")
    if thr is not None and thr.has("xyz[0]", "xyz[1]", "xyz[2]"):
        out.signals.append(Signal.make(SignalName.THRUST_SETPOINT, thr.t_s, thr.cols("xyz[0]", "xyz[1]", "xyz[2]"),
                                       f"{thr.label} xyz"))
    if tor is not None and tor.has("xyz[0]", "xyz[1]", "xyz[2]"):
        out.signals.append(Signal.make(SignalName.TORQUE_SETPOINT, tor.t_s, tor.cols("xyz[0]", "xyz[1]", "xyz[2]"),
                                       f"{tor.label} xyz"))
    ac = get(topics, "actuator_controls_0")
    if ac is not None and ac.has("control[0]", "control[1]", "control[2]", "control[3]"):
        if tor is None:
            out.signals.append(Signal.make(SignalName.TORQUE_SETPOINT, ac.t_s,
                                           ac.cols("control[0]", "control[1]", "control[2]"),
                                           f"{ac.label} control[0..2] (legacy roll, pitch, yaw)"))
        if thr is None:
            z = -ac.col("control[3]")
            out.signals.append(Signal.make(SignalName.THRUST_SETPOINT, ac.t_s,
                                           np.column_stack([np.zeros_like(z), np.zeros_like(z), z]),
                                           f"{ac.label} control[3] (legacy thrust, z = -thrust)"))


def _battery(topics: Topics, params: dict[str, float], out: Mapped) -> None:
    cands = [t for t in topics.get("battery_status", []) if len(t) and (t.has("voltage_v") or t.has("voltage_filtered_v"))]
    if not cands:
        return
    cells = params.get("BAT1_N_CELLS", params.get("BAT_N_CELLS"))

    def rank(t: Topic):
        connected = bool(np.any(t.fields["connected"])) if "connected" in t.fields else True
        priority = int(np.min(t.fields["priority"])) if "priority" in t.fields else 0
        cell_match = cells is not None and "cell_count" in t.fields and int(np.median(t.fields["cell_count"])) == int(cells)
        return (not connected, priority, not cell_match, t.instance)

    bat = min(cands, key=rank)
    if len(cands) > 1:
        out.assumptions.append(f"battery from {bat.label} (connected, lowest priority, cell count matching "
                               f"BAT1_N_CELLS) of {len(cands)} battery_status instances")
    vname = "voltage_v" if "voltage_v" in bat.fields else "voltage_filtered_v"
    v = bat.col(vname)
    ok = np.isfinite(v) & (v > 0)
    if ok.any():
        out.signals.append(Signal.make(SignalName.BATTERY_VOLTAGE, bat.t_s[ok], v[ok], f"{bat.label} {vname}"))
    if "current_a" in bat.fields:
        a = bat.col("current_a")
        ok = np.isfinite(a) & (a != BATTERY_CURRENT_UNKNOWN_A)
        if ok.any():
            out.signals.append(Signal.make(SignalName.BATTERY_CURRENT, bat.t_s[ok], a[ok], f"{bat.label} current_a"))
        else:
            out.assumptions.append(f"battery current not measured ({bat.label}.current_a is -1 throughout)")
    if "scale" in bat.fields:
        s = bat.col("scale")
        ok = np.isfinite(s) & (s > 0)
        if ok.any():
            out.signals.append(Signal.make(SignalName.BATTERY_SCALE, bat.t_s[ok], s[ok], f"{bat.label} scale"))


def _esc(topics: Topics, rotor_count: int | None, out: Mapped) -> None:
    esc = get(topics, "esc_status")
    if esc is None:
        return
    count = int(np.max(esc.fields["esc_count"])) if "esc_count" in esc.fields else 0
    if count == 0:
        count = sum(1 for i in range(8) if f"esc[{i}].esc_rpm" in esc.fields and np.any(esc.fields[f"esc[{i}].esc_rpm"]))
    if rotor_count:
        count = min(count, rotor_count)
    if count == 0:
        return
    for name, fld in ((SignalName.ESC_RPM, "esc_rpm"), (SignalName.ESC_VOLTAGE, "esc_voltage"),
                      (SignalName.ESC_CURRENT, "esc_current")):
        keys = [f"esc[{i}].{fld}" for i in range(count)]
        if not esc.has(*keys):
            continue
        v = esc.cols(*keys)
        if not np.any(v):
            continue  # all zero: this ESC type does not report it
        out.signals.append(Signal.make(name, esc.t_s, v, f"{esc.label} esc[0..{count - 1}].{fld}"))


def _states(topics: Topics, t_end_s: float, out: Mapped) -> None:
    vs = get(topics, "vehicle_status")
    if vs is not None and "arming_state" in vs.fields:
        armed = (vs.fields["arming_state"] == ARMING_STATE_ARMED).astype(float)
        out.signals.append(Signal.make(SignalName.ARMED, vs.t_s, armed, f"{vs.label} arming_state == 2"))
    else:
        aa = get(topics, "actuator_armed")
        if aa is not None and "armed" in aa.fields:
            out.signals.append(Signal.make(SignalName.ARMED, aa.t_s, aa.col("armed") != 0, f"{aa.label} armed"))
    ld = get(topics, "vehicle_land_detected")
    if ld is not None and "landed" in ld.fields:
        landed = (ld.fields["landed"] != 0).astype(float)
        out.signals.append(Signal.make(SignalName.LANDED, ld.t_s, landed, f"{ld.label} landed"))
        out.signals.append(Signal.make(SignalName.IN_AIR, ld.t_s, 1.0 - landed, f"{ld.label} not landed"))
    if out.vehicle_type == "vtol" and vs is not None:
        if "vehicle_type" in vs.fields:
            fw, src = vs.fields["vehicle_type"] == VEHICLE_TYPE_FIXED_WING, "vehicle_status.vehicle_type == 2"
        elif "is_rotary_wing" in vs.fields:
            fw, src = vs.fields["is_rotary_wing"] == 0, "vehicle_status.is_rotary_wing == 0"
        else:
            return
        fw_intervals = state_intervals(vs.t_s, fw, t_end_s)
        out.extra["fixed_wing_intervals_s"] = [[round(a, 6), round(b, 6)] for a, b in fw_intervals]
        out.extra["fixed_wing_source"] = src


def map_px4(topics: Topics, params: dict[str, float], t_end_s: float) -> Mapped:
    """All canonical signals a PX4 log provides; assumptions and warnings say what was chosen and why."""
    from px4mix.logs.px4.outputs import motor_signals

    out = Mapped()
    out.vehicle_type, out.rotor_count, why = vehicle_kind(topics, params)
    out.extra["vehicle_type_source"] = why
    lp = get(topics, "vehicle_local_position")
    if lp is not None:
        _local_position(lp, out)
    _attitude_and_rates(topics, out)
    _setpoints(topics, out)
    _states(topics, t_end_s, out)
    motor_signals(topics, params, out)
    _battery(topics, params, out)
    _esc(topics, out.rotor_count, out)
    return out
