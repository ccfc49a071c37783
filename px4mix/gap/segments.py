"""What a log can give the gap diagnosis, decided once: ``gap_plan`` is called by ``px4mix gap`` (through
``residuals.prepare``) and by ``px4mix inspect`` (``supports.gap``), so the two always agree.

A plan says which in-air time is usable, at which rate the residuals are formed and how:
- ``full_rate``: motor outputs at >= MIN_DYNAMIC_MOTOR_RATE_HZ (high-rate / system-identification logger profile):
  one-step residuals on a 50-250 Hz grid; every effect is testable, motor lag and actuator delay included.
- ``averaged``: PX4's default logger profile (motor outputs ~10 Hz, rates and setpoints 50 Hz, IMU ~200 Hz): the
  grid is the motor-output rate and every measured channel is the mean over the grid interval (specific force:
  mean of the IMU samples; angular acceleration: change of the body rates over the interval). Quasi-static
  effects (thrust scale, CoM offset, weak motor, battery sag, steady wind and drag) are visible in such averages;
  the dynamic ones (motor lag, actuator delay: time constants of 10-150 ms) are not, and are declared not testable.

In-air time: the land detector's intervals (or motors above idle), minus EDGE_GUARD_S after a takeoff and before
a landing that the log contains. A log airborne from its first sample (or to its last) has no takeoff (landing)
to trim. A crash (an impact, specific force above IMPACT_MPS2 near the end of an interval, after falling faster
than CRASH_DESCENT_MPS) ends the usable data just before the impact: the fall before it is data.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from px4mix.flightlog import FlightLog, SignalName

MIN_DYNAMIC_MOTOR_RATE_HZ = 20.0  # below this a motor time constant of 30-70 ms (REFERENCE.md s6) is not resolved
MIN_AVERAGED_MOTOR_RATE_HZ = 4.0  # below this even one-second means hold too few independent command samples
MAX_GRID_RATE_HZ = 250.0
MIN_IN_AIR_S = 8.0  # s of usable flight: four 2-s blocks for the blocked cross-validation
EDGE_GUARD_S = 1.0  # takeoff/landing transients (ground contact) excluded on each side of an in-air interval
AIRBORNE_AT_EDGE_S = 0.5  # an interval starting (ending) this close to the log's first (last) sample: no trim
IMPACT_MPS2 = 3.0 * 9.80665  # |specific force| above this near an interval's end: ground impact
IMPACT_SEARCH_S = 5.0  # s before an interval's end (and up to 2 s after) searched for an impact
IMPACT_GUARD_S = 0.2  # s kept clear before an impact
CRASH_DESCENT_MPS = 2.0  # m/s down just before an impact: a fall, not a landing (PX4 MPC_LAND_SPEED 0.7 m/s)

DYNAMIC_EFFECTS = ("motor_lag", "actuator_delay")
CHANNELS = ("f_x", "f_y", "f_z", "wdot_x", "wdot_y", "wdot_z")  # as px4mix.gap.residuals.CHANNELS
MIN_CHANNEL_RATE_FRACTION = 0.5  # a channel whose source is logged slower than this x the grid rate is left out


class GapMode(str, enum.Enum):
    FULL_RATE = "full_rate"
    AVERAGED = "averaged"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class GapPlan:
    """What ``gap`` will do with a log. ``reasons`` non-empty means it will refuse (exit 5)."""

    path: str
    reasons: tuple[str, ...]
    mode: GapMode | None = None
    motor_rate_hz: float = 0.0
    grid_rate_hz: float = 0.0
    intervals: tuple[tuple[float, float], ...] = ()
    in_air_s: float = 0.0
    force_source: str = ""  # "imu" or "velocity"
    channel_ok: tuple[bool, ...] = (True,) * 6  # f_x, f_y, f_z, wdot_x, wdot_y, wdot_z usable
    not_testable: dict = field(default_factory=dict)  # effect name -> reason
    notes: tuple[str, ...] = ()

    @property
    def supported(self) -> bool:
        return not self.reasons

    def as_dict(self) -> dict:
        return {"supported": self.supported, "missing": list(self.reasons),
                "mode": self.mode.value if self.mode else None, "motor_rate_hz": round(self.motor_rate_hz, 1),
                "grid_rate_hz": round(self.grid_rate_hz, 1), "usable_in_air_s": round(self.in_air_s, 2),
                "channels_left_out": [c for c, k in zip(CHANNELS, self.channel_ok) if not k],
                "not_testable": dict(self.not_testable), "notes": list(self.notes)}


def in_air_intervals(flog: FlightLog) -> list[tuple[float, float]]:
    if flog.segments.in_air:
        out = list(flog.segments.in_air)
    else:  # no land detector: in air where the mean ESC command is well above idle
        out = []
        if flog.has(SignalName.MOTOR_OUTPUT):
            s = flog[SignalName.MOTOR_OUTPUT]
            busy = np.nanmean(s.values, axis=1) > 0.15
            start = None
            for t, b in zip(s.t_s, busy):
                if b and start is None:
                    start = t
                elif not b and start is not None:
                    out.append((start, t))
                    start = None
            if start is not None:
                out.append((start, float(s.t_s[-1])))
    for a, b in flog.segments.fixed_wing:  # a VTOL's fixed-wing time is not multicopter data
        out = [piece for iv in out for piece in _minus(iv, (a, b))]
    return out


def _minus(iv, cut):
    a, b = iv
    c, d = cut
    if d <= a or c >= b:
        return [iv]
    return [p for p in ((a, c), (d, b)) if p[1] > p[0]]


def _data_span(flog: FlightLog) -> tuple[float, float]:
    s = flog[SignalName.MOTOR_OUTPUT] if flog.has(SignalName.MOTOR_OUTPUT) else next(iter(flog.signals.values()))
    return float(s.t_s[0]), float(s.t_s[-1])


def impact_time(flog: FlightLog, a: float, b: float) -> float | None:
    """First sample with |specific force| > IMPACT_MPS2 in [b - IMPACT_SEARCH_S, b + 2 s], after a."""
    if not flog.has(SignalName.SPECIFIC_FORCE):
        return None
    s = flog[SignalName.SPECIFIC_FORCE]
    m = (s.t_s >= max(a, b - IMPACT_SEARCH_S)) & (s.t_s <= b + 2.0)
    if not m.any():
        return None
    big = np.linalg.norm(s.values[m], axis=1) > IMPACT_MPS2
    return float(s.t_s[m][np.argmax(big)]) if big.any() else None


def descent_speed_mps(flog: FlightLog, t_s: float) -> float:
    if not flog.has(SignalName.VELOCITY_NED):
        return 0.0
    s = flog[SignalName.VELOCITY_NED]
    v = np.interp(t_s, s.t_s, s.values[:, 2], left=np.nan, right=np.nan)
    return float(v) if np.isfinite(v) else 0.0


def usable_intervals(flog: FlightLog) -> tuple[list[tuple[float, float]], list[str]]:
    """In-air intervals with takeoff/landing transients and impacts trimmed, and notes saying what was done."""
    t_first, t_last = _data_span(flog)
    out, notes = [], []
    for a, b in in_air_intervals(flog):
        a_use = a if a - t_first < AIRBORNE_AT_EDGE_S else a + EDGE_GUARD_S
        if a - t_first < AIRBORNE_AT_EDGE_S:
            notes.append(f"airborne from the log's start ({a:.2f} s): no takeoff to trim")
        t_imp = impact_time(flog, a_use, b)
        if t_imp is not None and descent_speed_mps(flog, t_imp - 0.3) > CRASH_DESCENT_MPS:
            b_use = t_imp - IMPACT_GUARD_S
            notes.append(f"crash at {t_imp:.2f} s (|specific force| > {IMPACT_MPS2 / 9.80665:.0f} g after falling at "
                         f"{descent_speed_mps(flog, t_imp - 0.3):.1f} m/s): data used up to {IMPACT_GUARD_S:.1f} s "
                         f"before it (a crash is data)")
        elif t_last - b < AIRBORNE_AT_EDGE_S and t_imp is None:
            b_use = b
            notes.append(f"airborne to the log's end ({b:.2f} s): no landing to trim")
        else:  # an ordinary landing: the land detector's time (or the touchdown, if earlier) minus the guard
            b_use = b - EDGE_GUARD_S if t_imp is None else min(b - EDGE_GUARD_S, t_imp - IMPACT_GUARD_S)
        if b_use - a_use > 1.0:
            out.append((a_use, b_use))
    return out, notes


def horizontal_velocity_fraction(flog: FlightLog, intervals) -> float:
    s = flog[SignalName.VELOCITY_NED]
    m = np.zeros(len(s), dtype=bool)
    for a, b in intervals:
        m |= (s.t_s >= a) & (s.t_s <= b)
    return float(np.all(np.isfinite(s.values[m, :2]), axis=1).mean()) if m.any() else 0.0


def gap_plan(flog: FlightLog) -> GapPlan:
    """Every reason the log cannot serve ``px4mix gap`` (all of them, not the first), else how it will be used."""
    path = flog.meta.path
    reasons = []
    if flog.meta.vehicle_type not in ("multicopter", "vtol", None, "unknown"):
        reasons.append(f"vehicle type is {flog.meta.vehicle_type}, not a multicopter")
    need = [SignalName.MOTOR_OUTPUT, SignalName.ATTITUDE_Q, SignalName.ANGULAR_VELOCITY, SignalName.VELOCITY_NED]
    missing = [n.value for n in need if not flog.has(n)]
    if missing:
        reasons.append(f"gap diagnosis needs signals {', '.join(missing)}")
    if not flog.has(SignalName.MOTOR_OUTPUT):
        return GapPlan(path, tuple(reasons))
    motor_rate = flog[SignalName.MOTOR_OUTPUT].rate_hz
    notes = []
    not_testable = {}
    if motor_rate >= MIN_DYNAMIC_MOTOR_RATE_HZ:
        mode = GapMode.FULL_RATE
        grid = float(min(max(motor_rate, 50.0), MAX_GRID_RATE_HZ))
    elif motor_rate >= MIN_AVERAGED_MOTOR_RATE_HZ:
        mode = GapMode.AVERAGED
        grid = float(motor_rate)
        why = (f"motor outputs logged at {motor_rate:.1f} Hz (a sample every {1000 / motor_rate:.0f} ms) cannot "
               f"resolve {{what}}; a log with motor outputs at >= {MIN_DYNAMIC_MOTOR_RATE_HZ:.0f} Hz (PX4: "
               f"SDLOG_PROFILE high rate or system identification) would make it testable")
        not_testable = {"motor_lag": why.format(what="a motor time constant of 10-190 ms"),
                        "actuator_delay": why.format(what="an actuator delay of 4-140 ms")}
        notes.append(f"averaged mode: {motor_rate:.1f} Hz motor outputs; residuals are means over each "
                     f"{1000 / motor_rate:.0f} ms interval, so only quasi-static effects are tested; no open-loop replay "
                     f"(it needs the attitude dynamics)")
    else:
        mode, grid = None, 0.0
        reasons.append(f"motor_output logged at {motor_rate:.1f} Hz; gap diagnosis needs >= "
                       f"{MIN_AVERAGED_MOTOR_RATE_HZ:.0f} Hz (means over intervals) or >= "
                       f"{MIN_DYNAMIC_MOTOR_RATE_HZ:.0f} Hz for the dynamic effects")
    force = "imu"
    if not flog.has(SignalName.SPECIFIC_FORCE):
        force = "velocity"  # a velocity without horizontal components cannot give the force: checked below
        if flog.has(SignalName.VELOCITY_NED):
            notes.append("no IMU specific force: the force channels come from the logged velocity's derivative")
    elif mode is not None and flog[SignalName.SPECIFIC_FORCE].rate_hz < 0.9 * grid:
        notes.append(f"specific force logged at {flog[SignalName.SPECIFIC_FORCE].rate_hz:.1f} Hz, below the "
                     f"{grid:.0f} Hz grid: interpolated samples, not interval means")
    intervals, seg_notes = usable_intervals(flog)
    notes += seg_notes
    if flog.has(SignalName.VELOCITY_NED) and intervals and horizontal_velocity_fraction(flog, intervals) < 0.5:
        why = ("horizontal velocity not logged in flight (vehicle_local_position v_xy invalid: no GPS, optical "
               "flow or vision fix)")
        not_testable.update({"wind": why, "rotor_drag": why})
        notes.append(why + ": drag and wind not testable, no drag identified, horizontal velocity taken as 0")
    total = float(sum(b - a for a, b in intervals))
    if total < MIN_IN_AIR_S - 1e-6:
        raw = sum(b - a for a, b in in_air_intervals(flog))
        reasons.append(f"only {total:.1f} s usable in the air ({raw:.1f} s in the air before trimming takeoff/"
                       f"landing transients); need >= {MIN_IN_AIR_S:.0f} s")
    channel_ok = [True] * 6
    if mode is not None:
        horizontal = "wind" not in not_testable
        if force == "velocity":
            v_rate = flog[SignalName.VELOCITY_NED].rate_hz if flog.has(SignalName.VELOCITY_NED) else 0.0
            if not horizontal or v_rate < MIN_CHANNEL_RATE_FRACTION * grid:
                channel_ok[:3] = [False] * 3
                notes.append(f"force channels left out: no IMU and the velocity ({v_rate:.1f} Hz"
                             f"{', no horizontal components' if not horizontal else ''}) cannot stand in for it at "
                             f"the {grid:.0f} Hz grid; not used for the verdict")
            else:
                channel_ok[:3] = [True] * 3
        if flog.has(SignalName.ANGULAR_VELOCITY):
            w_rate = flog[SignalName.ANGULAR_VELOCITY].rate_hz
            if w_rate < MIN_CHANNEL_RATE_FRACTION * grid:
                channel_ok[3:] = [False] * 3
                notes.append(f"angular-acceleration channels left out: body rates logged at {w_rate:.1f} Hz, too "
                             f"slow to difference at the {grid:.0f} Hz grid; not used for the verdict")
        if not any(channel_ok):
            reasons.append("no channel can be formed at this rate (no IMU, no usable velocity or body rates)")
    return GapPlan(path, tuple(reasons), mode, float(motor_rate), grid, tuple(intervals), total, force,
                   tuple(channel_ok), not_testable, tuple(notes))
