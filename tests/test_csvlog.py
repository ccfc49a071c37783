"""CSV reader: canonical CSV round trip (bit-exact), the real ACSL X8 log through its mapping, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName as S
from px4mix.frames import GRAVITY_MPS2, euler_from_quat, quat_from_euler, rotate_frd_to_ned, wrap_pi
from px4mix.logs import read_log
from px4mix.logs.convert import convert_log
from px4mix.logs.csv.reader import read_csv_log


def acsl_path() -> Path:
    root = Path(__file__).resolve().parents[1].parent / "shared" / "logs"
    if not root.is_dir():
        pytest.skip(f"real logs not found at {root}")
    return root / "acsl" / "log_20240613_115633.log"


@pytest.fixture(scope="module")
def acsl():
    return read_log(acsl_path(), mapping="acsl")


# --- canonical CSV ---------------------------------------------------------------------------------------------

def _synthetic() -> FlightLog:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.003, 0.02, 400))
    log = FlightLog({}, LogMetadata(path="syn", source_format="synthetic"))
    log.add(Signal.make(S.ATTITUDE_Q, t, quat_from_euler(rng.normal(0, 0.3, (400, 3))), "syn"))
    log.add(Signal.make(S.POSITION_NED, t[::3], rng.normal(0, 5, (134, 3)), "syn"))
    log.add(Signal.make(S.MOTOR_OUTPUT, t[1::2], rng.uniform(0, 1, (200, 6)), "syn"))
    log.add(Signal.make(S.WRENCH_SETPOINT, t[::4], rng.normal(0, 3, (100, 4)), "syn"))
    log.add(Signal.make(S.ARMED, [t[0], t[100]], [0, 1], "syn"))
    return log


def test_canonical_csv_round_trip_is_bit_exact(tmp_path):
    log = _synthetic()
    out = tmp_path / "log.csv"
    convert_log(log, out, to="csv")
    back = read_csv_log(out)
    assert back.meta.source_format == "csv" and list(back.signals) == list(log.signals)
    for name, s in log.signals.items():
        b = back[name]
        assert np.array_equal(b.t_s, s.t_s) and np.array_equal(b.values, s.values), name
        assert b.columns == s.columns
    assert read_log(out).signals.keys() == log.signals.keys()  # detected as CSV by content


def test_canonical_csv_schema_errors(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("time,position_ned.north\n0,1\n")
    with pytest.raises(LogFormatError, match=r"a\.csv: not a canonical px4mix CSV \(first column must be 't_s'"):
        read_csv_log(p)
    p.write_text("t_s,position_ned.north,position_ned.down\n0,1,2\n")
    with pytest.raises(LogFormatError, match=r"signal 'position_ned' needs columns position_ned\.north, position_ned\.east"):
        read_csv_log(p)
    p.write_text("t_s,battery_voltage.v\n0,16.1\n,16.0\n")
    with pytest.raises(LogFormatError, match=r"column 't_s' line 3: time is empty or not finite"):
        read_csv_log(p)
    p.write_text("t_s,battery_voltage.v\n0,16.1\n0.2,16.0\n0.1,15.9\n")
    with pytest.raises(LogFormatError, match=r"column 't_s' line 4: time goes backwards \(0.2 -> 0.1 s"):
        read_csv_log(p)
    p.write_text("t_s,battery_voltage.v\n0,16.1\n0.1,sixteen\n")
    with pytest.raises(LogFormatError, match=r"column 'battery_voltage.v' line 3: 'sixteen' is not a number"):
        read_csv_log(p)
    p.write_text("t_s,battery_voltage.v,foo.bar\n0,16.1,1\n0.1,,2\n")
    log = read_csv_log(p)
    assert len(log[S.BATTERY_VOLTAGE]) == 1 and "foo.bar: not a canonical signal" in log.meta.warnings[0]
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(LogFormatError, match="file is empty"):
        read_csv_log(tmp_path / "empty.csv")


# --- mapped foreign logs ----------------------------------------------------------------------------------------

MAPPING = {
    "format": {"delimiter": ";", "comment": "#"},
    "time": {"column": "time_ms", "scale": 1e-3},
    "signals": {
        "position_ned": {"columns": ["x", "y", "z"], "frame": "enu_to_ned", "units": "cm"},
        "euler": {"columns": ["r", "p", "yw"], "units": "deg"},
        "attitude_q": {"columns": ["qx", "qy", "qz", "qw"], "order": "xyzw", "frame": "enu_flu_to_ned_frd"},
        "battery_voltage": {"columns": ["mv"], "units": "mV"},
    },
}


def _foreign(tmp_path, rows: list[str]) -> Path:
    p = tmp_path / "foreign.txt"
    p.write_text("# exported by some tool\ntime_ms;x;y;z;r;p;yw;qx;qy;qz;qw;mv\n" + "\n".join(rows) + "\n")
    return p


def test_mapping_units_frames_and_quaternion_order(tmp_path):
    # ENU/FLU attitude with yaw 90 deg (nose north in ENU, where yaw 0 = east) -> NED yaw 0
    s = np.sqrt(0.5)
    p = _foreign(tmp_path, [f"1000;100;200;300;10;20;30;0;0;{s};{s};16800",
                            f"1020;150;200;300;10;20;30;0;0;{s};{s};16790"])
    log = read_csv_log(p, mapping=MAPPING)
    assert log[S.POSITION_NED].values[0].tolist() == pytest.approx([2.0, 1.0, -3.0])  # ENU cm -> NED m
    assert log[S.POSITION_NED].t_s.tolist() == pytest.approx([0.0, 0.02])
    assert log[S.EULER].values[0] == pytest.approx(np.radians([10, 20, 30]))
    assert euler_from_quat(log[S.ATTITUDE_Q].values[0]) == pytest.approx([0, 0, 0], abs=1e-12)
    assert log[S.BATTERY_VOLTAGE].values[:, 0] == pytest.approx([16.8, 16.79])
    assert log.meta.extra["csv_time_origin_s"] == 1.0


def test_mapping_bad_input(tmp_path):
    p = _foreign(tmp_path, ["1000;1;2;3;0;0;0;0;0;0;1;16800", "1010;1;2;3;0;0;0;0;0;0;1;16800"])
    bad = {**MAPPING, "signals": {"position_ned": {"columns": ["x", "y", "altitude"]}}}
    with pytest.raises(ConfigError, match=r"\[signals.position_ned\] column 'altitude' is not a column of foreign\.txt"):
        read_csv_log(p, mapping=bad)
    with pytest.raises(LogFormatError, match=r"foreign\.txt: no time column 'stamp'"):
        read_csv_log(p, mapping={**MAPPING, "time": {"column": "stamp"}})
    with pytest.raises(ConfigError, match=r"\[signals.thrust\] is not a canonical signal"):
        read_csv_log(p, mapping={**MAPPING, "signals": {"thrust": {"columns": ["x"]}}})
    with pytest.raises(ConfigError, match=r"units 'furlong' cannot be converted to 'm'"):
        read_csv_log(p, mapping={**MAPPING, "signals": {"position_ned": {"columns": ["x", "y", "z"], "units": "furlong"}}})
    with pytest.raises(ConfigError, match=r"'above' is only for state signals"):
        read_csv_log(p, mapping={**MAPPING, "signals": {"battery_voltage": {"columns": ["mv"], "above": 1.0}}})
    with pytest.raises(InputFileError, match=r"nope\.toml: no such mapping file \(bundled mappings: acsl"):
        read_csv_log(p, mapping=tmp_path / "nope.toml")
    (tmp_path / "broken.toml").write_text("[time\ncolumn = 1")
    with pytest.raises(ConfigError, match=r"broken\.toml: not a valid TOML mapping"):
        read_csv_log(p, mapping=tmp_path / "broken.toml")


def test_mapping_time_rules_and_nan_rows(tmp_path):
    rows = ["1000;1;2;3;0;0;0;0;0;0;1;16800", "1020;1;2;3;0;0;0;0;0;0;1;16700", "1010;1;2;;0;0;0;0;0;0;1;16600"]
    p = _foreign(tmp_path, rows)
    with pytest.raises(LogFormatError, match=r"foreign\.txt: column 'time_ms' line 5: time goes backwards .*sort = true"):
        read_csv_log(p, mapping=MAPPING)
    log = read_csv_log(p, mapping={**MAPPING, "time": {"column": "time_ms", "scale": 1e-3, "sort": True}})
    assert log[S.BATTERY_VOLTAGE].values[:, 0] == pytest.approx([16.8, 16.6, 16.7])  # sorted by time
    assert "rows sorted by time" in log.meta.warnings[0]
    assert len(log[S.POSITION_NED]) == 2 and "position_ned: 1 rows with empty/NaN cells dropped" in log.meta.warnings
    p = _foreign(tmp_path, ["1000;1;2;3;0;0;0;0;0;0;1;16800", "nan;1;2;3;0;0;0;0;0;0;1;16800"])
    with pytest.raises(LogFormatError, match=r"column 'time_ms' line 4: time is empty or not finite"):
        read_csv_log(p, mapping=MAPPING)


# --- the real ACSL X8 log ---------------------------------------------------------------------------------------

def test_acsl_log_without_mapping_names_the_bundled_one():
    with pytest.raises(LogFormatError, match=r"log_20240613_115633\.log: not a canonical px4mix CSV .*mapping='acsl'"):
        read_log(acsl_path())


def test_acsl_log_signals_and_time(acsl):
    m = acsl.meta
    assert m.source_format == "csv" and m.vehicle_type == "multicopter" and m.rotor_count == 8
    assert acsl.duration_s == pytest.approx(32.590292)  # Current time 0.053808 .. 32.6441 s
    assert m.start_time_utc_s == pytest.approx(1718294193.138008)  # 2024-06-13 15:56:33 UTC
    assert len(acsl[S.POSITION_NED]) == 3261 and acsl[S.POSITION_NED].rate_hz == pytest.approx(100.0, rel=1e-6)
    assert acsl[S.MOTOR_THRUST_SETPOINT].values.shape == (3261, 8) and acsl[S.MOTOR_OUTPUT].values.shape == (3261, 8)
    assert acsl.meta.warnings == []
    armed = acsl[S.ARMED].values[:, 0]  # U1 > 0: the controller runs from 9.95 s to the end of the log
    assert np.array_equal(np.unique(armed), [0.0, 1.0]) and np.all(np.diff(armed) >= 0)
    assert acsl[S.ARMED].t_s[np.argmax(armed)] == pytest.approx(9.950292, abs=1e-6)
    eul = acsl[S.EULER].values
    assert np.abs(wrap_pi(euler_from_quat(acsl[S.ATTITUDE_Q].values) - eul)).max() < 3e-3  # logged q vs Roll/Pitch/Yaw
    # hovering near the 1 m reference: NED z about -1 (z down), as the reference trajectory says
    hover = (acsl[S.POSITION_NED].t_s > 15) & (acsl[S.POSITION_NED].t_s < 17)
    assert acsl[S.POSITION_NED].values[hover, 2].mean() == pytest.approx(-1.09, abs=0.01)
    assert m.extra["csv"]["User-defined position z [m]"][hover].mean() == pytest.approx(-1.0, abs=1e-3)


def test_acsl_frames_thrust_direction_matches_measured_acceleration(acsl):
    """R(q) (0, 0, fz) / m + g z_NED must track d(velocity)/dt if position is NED and attitude FRD->NED."""
    from scipy.signal import savgol_filter

    t = acsl[S.VELOCITY_NED].t_s
    fz = acsl[S.WRENCH_SETPOINT].values[:, 0]
    hover = (t > 15) & (t < 17)
    mass_kg = -fz[hover].mean() / GRAVITY_MPS2
    assert mass_kg == pytest.approx(2.73, abs=0.02)  # U1 = 26.77 N at hover
    f_body = np.zeros((t.size, 3))
    f_body[:, 2] = fz
    pred = rotate_frd_to_ned(acsl[S.ATTITUDE_Q].values, f_body) / mass_kg + [0, 0, GRAVITY_MPS2]
    meas = savgol_filter(acsl[S.VELOCITY_NED].values, 41, 2, deriv=1, delta=0.01, axis=0)
    fly = (t > 11) & (t < 31)
    corr = [np.corrcoef(pred[fly, k], meas[fly, k])[0, 1] for k in range(3)]
    assert corr[0] > 0.9 and corr[1] > 0.85 and corr[2] > 0.4
    # velocity is the derivative of position (same world frame)
    dp = savgol_filter(acsl[S.POSITION_NED].values, 21, 2, deriv=1, delta=0.01, axis=0)
    assert min(np.corrcoef(dp[fly, k], acsl[S.VELOCITY_NED].values[fly, k])[0, 1] for k in range(3)) > 0.97


def test_acsl_x8_allocation_recovered(acsl):
    """Least squares T = A u with u = (U1, U2, U3, U4): the flight stack's 8x4 allocation, exact to print precision."""
    w = acsl[S.WRENCH_SETPOINT].values
    T = acsl[S.MOTOR_THRUST_SETPOINT].values
    fly = -w[:, 0] > 1.0
    assert fly.sum() == 2265
    u = w[fly] * [-1, 1, 1, 1]  # back to (U1, U2, U3, U4)
    A, *_ = np.linalg.lstsq(u, T[fly], rcond=None)
    A = A.T  # (8 motors, 4 inputs)
    rms = np.sqrt(np.mean((u @ A.T - T[fly]) ** 2))
    assert rms < 1e-5  # N: the log prints 6 significant digits (3.27716 N -> 5e-6 N)
    assert np.abs(T[fly].sum(axis=1) - u[:, 0]).max() < 1e-4  # sum of motor thrusts = U1
    assert np.allclose(A[:, 0], 1 / 8, atol=1e-6)
    roll, pitch, yaw = A[:, 1], A[:, 2], A[:, 3]
    assert np.allclose(np.abs(roll), 1.15372, atol=1e-4) and np.allclose(np.abs(pitch), 1.41841, atol=1e-4)
    assert np.allclose(np.abs(yaw), 12.5, atol=1e-3)
    # geometry in FRD (thrust along -z): Mx = -sum y_i T_i, My = sum x_i T_i, Mz = sum km_i T_i, A = pinv(B)
    y_m, x_m, km_m = -roll / (8 * roll**2), pitch / (8 * pitch**2), yaw / (8 * yaw**2)
    assert np.allclose(np.abs(y_m), 0.10834, atol=1e-4) and np.allclose(np.abs(x_m), 0.08813, atol=1e-4)
    assert np.allclose(np.abs(km_m), 0.01, atol=1e-5)
    quadrant = list(zip(np.sign(x_m).astype(int), np.sign(y_m).astype(int)))
    assert quadrant == [(1, 1), (1, -1), (-1, -1), (-1, 1), (1, -1), (1, 1), (-1, 1), (-1, -1)]
    for q in set(quadrant):  # coaxial X8: two motors per arm, spinning opposite ways
        pair = [i for i in range(8) if quadrant[i] == q]
        assert len(pair) == 2 and np.sign(km_m[pair[0]]) == -np.sign(km_m[pair[1]])
    # the normalised motor command is a concave function of commanded thrust (inverse thrust curve)
    c = np.polyfit(T[fly].ravel(), acsl[S.MOTOR_OUTPUT].values[fly].ravel(), 2)
    assert c[0] < 0 and c[1] > 0


