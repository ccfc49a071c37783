"""Property tests for FlightLog.resample: bounds, gaps, exactness at source times, unit quaternions."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName

MAX_GAP_S = 0.25
SETTINGS = settings(max_examples=150, deadline=None)


@st.composite
def series(draw, k: int | None = None):
    """Strictly increasing times with some steps longer than MAX_GAP_S, values (n, k), query times."""
    n = draw(st.integers(2, 30))
    steps = draw(st.lists(st.one_of(st.floats(0.001, 0.2), st.floats(0.3, 2.0)), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(-5.0, 5.0))
    t = t0 + np.concatenate([[0.0], np.cumsum(steps)])
    k = k or draw(st.sampled_from([1, 3]))
    v = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=n * k, max_size=n * k))).reshape(n, k)
    frac = draw(st.lists(st.floats(-0.1, 1.1), min_size=1, max_size=40))
    q = t[0] + np.array(frac) * (t[-1] - t[0])
    return t, v, np.sort(np.concatenate([q, t]))


def make_log(name: SignalName, t, v) -> FlightLog:
    return FlightLog({name: Signal.make(name, t, v, "test")}, LogMetadata(path="test", source_format="csv"))


def bracket(t, q):
    right = np.searchsorted(t, q, side="right")
    return np.clip(right - 1, 0, len(t) - 1), np.clip(right, 0, len(t) - 1)


@SETTINGS
@given(series(), st.sampled_from(["linear", "nearest"]))
def test_values_stay_within_the_bracketing_samples(data, method):
    t, v, q = data
    name = SignalName.BATTERY_VOLTAGE if v.shape[1] == 1 else SignalName.VELOCITY_NED
    out = make_log(name, t, v).resample(t_s=q, method=method, max_gap_s=MAX_GAP_S).data[name]
    li, ri = bracket(t, q)
    lo, hi = np.minimum(v[li], v[ri]), np.maximum(v[li], v[ri])
    ok = np.isfinite(out)
    assert ok.any()
    eps = 1e-12 * np.maximum(1.0, np.abs(v).max())
    assert np.all(out[ok] >= (lo - eps)[ok]) and np.all(out[ok] <= (hi + eps)[ok])


@SETTINGS
@given(series(k=1), st.sampled_from(["linear", "nearest", "previous"]))
def test_nan_exactly_across_gaps_and_outside(data, method):
    t, v, q = data
    res = make_log(SignalName.BATTERY_VOLTAGE, t, v).resample(t_s=q, method=method, max_gap_s=MAX_GAP_S)
    out = res.data[SignalName.BATTERY_VOLTAGE][:, 0]
    li, ri = bracket(t, q)
    at_sample = np.isin(q, t)
    if method == "previous":
        expect = (q >= t[0]) & (q - t[li] <= MAX_GAP_S)
    else:
        expect = (q >= t[0]) & (q <= t[-1]) & ((t[ri] - t[li] <= MAX_GAP_S) | at_sample)
    np.testing.assert_array_equal(np.isfinite(out), expect)
    gaps = [(g.t0_s, g.t1_s) for g in res.gaps]
    assert gaps == [(t[i], t[i + 1]) for i in np.flatnonzero(np.diff(t) > MAX_GAP_S)]


@SETTINGS
@given(series(k=3), st.sampled_from(["linear", "nearest", "previous"]))
def test_exact_reproduction_at_source_times(data, method):
    t, v, _ = data
    res = make_log(SignalName.VELOCITY_NED, t, v).resample(t_s=t, method=method, max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(res.data[SignalName.VELOCITY_NED], v)


@SETTINGS
@given(series(k=4))
def test_quaternions_stay_unit_and_exact(data):
    t, v, q = data
    v = v + np.where(np.linalg.norm(v, axis=1, keepdims=True) < 1e-3, 1.0, 0.0)  # no zero quaternions
    quat = v / np.linalg.norm(v, axis=1, keepdims=True)
    log = make_log(SignalName.ATTITUDE_Q, t, quat)
    out = log.resample(t_s=q, max_gap_s=MAX_GAP_S).data[SignalName.ATTITUDE_Q]
    ok = np.all(np.isfinite(out), axis=1)
    assert np.allclose(np.linalg.norm(out[ok], axis=1), 1.0, atol=1e-12)
    exact = log.resample(t_s=t, max_gap_s=MAX_GAP_S).data[SignalName.ATTITUDE_Q]
    np.testing.assert_allclose(exact, quat, rtol=0, atol=1e-15)


def test_quaternion_interpolation_takes_the_short_way():
    """q and -q are one rotation: halfway between identity and a sign-flipped identity is still identity."""
    q = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]])
    out = make_log(SignalName.ATTITUDE_Q, [0.0, 0.1], q).resample(t_s=np.array([0.05])).data[SignalName.ATTITUDE_Q]
    np.testing.assert_allclose(np.abs(out[0]), [1.0, 0, 0, 0], atol=1e-15)
