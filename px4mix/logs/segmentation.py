"""Flight segmentation for any FlightLog: armed intervals, in-air intervals, takeoff and landing times.

Armed: runs of the ``armed`` state signal; a run lasts from its first armed sample to the first sample that
ends it (or the end of the log). A state's first sample is taken to hold from the log start (t = 0).

In air, in order of preference
1. Land detector (``in_air`` or ``landed`` state signal, e.g. PX4 vehicle_land_detected): runs of "not
   landed", intersected with the armed intervals when the log has an armed signal.
2. Inferred while armed, when no land detector was logged, from two kinds of evidence, either of which
   counts:
   - height: distance to ground, else -position down, more than ``HEIGHT_AIRBORNE_M`` above the armed
     interval's ground level (its 2nd percentile: the vehicle stands on the ground at takeoff or landing);
   - motors: the collective command (mean motor_output, else mean motor_demand, else -thrust_setpoint z)
     above the midpoint between its armed idle (5th percentile) and its flight level (95th percentile), when
     the two differ by at least ``MOTOR_SPAN_MIN`` (a vehicle that only idled never took off). Motors that
     never rest at an idle level while armed (no ``IDLE_REST_S`` run flat at the lowest commands, well below
     the flight level) mean the log is airborne from start to end (started in flight, a simulator run): the
     whole armed time counts, instead of cutting the lowest flight commands off as "ground" (fake flights) or
     finding no flight at all in a steady hover. Idle is not an absolute level (UAVCAN ESCs idle at 0.3).
   Near-ground hops barely change the height estimate, so motors are needed; height alone catches logs
   without motor topics. Accelerometer data are not used: vibration on the ground with spinning props looks
   like flight, and free fall is the only unambiguous in-air signature.
   Runs shorter than ``MIN_IN_AIR_S`` are dropped, gaps shorter than ``MERGE_GAP_S`` are closed.
3. Neither: no in-air intervals, ``in_air_source = "none"``.

A VTOL's fixed-wing intervals are taken from ``meta.extra["fixed_wing_intervals_s"]`` when a reader set it.
"""

from __future__ import annotations

import numpy as np

from px4mix.flightlog import FlightLog, FlightSegments, Interval, SignalName

HEIGHT_AIRBORNE_M = 0.3  # m above the armed ground level: clearly off the ground for a multicopter
MOTOR_SPAN_MIN = 0.08  # normalised command between idle and flight level below which motors only idled
MIN_IN_AIR_S = 0.5  # s: shorter "flights" are ground bounces or estimator noise
LOG_START_S = 0.0  # FlightLog time of the log's start (readers count time from the first data sample)
MERGE_GAP_S = 0.5  # s: shorter touch-downs inside one flight are closed
IDLE_REST_S = 0.5  # s: motors on the ground sit flat at idle at least this long before takeoff or after landing
IDLE_FLAT = 0.003  # normalised command: idle is one exact output value; flight commands never stay this close
GROUND_REST_M, GROUND_REST_S = 0.05, 1.0  # height within this of its lowest level this long: on the ground
GROUND_PERCENTILE = 2.0  # % of an armed interval's heights taken as its ground level (robust minimum)


def state_intervals(t_s: np.ndarray, flag: np.ndarray, t_end_s: float, t_start_s: float | None = None) -> list[Interval]:
    """Runs of a sampled boolean state; each lasts from its first true sample to the sample that ends it.

    With ``t_start_s``, a first sample later than it is taken to hold from ``t_start_s`` (state topics publish
    on change, so a log that starts mid-flight sees its first vehicle_status only later).
    """
    t_s = np.asarray(t_s, dtype=float)
    flag = np.asarray(flag, dtype=bool).reshape(-1)
    out: list[Interval] = []
    if t_s.size == 0:
        return out
    edges = np.flatnonzero(np.diff(flag.astype(np.int8))) + 1
    starts = np.r_[0, edges]
    for k, s in enumerate(starts):
        if not flag[s]:
            continue
        end = float(t_s[starts[k + 1]]) if k + 1 < len(starts) else float(max(t_end_s, t_s[-1]))
        start = float(t_s[s])
        if s == 0 and t_start_s is not None:
            start = min(start, t_start_s)
        out.append((start, end))
    return out


def intersect(a: list[Interval], b: list[Interval]) -> list[Interval]:
    out = []
    for a0, a1 in a:
        for b0, b1 in b:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo:
                out.append((lo, hi))
    return sorted(out)


def clean(intervals: list[Interval], min_len_s: float = MIN_IN_AIR_S, merge_gap_s: float = MERGE_GAP_S) -> list[Interval]:
    merged: list[list[float]] = []
    for a, b in sorted(intervals):
        if merged and a - merged[-1][1] < merge_gap_s:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged if b - a >= min_len_s]


def _mask_to_intervals(t_s: np.ndarray, mask: np.ndarray) -> list[Interval]:
    return state_intervals(t_s, mask, float(t_s[-1])) if t_s.size else []


Series = tuple[np.ndarray, np.ndarray, str]  # (t_s, values, source)


def _height(log: FlightLog) -> Series | None:
    if log.has(SignalName.DISTANCE_TO_GROUND) and len(log[SignalName.DISTANCE_TO_GROUND]):
        s = log[SignalName.DISTANCE_TO_GROUND]
        return s.t_s, s.values[:, 0], s.source
    if log.has(SignalName.POSITION_NED):
        s = log[SignalName.POSITION_NED]
        ok = np.isfinite(s.values[:, 2])
        if ok.any():
            return s.t_s[ok], -s.values[ok, 2], f"{s.source} -down"
    return None