from hypothesis import given, settings, strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402

_finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e300, max_value=1e300)


@settings(max_examples=30, deadline=None)
@given(t=arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 1e6), unique=True),
       data=st.data(), n_motors=st.integers(1, 12))
def test_canonical_csv_round_trip_property(tmp_path_factory, t, data, n_motors):
    """Any sample times and any finite values come back bit-identical through convert -> read_csv_log."""
    t = np.sort(t)
    log = FlightLog({}, LogMetadata(path="prop", source_format="synthetic"))
    pos = data.draw(arrays(np.float64, (t.size, 3), elements=_finite))
    mot = data.draw(arrays(np.float64, (t.size, n_motors), elements=st.floats(0, 1)))
    every = data.draw(st.integers(1, 3))
    log.add(Signal.make(S.POSITION_NED, t, pos, "p"))
    log.add(Signal.make(S.MOTOR_OUTPUT, t[::every], mot[::every], "m"))
    out = tmp_path_factory.mktemp("csv") / "p.csv"
    convert_log(log, out, to="csv")
    back = read_csv_log(out)
    for name in (S.POSITION_NED, S.MOTOR_OUTPUT):
        assert np.array_equal(back[name].t_s, log[name].t_s) and np.array_equal(back[name].values, log[name].values)


# --- fuzz: bytes spliced into a canonical CSV and the ACSL text log, then cut anywhere -------------------------

