"""A FlightLog with known values -> write_tlog -> read_tlog gives the same signals within MAVLink quantisation."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest

from px4mix.flightlog import FlightLog, LogMessage, LogMetadata, Signal, SignalName as S, interpolate_signal
from px4mix.frames import quat_from_euler
from px4mix.logs import read_log
from px4mix.logs.tlog.reader import read_tlog
from px4mix.logs.tlog.writer import TlogWriter, write_tlog
from px4mix.logs.tlog.framing import dialect_module

F32 = 2.0**-24  # float32 relative rounding (round to nearest)


def synthetic_log() -> FlightLog:
    t = np.round(np.arange(0.0, 20.0, 0.02), 6)
    eul = np.stack([0.2 * np.sin(t), 0.1 * np.cos(0.5 * t), 2.8 * np.sin(0.1 * t)], axis=1)
    pos = np.stack([3 * np.sin(0.3 * t), 2 * np.cos(0.3 * t), -5 - np.sin(t)], axis=1)
    t4 = t[::2]
    u = 0.4 + 0.3 * np.sin(np.outer(t4, [1.0, 2.0, 3.0, 4.0]))
    tb = np.arange(0.0, 20.0, 0.5)
    meta = LogMetadata(path="synthetic", source_format="synthetic", autopilot="px4", vehicle_type="multicopter",
                       rotor_count=4, params={"PWM_MAIN_MIN": 1100.0, "PWM_MAIN_MAX": 1900.0, "CA_ROTOR_COUNT": 4.0,
                                              "SIH_MASS": 1.25, "MPC_THR_HOVER": 0.42, "MAV_SYS_ID": 1.0})
    meta.messages.append(LogMessage(1.5, "warning", "Dangerous battery level!"))
    log = FlightLog({}, meta)
    for name, tt, v in [
        (S.EULER, t, eul), (S.ATTITUDE_Q, t, quat_from_euler(eul)), (S.ANGULAR_VELOCITY, t, np.gradient(eul, t, axis=0)),
        (S.POSITION_NED, t, pos), (S.VELOCITY_NED, t, np.gradient(pos, t, axis=0)),
        (S.SPECIFIC_FORCE, t4, np.stack([0.1 * np.sin(t4), 0.2 + 0 * t4, -9.8 + np.cos(t4)], axis=1)),
        (S.MOTOR_OUTPUT, t4, u), (S.MOTOR_DEMAND, t4, u**2),
        (S.BATTERY_VOLTAGE, tb, 16.5 - 0.05 * tb), (S.BATTERY_CURRENT, tb, 10 + 0.3 * tb),
        (S.ARMED, [0.0, 2.0, 18.5], [0, 1, 0]), (S.LANDED, [0.0, 4.0, 17.0], [1, 0, 1]),
        (S.DISTANCE_TO_GROUND, t4, 5 + np.sin(t4)),
        (S.ESC_RPM, t4, 5000 + 1000 * u), (S.ESC_VOLTAGE, t4, np.full((t4.size, 4), 16.4)),
        (S.ESC_CURRENT, t4, 8 * u),
        (S.THRUST_SETPOINT, t4, np.stack([0 * t4, 0 * t4, -0.5 - 0.1 * np.sin(t4)], axis=1)),
    ]:
        log.add(Signal.make(name, tt, v, "synthetic"))
    return log


@pytest.fixture(scope="module")
def original() -> FlightLog:
    return synthetic_log()


@pytest.fixture(scope="module", params=[True, False], ids=["mavlink2", "mavlink1"])
def roundtrip(request, original, tmp_path_factory):
    path = tmp_path_factory.mktemp("rt") / "synthetic.tlog"
    counts = write_tlog(path, original, mavlink2=request.param)
    return request.param, counts, read_tlog(path), path


FLOAT32_SIGNALS = [S.EULER, S.ANGULAR_VELOCITY, S.ATTITUDE_Q, S.POSITION_NED, S.VELOCITY_NED, S.SPECIFIC_FORCE]


@pytest.mark.parametrize("name", FLOAT32_SIGNALS, ids=lambda n: n.value)
def test_float32_fields_round_trip_to_float32_rounding(roundtrip, original, name):
    _, _, back, _ = roundtrip
    a, b = original[name], back[name]
    assert len(a) == len(b)
    assert np.max(np.abs(a.t_s - b.t_s)) <= 1e-6  # 1 us timestamp resolution
    assert np.all(np.abs(a.values - b.values) <= np.abs(a.values) * F32 + 1e-300)


def test_pwm_quantisation_is_half_a_microsecond_of_the_param_range(roundtrip, original):
    _, _, back, _ = roundtrip
    a, b = original[S.MOTOR_OUTPUT], back[S.MOTOR_OUTPUT]
    err = np.abs(a.values - b.values)
    assert err.max() <= 0.5 / 800 + 1e-12  # PWM_MAIN_MIN/MAX 1100-1900 us read back from PARAM_VALUE
    assert err.max() > 0.1 / 800  # really quantised: a writer ignoring the range would differ
    assert any("PWM_MAIN_MIN/PWM_MAIN_MAX (1100-1900 us)" in a for a in back.meta.assumptions)


def test_battery_quantisation_mv_and_ca(roundtrip, original):
    _, _, back, _ = roundtrip
    assert np.max(np.abs(back[S.BATTERY_VOLTAGE].values - original[S.BATTERY_VOLTAGE].values)) <= 0.5e-3
    assert np.max(np.abs(back[S.BATTERY_CURRENT].values - original[S.BATTERY_CURRENT].values)) <= 5e-3
    assert "BATTERY_STATUS" in back[S.BATTERY_VOLTAGE].source


def test_states_params_and_metadata(roundtrip, original):
    v2, counts, back, _ = roundtrip
    for name in (S.ARMED, S.LANDED):
        o = original[name]
        v, _ = interpolate_signal(back[name].t_s, back[name].values, o.t_s, "previous", np.inf)
        assert np.array_equal(v, o.values)
    assert np.array_equal(back[S.IN_AIR].values[:, 0], 1 - back[S.LANDED].values[:, 0])
    assert counts["HEARTBEAT"] == 21  # 1 Hz over 0..20 s (the armed times 2.0 and 18.5 add 1 new time)
    assert back.meta.autopilot == "px4" and back.meta.vehicle_type == "multicopter" and back.meta.rotor_count == 4
    # int-valued params travel bytewise (PX4) and come back exact; floats to float32
    assert back.meta.params["CA_ROTOR_COUNT"] == 4.0 and back.meta.params["PWM_MAIN_MIN"] == 1100.0
    assert back.meta.params["MPC_THR_HOVER"] == pytest.approx(0.42, rel=F32)
    assert back.meta.messages == [LogMessage(1.5, "warning", "Dangerous battery level!")]
    assert back.meta.extra["mavlink_versions"]["v2" if v2 else "v1"] == sum(counts.values())
    assert back.meta.corruption == [] and back.meta.extra["packets_lost"] == 0


def test_distance_sensor_and_attitude_target(roundtrip, original):
    _, counts, back, _ = roundtrip
    d = np.abs(back[S.DISTANCE_TO_GROUND].values - original[S.DISTANCE_TO_GROUND].values)
    assert d.max() <= 0.005 + 1e-12  # whole centimetres
    thr, o = back[S.THRUST_SETPOINT].values, original[S.THRUST_SETPOINT].values
    assert np.all(thr[:, :2] == 0) and np.all(np.abs(thr[:, 2] - o[:, 2]) <= np.abs(o[:, 2]) * F32)
    assert counts["DISTANCE_SENSOR"] == counts["ATTITUDE_TARGET"] == 500


def test_esc_telemetry_round_trip_mavlink2(roundtrip, original):
    v2, counts, back, _ = roundtrip
    if not v2:
        assert not back.has(S.ESC_RPM)  # ESC_TELEMETRY_1_TO_4 is message id 11030
        return
    assert np.max(np.abs(back[S.ESC_RPM].values - original[S.ESC_RPM].values)) <= 0.5
    assert np.max(np.abs(back[S.ESC_VOLTAGE].values - 16.4)) <= 0.005 + 1e-12  # cV
    assert np.max(np.abs(back[S.ESC_CURRENT].values - original[S.ESC_CURRENT].values)) <= 0.005 + 1e-12  # cA


def test_motor_demand_needs_mavlink2(roundtrip, original):
    v2, counts, back, _ = roundtrip
    if v2:
        err = np.abs(back[S.MOTOR_DEMAND].values - original[S.MOTOR_DEMAND].values)
        assert err.max() <= original[S.MOTOR_DEMAND].values.max() * F32
    else:
        assert "ACTUATOR_OUTPUT_STATUS" not in counts and not back.has(S.MOTOR_DEMAND)


def test_global_position_int_fallback_about_first_fix(roundtrip, original):
    _, _, _, path = roundtrip
    back = read_tlog(path, ignore_messages=("LOCAL_POSITION_NED",))
    p0 = original[S.POSITION_NED].values
    p = back[S.POSITION_NED].values
    d = np.abs(p - (p0 - p0[0]))
    # lat/lon 1e-7 deg (1.1 cm north; both the fix and the origin are rounded), alt 1 mm
    assert d[:, 0].max() <= 1.2e-2 and d[:, 1].max() <= 1.2e-2 and d[:, 2].max() <= 1.0e-3
    assert np.max(np.abs(back[S.VELOCITY_NED].values - original[S.VELOCITY_NED].values)) <= 5e-3  # cm/s
    assert any("GLOBAL_POSITION_INT projected" in a for a in back.meta.assumptions)


def test_read_log_detects_written_tlog(roundtrip):
    _, _, _, path = roundtrip
    assert read_log(path).meta.source_format == "tlog"


def test_writer_is_atomic_and_rejects_negative_time(tmp_path, original):
    target = tmp_path / "out.tlog"
    with pytest.raises(Exception, match="boom"):
        with TlogWriter.create(target) as w:
            w.write(dialect_module().MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), 0.0)
            raise RuntimeError("boom")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    w = TlogWriter(io.BytesIO())
    with pytest.raises(ValueError, match=">= 0 s"):
        w.write(dialect_module().MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), -0.5)
    with pytest.raises(ValueError, match="MAVLink 1"):
        TlogWriter(io.BytesIO(), mavlink2=False).write(
            dialect_module().MAVLink_actuator_output_status_message(0, 4, [0.0] * 32), 0.0)


def test_writer_sequence_numbers_per_sender():
    buf = io.BytesIO()
    w = TlogWriter(buf)
    hb = dialect_module().MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    for k in range(300):
        w.write(hb, k * 0.01)
    w.write(hb, 3.0, sysid=255, compid=190)
    data = buf.getvalue()
    seq = [data[i + 8 + 4] for i in range(0, 300 * (8 + 21), 8 + 21)]  # MAVLink 2 HEARTBEAT record = 8 + 21 bytes
    assert seq == [k % 256 for k in range(300)]
    assert data[300 * 29 + 8 + 4] == 0 and data[300 * 29 + 8 + 5] == 255  # the GCS link has its own counter


def test_real_px4_ulog_through_a_tlog_keeps_signals_and_segments(tmp_path):
    """sample_px4_events.ulg (PX4 SITL, takeoff and landing) -> write_tlog -> read_tlog."""
    from pathlib import Path

    ulg = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4" / "sample_px4_events.ulg"
    if not ulg.exists():
        pytest.skip(f"real logs not found at {ulg.parent}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ulog = read_log(ulg)
    counts = write_tlog(tmp_path / "px4.tlog", ulog)
    back = read_tlog(tmp_path / "px4.tlog")
    assert counts["PARAM_VALUE"] == len(ulog.meta.params) == 875
    assert all(back.meta.params[k] == np.float32(v) for k, v in ulog.meta.params.items())
    assert back.segments.armed == ulog.segments.armed and back.segments.in_air == ulog.segments.in_air
    assert back.segments.in_air_source == "land_detector"
    for name in (S.MOTOR_OUTPUT, S.MOTOR_DEMAND, S.SPECIFIC_FORCE):  # actuator_outputs are whole microseconds
        assert np.array_equal(back[name].values, ulog[name].values) and np.array_equal(back[name].t_s, ulog[name].t_s)
    q = ulog[S.ATTITUDE_Q]
    assert np.all(np.abs(back[S.ATTITUDE_Q].values - q.values) <= np.abs(q.values) * F32 + 1e-300)
    # rates ride in ATTITUDE: the 50 Hz rates interpolated onto the 20.8 Hz attitude times
    w, _ = interpolate_signal(ulog[S.ANGULAR_VELOCITY].t_s, ulog[S.ANGULAR_VELOCITY].values, q.t_s, "linear", np.inf)
    ok = np.isfinite(w).all(axis=1)
    assert np.allclose(back[S.ANGULAR_VELOCITY].values, w[ok], rtol=F32 * 2, atol=1e-12)
    assert np.max(np.abs(back[S.BATTERY_VOLTAGE].values - ulog[S.BATTERY_VOLTAGE].values)) <= 0.5e-3
    # local position rows that are NaN in every axis are not telemetry; the rest come back as float32
    p = ulog[S.POSITION_NED].values
    rows = np.isfinite(p).any(axis=1)
    assert len(back[S.POSITION_NED]) == rows.sum() == 308
    assert np.allclose(back[S.POSITION_NED].values, p[rows], rtol=F32, atol=0, equal_nan=True)
    assert ulog[S.ARMED].t_s[0] < 0 and back[S.ARMED].t_s[0] == 0.0  # the pre-start state moved to t = 0
    tsp = ulog[S.THRUST_SETPOINT]  # a multicopter: x = y = 0, so |thrust| carries it all
    assert np.all(tsp.values[:, :2] == 0) and np.allclose(back[S.THRUST_SETPOINT].values, tsp.values, rtol=F32, atol=0)
    dist = ulog[S.DISTANCE_TO_GROUND]
    assert np.max(np.abs(back[S.DISTANCE_TO_GROUND].values - dist.values)) <= 0.005 + 1e-9


# --- fuzz: a tlog of every mapped message type, junk spliced in and the file cut anywhere ----------------------

from hypothesis import given, settings, strategies as st  # noqa: E402


class _Base(tuple):
    def __repr__(self) -> str:  # hypothesis prints fixtures in a falsifying example: keep that readable
        return f"<fuzz base: {len(self[0])} bytes>"


@pytest.fixture(scope="module")
def fuzz_base(tmp_path_factory):
    """A 4 s window of the synthetic log as MAVLink 2 (so ~40 kB), and what it reads as undamaged."""
    short = synthetic_log()
    short.signals = {k: v.window(0.0, 4.0) for k, v in short.signals.items()}
    path = tmp_path_factory.mktemp("fuzz") / "base.tlog"
    write_tlog(path, short)
    return _Base((path.read_bytes(), read_tlog(path)))


def _foreign_records() -> list[bytes]:
    """Valid tlog records from a ground station (sysid 255) and a radio: they must never add vehicle samples."""
    M = dialect_module()
    buf = io.BytesIO()
    w = TlogWriter(buf)
    sizes = []
    for msg, sysid, compid in [(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 255, 190),
                               (M.MAVLink_attitude_message(5, 1.0, 1.0, 1.0, 0, 0, 0), 255, 190),
                               (M.MAVLink_radio_status_message(200, 190, 50, 40, 30, 0, 0), 51, 68)]:
        sizes.append(w.write(msg, 1.0, sysid=sysid, compid=compid))
    data, out, o = buf.getvalue(), [], 0
    for n in sizes:
        out.append(data[o : o + n])
        o += n
    return out


_tlog_junk = (st.binary(min_size=1, max_size=300)
              | st.builds(lambda ts, stx, body: ts + bytes([stx]) + body, st.binary(min_size=8, max_size=8),
                          st.sampled_from([0xFD, 0xFE]), st.binary(max_size=60))  # a record header, a bad packet
              | st.sampled_from(_foreign_records()))


@settings(max_examples=25, deadline=None)
@given(data=st.data(), junk=_tlog_junk)
def test_damaged_tlog_never_breaks_the_reader(tmp_path_factory, fuzz_base, data, junk):
    """Either a one-line px4mix error naming the file (LogFormatError; InsufficientDataError when no vehicle
    message survived the cut), or a read whose damage reports give byte offsets and whose signals have no more
    samples than the undamaged read (CRC-checked framing: junk never becomes a message)."""
    from px4mix.errors import InsufficientDataError, LogFormatError

    base, clean = fuzz_base
    at = data.draw(st.integers(0, len(base)), label="at")
    cut = data.draw(st.integers(1, len(base) + len(junk)), label="cut")
    p = tmp_path_factory.mktemp("tlog_fuzz") / "damaged.tlog"
    p.write_bytes((base[:at] + junk + base[at:])[:cut])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            log = read_tlog(p)
        except (LogFormatError, InsufficientDataError) as e:
            assert "damaged.tlog" in str(e) and "\n" not in str(e)
            return
    assert all("byte offset" in c for c in log.meta.corruption)
    for name, s in log.signals.items():
        assert np.all(np.diff(s.t_s) >= 0)
        if clean.has(name):
            assert len(s) <= len(clean[name]), name