def _collective(log: FlightLog) -> Series | None:
    for name in (SignalName.MOTOR_OUTPUT, SignalName.MOTOR_DEMAND):
        if log.has(name) and len(log[name]):
            s = log[name]
            return s.t_s, np.nanmean(s.values, axis=1), s.source
    if log.has(SignalName.THRUST_SETPOINT) and len(log[SignalName.THRUST_SETPOINT]):
        s = log[SignalName.THRUST_SETPOINT]
        return s.t_s, -s.values[:, 2], s.source
    return None


def _height_evidence(h: Series, armed: list[Interval]) -> list[Interval]:
    out = []
    for a, b in armed:
        sel = (h[0] >= a) & (h[0] <= b)
        if sel.sum() < 2:
            continue
        t, v = h[0][sel], h[1][sel]
        ground = float(np.percentile(v, GROUND_PERCENTILE))
        out += _mask_to_intervals(t, v - ground > HEIGHT_AIRBORNE_M)
    return out


def _rests_at_idle(t: np.ndarray, v: np.ndarray) -> bool:
    """True when the collective rests at its lowest level (within IDLE_FLAT, as idle on the ground does) for
    IDLE_REST_S somewhere; False when it never rests there (airborne throughout: flight commands always move)."""
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if v.size < 5:
        return True
    rest = np.abs(v - np.percentile(v, 1)) < IDLE_FLAT
    return any(b - a >= IDLE_REST_S for a, b in _mask_to_intervals(t, rest))


def _rests_on_ground(h: Series, armed: list[Interval]) -> bool:
    """The height sits within GROUND_REST_M of its lowest level for GROUND_REST_S while armed (standing on the
    ground with the motors at flight level, as some flight stacks do before takeoff and after landing)."""
    for a, b in armed:
        sel = (h[0] >= a) & (h[0] <= b) & np.isfinite(h[1])
        if sel.sum() >= 5:
            t, v = h[0][sel], h[1][sel]
            rest = np.abs(v - np.percentile(v, 1)) < GROUND_REST_M
            if any(d - c >= GROUND_REST_S for c, d in _mask_to_intervals(t, rest)):
                return True
    return False


def _motor_evidence(c: Series, armed: list[Interval], h: Series | None = None) -> list[Interval]:
    t, v = c[0], c[1]
    sel = np.zeros(t.shape, dtype=bool)
    for a, b in armed:
        sel |= (t >= a) & (t <= b)
    if sel.sum() < 5:
        return []
    if not _rests_at_idle(t[sel], v[sel]) and not (h is not None and _rests_on_ground(h, armed)):
        t_on = t[sel & np.isfinite(v)]  # airborne throughout
        return intersect(armed, [(float(t_on[0]), float(t_on[-1]))])
    idle, flight = np.nanpercentile(v[sel], 5), np.nanpercentile(v[sel], 95)
    if flight - idle < MOTOR_SPAN_MIN:
        return []
    out = []
    for a, b in armed:
        s = (t >= a) & (t <= b)
        out += _mask_to_intervals(t[s], v[s] > 0.5 * (idle + flight))
    return out


def infer_in_air(log: FlightLog, armed: list[Interval]) -> tuple[list[Interval], list[str]]:
    """In-air intervals from height and motor evidence while armed; also says which evidence was used."""
    if not armed:
        return [], []
    evidence, used = [], []
    h = _height(log)
    if h is not None:
        evidence += _height_evidence(h, armed)
        used.append(f"height ({h[2]})")
    c = _collective(log)
    if c is not None:
        evidence += _motor_evidence(c, armed, h)
        used.append(f"motor command ({c[2]})")
    merged = clean(intersect(clean(evidence, 0.0), armed))  # closing short gaps may bridge a disarmed instant
    return [(a, b) for a, b in intersect(merged, armed) if b - a >= MIN_IN_AIR_S], used


def segment_flight(log: FlightLog) -> FlightSegments:
    """Armed and in-air intervals of any FlightLog (see the module docstring for the rules)."""
    t_end = log.duration_s
    armed: list[Interval] = []
    has_armed = log.has(SignalName.ARMED) and len(log[SignalName.ARMED]) > 0
    if has_armed:
        s = log[SignalName.ARMED]
        armed = state_intervals(s.t_s, s.values[:, 0] > 0.5, t_end, LOG_START_S)
    fixed_wing = [tuple(map(float, iv)) for iv in log.meta.extra.get("fixed_wing_intervals_s", [])]
    detector = None
    if log.has(SignalName.IN_AIR) and len(log[SignalName.IN_AIR]):
        s = log[SignalName.IN_AIR]
        detector = state_intervals(s.t_s, s.values[:, 0] > 0.5, t_end, LOG_START_S)
    elif log.has(SignalName.LANDED) and len(log[SignalName.LANDED]):
        s = log[SignalName.LANDED]
        detector = state_intervals(s.t_s, s.values[:, 0] < 0.5, t_end, LOG_START_S)
    if detector is not None:
        in_air = intersect(detector, armed) if has_armed else detector
        return FlightSegments(armed, in_air, "land_detector", fixed_wing)
    if not has_armed:
        # no arming information: treat the whole log as possibly armed for the evidence
        starts = [float(x.t_s[0]) for x in log.signals.values() if len(x)]
        in_air, used = infer_in_air(log, [(min(starts), t_end)] if starts else [])
    else:
        in_air, used = infer_in_air(log, armed)
    return FlightSegments(armed, in_air, "inferred" if used else "none", fixed_wing)
