"""Flight segmentation: interval algebra, land-detector and inferred in-air on synthetic and real logs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from px4mix.flightlog import FlightLog, LogMetadata, Signal
from px4mix.flightlog import SignalName as S
from px4mix.logs.segmentation import clean, intersect, segment_flight, state_intervals

LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4"


def test_state_intervals():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert state_intervals(t, [0, 1, 1, 0, 1], 5.0) == [(1.0, 3.0), (4.0, 5.0)]
    assert state_intervals(t, [1, 1, 0, 0, 0], 5.0) == [(0.0, 2.0)]
    assert state_intervals(t + 2, [1, 1, 0, 0, 0], 9.0, t_start_s=0.0) == [(0.0, 4.0)]  # first sample holds back
    assert state_intervals(t, [0, 0, 0, 0, 0], 5.0) == []
    assert state_intervals(np.array([]), [], 5.0) == []


def test_intersect_and_clean():
    assert intersect([(0, 10), (20, 30)], [(5, 25)]) == [(5, 10), (20, 25)]
    assert intersect([(0, 1)], [(2, 3)]) == []
    assert clean([(0.0, 1.0), (1.3, 2.0), (5.0, 5.2)]) == [(0.0, 2.0)]  # 0.3 s touchdown merged, 0.2 s hop dropped


def synthetic(rate_hz=50.0, land_detector=False, motors=True, height=True, armed=True) -> FlightLog:
    """Armed 1-20 s; climbs at 3 m/s from 5 s to 3 m, hovers, descends at 1 m/s to land at 15 s."""
    t = np.arange(0.0, 22.0, 1.0 / rate_hz)
    h = np.clip(3.0 * (t - 5.0), 0.0, 3.0)
    h = np.minimum(h, np.clip(15.0 - t, 0.0, 3.0))
    sig = {}
    if height:
        pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), -h])
        sig[S.POSITION_NED] = Signal.make(S.POSITION_NED, t, pos, "test")
    is_armed = (t >= 1.0) & (t < 20.0)
    if armed:
        ts = np.arange(0.0, 22.0, 0.5)
        sig[S.ARMED] = Signal.make(S.ARMED, ts, ((ts >= 1.0) & (ts < 20.0)).astype(float), "test")
    if motors:
        cmd = np.where(is_armed, 0.05, 0.0) + np.where((t >= 4.8) & (t < 15.2), 0.45, 0.0)
        sig[S.MOTOR_OUTPUT] = Signal.make(S.MOTOR_OUTPUT, t, np.repeat(cmd[:, None], 4, axis=1), "test")
    if land_detector:
        tl = np.arange(0.0, 22.0, 1.0)
        sig[S.LANDED] = Signal.make(S.LANDED, tl, ~((tl >= 5.0) & (tl < 16.0)), "test")
    return FlightLog(sig, LogMetadata(path="synthetic", source_format="csv"))


def test_inferred_from_height_only():
    segs = segment_flight(synthetic(motors=False))
    assert segs.in_air_source == "inferred" and segs.armed == [(1.0, 20.0)]
    (a, b), = segs.in_air
    assert a == pytest.approx(5.1, abs=0.021) and b == pytest.approx(14.7, abs=0.021)  # 0.3 m above ground


def test_inferred_from_motors_only():
    segs = segment_flight(synthetic(height=False))
    (a, b), = segs.in_air
    assert a == pytest.approx(4.8, abs=0.021) and b == pytest.approx(15.2, abs=0.021)


def test_inferred_from_both_is_the_union():
    (a, b), = segment_flight(synthetic()).in_air
    assert a == pytest.approx(4.8, abs=0.021) and b == pytest.approx(15.2, abs=0.021)


def test_land_detector_wins_and_is_cut_to_armed():
    segs = segment_flight(synthetic(land_detector=True))
    assert segs.in_air_source == "land_detector" and segs.in_air == [(5.0, 16.0)]
    log = synthetic(land_detector=True)
    arm = log[S.ARMED]
    log.add(Signal.make(S.ARMED, arm.t_s, (arm.t_s >= 1.0) & (arm.t_s < 12.0), "test"))
    assert segment_flight(log).in_air == [(5.0, 12.0)]  # disarmed in the air (e.g. kill switch) ends the flight


def test_idle_motors_on_the_ground_are_not_flight():
    log = synthetic(height=False)
    mo = log[S.MOTOR_OUTPUT]
    idle = np.where(mo.values > 0.3, 0.08, mo.values)  # spins up only to 0.08: never took off
    log.add(Signal.make(S.MOTOR_OUTPUT, mo.t_s, idle, "test"))
    segs = segment_flight(log)
    assert segs.armed == [(1.0, 20.0)] and segs.in_air == [] and segs.in_air_source == "inferred"


@pytest.mark.parametrize("cmd_lo, cmd_hi, climb_m", [(0.38, 0.45, 0.2), (0.30, 0.60, 4.0)])
def test_a_log_airborne_from_start_to_end_is_one_flight(cmd_lo, cmd_hi, climb_m):
    """Armed and flying over the whole log (a log started in the air, a simulator flight): steady hover found no
    in-air interval, climbs and descents were cut into fake flights at the midpoint of the flight commands."""
    t = np.arange(0.0, 30.0, 0.02)
    rng = np.random.default_rng(1)
    wave = 0.5 + 0.5 * np.sin(2 * np.pi * t / 7.0)
    cmd = cmd_lo + (cmd_hi - cmd_lo) * wave + rng.normal(0.0, 0.01, t.size)  # rate-controller activity
    height = 5.0 + climb_m * wave + 0.1 * np.sin(2 * np.pi * t / 1.3)  # position hold wanders by +-10 cm
    pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), -height])
    sig = {S.MOTOR_OUTPUT: Signal.make(S.MOTOR_OUTPUT, t, np.repeat(cmd[:, None], 4, axis=1), "test"),
           S.POSITION_NED: Signal.make(S.POSITION_NED, t, pos, "test"),
           S.ARMED: Signal.make(S.ARMED, [0.0], [1.0], "test")}
    segs = segment_flight(FlightLog(sig, LogMetadata(path="airborne", source_format="csv")))
    assert segs.in_air_source == "inferred"
    assert segs.in_air == [(0.0, pytest.approx(t[-1], abs=1e-9))]


def test_never_armed_and_no_evidence():
    segs = segment_flight(synthetic(motors=False, height=False))
    assert segs.in_air == [] and segs.in_air_source == "none"
    log = synthetic()
    log.add(Signal.make(S.ARMED, [0.0, 21.0], [0.0, 0.0], "test"))
    segs = segment_flight(log)
    assert segs.armed == [] and segs.in_air == []


def test_no_arming_signal_uses_the_whole_log():
    (a, b), = segment_flight(synthetic(armed=False, motors=False)).in_air  # e.g. a CSV without arming state
    assert a == pytest.approx(5.1, abs=0.021) and b == pytest.approx(14.7, abs=0.021)


def test_fixed_wing_intervals_are_passed_through():
    log = synthetic(land_detector=True)
    log.meta.extra["fixed_wing_intervals_s"] = [[7.0, 9.5]]
    assert segment_flight(log).fixed_wing == [(7.0, 9.5)]


@pytest.mark.skipif(not LOGS.is_dir(), reason=f"real logs not found at {LOGS}")
@pytest.mark.parametrize("name, detector, inferred", [
    ("sample_px4_events.ulg", (16.736, 28.128), (17.10, 27.40)),
    ("esc_status_log.ulg", (0.0, 38.867), (0.39, 37.66)),
])
def test_real_flights_inferred_close_to_the_land_detector(name, detector, inferred):
    from px4mix.logs.ulog.reader import read_ulog

    log = read_ulog(LOGS / name)
    (a, b), = log.segments.in_air
    assert (a, b) == (pytest.approx(detector[0], abs=1e-3), pytest.approx(detector[1], abs=1e-3))
    blind = dataclasses.replace(log, signals={k: v for k, v in log.signals.items() if k not in (S.LANDED, S.IN_AIR)})
    segs = segment_flight(blind)
    (c, d), = segs.in_air
    assert segs.in_air_source == "inferred"
    assert (c, d) == (pytest.approx(inferred[0], abs=0.01), pytest.approx(inferred[1], abs=0.01))
    # PX4's land detector confirms a landing ~1 s after touchdown; takeoff and landing agree within 1.5 s
    assert abs(c - a) < 1.5 and abs(d - b) < 1.5


@pytest.mark.skipif(not LOGS.is_dir(), reason=f"real logs not found at {LOGS}")
def test_real_two_hops_and_ground_logs():
    from px4mix.logs.ulog.reader import read_ulog

    hops = read_ulog(LOGS / "robologs_short_hops.ulg").segments
    assert [(round(a, 2), round(b, 2)) for a, b in hops.in_air] == [(1.73, 3.43), (4.98, 5.97)]
    assert hops.armed[0][1] == pytest.approx(7.98, abs=0.01)  # "Disarmed by landing"
    for name in ("sample.ulg", "sample_logging_tagged_and_default_params.ulg"):
        segs = read_ulog(LOGS / name).segments
        assert segs.armed == [] and segs.in_air == []


# --- degenerate input: segmentation is total (it runs inside every reader) ------------------------------------

def test_signals_without_samples_regression():
    """Hypothesis, test.BIN at=3 junk=b'\\x00' cut=15566: a log whose only signals have no samples made
    ``min()`` of an empty sequence fail; it now segments to nothing."""
    empty = np.empty((0, 3))
    log = FlightLog({S.SPECIFIC_FORCE: Signal.make(S.SPECIFIC_FORCE, [], empty, "IMU"),
                     S.ANGULAR_VELOCITY: Signal.make(S.ANGULAR_VELOCITY, [], empty, "IMU")},
                    LogMetadata(path="empty", source_format="dataflash"))
    segs = segment_flight(log)
    assert (segs.armed, segs.in_air, segs.in_air_source) == ([], [], "none")
    # motors without samples: evidence is looked for, none is found
    log.add(Signal.make(S.MOTOR_OUTPUT, [], np.empty((0, 4)), "RCOU"))
    assert segment_flight(log).in_air == [] and segment_flight(FlightLog({}, log.meta)).in_air == []


def test_single_sample_and_constant_time_logs():
    log = synthetic()
    one = FlightLog({k: Signal.make(k, v.t_s[:1], v.values[:1], "one") for k, v in log.signals.items()}, log.meta)
    assert segment_flight(one).in_air == []
    t = np.full(50, 3.0)  # every sample at the same time
    same = FlightLog({S.POSITION_NED: Signal.make(S.POSITION_NED, t, np.tile([0, 0, -5.0], (50, 1)), "p"),
                      S.MOTOR_OUTPUT: Signal.make(S.MOTOR_OUTPUT, t, np.linspace(0, 1, 200).reshape(50, 4), "m")},
                     log.meta)
    assert segment_flight(same).in_air == []  # zero-length intervals are not flights


from hypothesis import given, settings, strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402

_WIDTH = {S.ARMED: 1, S.IN_AIR: 1, S.LANDED: 1, S.DISTANCE_TO_GROUND: 1, S.POSITION_NED: 3, S.THRUST_SETPOINT: 3,
          S.MOTOR_OUTPUT: 4, S.MOTOR_DEMAND: 4}
_values = st.floats(allow_nan=True, allow_infinity=True, width=32)


@st.composite
def degenerate_logs(draw):
    sig = {}
    for name in draw(st.lists(st.sampled_from(sorted(_WIDTH, key=str)), unique=True, max_size=len(_WIDTH))):
        n = draw(st.integers(0, 30))
        t = draw(arrays(np.float64, n, elements=st.sampled_from([0.0, 0.5, 1.0, 2.0]) | st.floats(0, 100)))
        v = draw(arrays(np.float64, (n, _WIDTH[name]), elements=_values))
        sig[name] = Signal.make(name, t, v, "fuzz")
    return FlightLog(sig, LogMetadata(path="fuzz", source_format="synthetic"))


@settings(max_examples=150, deadline=None)
@given(log=degenerate_logs())
def test_segmentation_is_total_over_degenerate_logs(log):
    """Empty, single-sample, repeated-time, NaN and inf signals in any combination: intervals come back
    ordered, inside the log, and in-air never outside armed when the log says when it was armed."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices are expected here
        segs = segment_flight(log)
    for ivs in (segs.armed, segs.in_air):
        assert all(a <= b for a, b in ivs) and ivs == sorted(ivs)
        assert all(0.0 <= a and b <= max(log.duration_s, 0.0) for a, b in ivs)
    if log.has(S.ARMED) and len(log[S.ARMED]):
        assert all(any(a0 <= a and b <= b0 for a0, b0 in segs.armed) for a, b in segs.in_air)
    assert segs.in_air_source in ("land_detector", "inferred", "none")