_junk = st.binary(min_size=1, max_size=120) | st.sampled_from([b",", b"\n", b",,,\n", b"nan", b"inf", b"-", b"\r",
                                                              b'"', b"1e999", b"\xef\xbb\xbf", b"\x00"])


class _Bytes(bytes):
    def __repr__(self) -> str:  # hypothesis prints fixtures in a falsifying example
        return f"<{len(self)} bytes>"


@pytest.fixture(scope="module")
def canonical_csv_bytes(tmp_path_factory) -> bytes:
    log = _synthetic()
    log.signals = {k: v.window(0.0, 0.8) for k, v in log.signals.items()}
    out = tmp_path_factory.mktemp("csv_base") / "base.csv"
    convert_log(log, out, to="csv")
    return _Bytes(out.read_bytes())


def _read_damaged(p: Path, mapping=None):
    """The log, or None after checking the error is a one-line px4mix error naming the file. A damaged header
    that loses a mapped column is a ConfigError (the mapping does not fit this file), naming both."""
    from px4mix.errors import InsufficientDataError

    try:
        return read_csv_log(p, mapping=mapping)
    except (LogFormatError, InsufficientDataError, ConfigError) as e:
        assert p.name in str(e) and "\n" not in str(e), str(e)
        return None


def _damage(data: bytes, draw, junk: bytes) -> bytes:
    at = draw(st.integers(0, len(data)), label="at")
    cut = draw(st.integers(1, len(data) + len(junk)), label="cut")
    return (data[:at] + junk + data[at:])[:cut]


@settings(max_examples=30, deadline=None)
@given(data=st.data(), junk=_junk)
def test_damaged_canonical_csv_never_breaks_the_reader(tmp_path_factory, canonical_csv_bytes, data, junk):
    p = tmp_path_factory.mktemp("csv_fuzz") / "damaged.csv"
    p.write_bytes(_damage(canonical_csv_bytes, data.draw, junk))
    log = _read_damaged(p)
    if log is not None:
        assert all(np.all(np.diff(s.t_s) >= 0) and len(s) <= 400 for s in log.signals.values())


@settings(max_examples=30, deadline=None)
@given(data=st.data(), junk=_junk)
def test_damaged_acsl_log_never_breaks_the_mapped_reader(tmp_path_factory, data, junk):
    head = _Bytes(b"".join(acsl_path().read_bytes().splitlines(keepends=True)[:60]))
    p = tmp_path_factory.mktemp("acsl_fuzz") / "damaged.log"
    p.write_bytes(_damage(head, data.draw, junk))
    log = _read_damaged(p, mapping="acsl")
    if log is not None:
        assert all(np.all(np.diff(s.t_s) >= 0) for s in log.signals.values())
