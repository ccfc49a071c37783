"""FlightLog -> write_px4_ulog -> pyulog (and px4mix's own reader when present): every mapped field checked
against the canonical values it came from, within float32 quantisation."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from pyulog import ULog

from px4mix.errors import ConfigError
from px4mix.flightlog import Dropout, FlightLog, LogMessage, LogMetadata, Signal, SignalName as S
from px4mix.frames import geodetic_to_local_ned, quat_from_euler
from px4mix.logs.px4.formats import PX4_FORMATS, PX4_TOPIC_FORMATS
from px4mix.logs.px4.ulog_writer import DEFAULT_HOME_LLA, DEFAULT_START_US, px4_param_value, write_px4_ulog
from px4mix.logs.ulog.reader import read_ulog
from px4mix.vehicle import preset

F32 = np.float32
DURATION_S = 6.0
FAST_HZ, SLOW_HZ = 250.0, 50.0


def synthetic_log(n_motors: int = 4) -> FlightLog:
    rng = np.random.default_rng(7)
    tf = np.arange(0, DURATION_S, 1 / FAST_HZ)
    ts = np.arange(0, DURATION_S, 1 / SLOW_HZ)
    sig = {}

    def add(name, t, v):
        sig[name] = Signal.make(name, t, v, "synthetic")

    add(S.POSITION_NED, ts, np.c_[3 * np.sin(ts), 2 * np.cos(ts), -2 - 0.1 * ts])
    add(S.VELOCITY_NED, ts, np.c_[3 * np.cos(ts), -2 * np.sin(ts), -0.1 + 0 * ts])
    add(S.ACCELERATION_NED, ts, np.c_[-3 * np.sin(ts), -2 * np.cos(ts), 0 * ts])
    add(S.ATTITUDE_Q, tf, quat_from_euler(np.c_[0.1 * np.sin(tf), 0.05 * np.cos(tf), 0.5 * tf - 1.0]))
    add(S.ANGULAR_VELOCITY, tf, rng.normal(size=(tf.size, 3)))
    add(S.ANGULAR_ACCELERATION, tf, rng.normal(size=(tf.size, 3)))
    add(S.SPECIFIC_FORCE, tf, np.c_[rng.normal(size=(tf.size, 2)), -9.8 + rng.normal(size=tf.size)])
    add(S.THRUST_SETPOINT, ts, np.c_[0 * ts, 0 * ts, -0.5 + 0.01 * np.sin(ts)])
    add(S.TORQUE_SETPOINT, ts, rng.normal(scale=0.01, size=(ts.size, 3)))
    add(S.MOTOR_DEMAND, ts, 0.4 + 0.2 * rng.random((ts.size, n_motors)))
    add(S.MOTOR_OUTPUT, ts, 0.45 + 0.2 * rng.random((ts.size, n_motors)))
    add(S.BATTERY_VOLTAGE, ts, 16.4 - 0.05 * ts)
    add(S.BATTERY_CURRENT, ts, 10 + np.sin(ts))
    add(S.BATTERY_SCALE, ts, 1.0 + 0.01 * ts)
    add(S.ESC_RPM, ts, 5000 + 1000 * rng.random((ts.size, n_motors)))
    add(S.ESC_VOLTAGE, ts, 16.0 + rng.random((ts.size, n_motors)))
    add(S.ESC_CURRENT, ts, 2.5 + rng.random((ts.size, n_motors)))
    t_land = np.array([0.0, 1.0, 2.0, 5.0])
    add(S.LANDED, t_land, [1, 0, 0, 1])
    add(S.IN_AIR, t_land, [0, 1, 1, 0])
    add(S.ARMED, np.array([0.0, 0.5, 3.0, 5.5]), [0, 1, 1, 0])
    add(S.DISTANCE_TO_GROUND, ts, 2 + 0.1 * ts)
    meta = LogMetadata(path="synthetic", source_format="sim", autopilot="px4", rotor_count=n_motors,
                       messages=[LogMessage(1.0, "INFO", "Takeoff detected"), LogMessage(4.0, "WARNING", "Low battery")],
                       dropouts=[Dropout(3.0, 0.05)])
    return FlightLog(sig, meta)


PARAMS = dict(preset("sih_quadx").params)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    log = synthetic_log()
    path = tmp_path_factory.mktemp("px4") / "flight.ulg"
    write_px4_ulog(path, log, PARAMS, messages=[(4.5, "ERROR", "extra message")])
    u = ULog(str(path))
    assert not u.file_corruption
    return log, u, path


def topic(u: ULog, name: str, instance: int = 0) -> dict:
    return u.get_dataset(name, instance).data


def cols(d: dict, field: str, n: int) -> np.ndarray:
    return np.column_stack([d[f"{field}[{i}]"] for i in range(n)])


def us(t_s) -> np.ndarray:
    return (DEFAULT_START_US + np.rint(np.asarray(t_s) * 1e6)).astype(np.uint64)


def test_every_px4_topic_present_with_timestamps_of_its_signal(written):
    log, u, _ = written
    names = {d.name for d in u.data_list}
    assert names == set(PX4_TOPIC_FORMATS)
    for name, sname in [("vehicle_attitude", S.ATTITUDE_Q), ("vehicle_local_position", S.POSITION_NED),
                        ("actuator_motors", S.MOTOR_DEMAND), ("vehicle_status", S.ARMED),
                        ("vehicle_land_detected", S.LANDED), ("esc_status", S.ESC_RPM)]:
        d = topic(u, name)
        np.testing.assert_array_equal(d["timestamp"], us(log[sname].t_s), err_msg=name)
        if "timestamp_sample" in d:
            np.testing.assert_array_equal(d["timestamp_sample"], d["timestamp"])
    assert u.start_timestamp == DEFAULT_START_US


def test_kinematics_attitude_rates(written):
    log, u, _ = written
    lp = topic(u, "vehicle_local_position")
    np.testing.assert_array_equal(np.c_[lp["x"], lp["y"], lp["z"]], F32(log[S.POSITION_NED].values))
    np.testing.assert_array_equal(np.c_[lp["vx"], lp["vy"], lp["vz"]], F32(log[S.VELOCITY_NED].values))
    np.testing.assert_array_equal(np.c_[lp["ax"], lp["ay"], lp["az"]], F32(log[S.ACCELERATION_NED].values))
    np.testing.assert_array_equal(lp["dist_bottom"], F32(log[S.DISTANCE_TO_GROUND].values[:, 0]))
    assert lp["dist_bottom_valid"].all() and lp["xy_valid"].all() and lp["v_z_valid"].all()
    # heading is the yaw of the attitude at the position times (50 Hz times are a subset of the 250 Hz ones)
    yaw = 0.5 * log[S.POSITION_NED].t_s - 1.0
    np.testing.assert_allclose(lp["heading"], yaw, atol=2e-6)
    assert lp["ref_lat"][0] == DEFAULT_HOME_LLA[0] and lp["ref_lon"][0] == DEFAULT_HOME_LLA[1]
    gp = topic(u, "vehicle_global_position")
    ned = geodetic_to_local_ned(gp["lat"], gp["lon"], gp["alt"].astype(float), *DEFAULT_HOME_LLA)
    np.testing.assert_allclose(ned, log[S.POSITION_NED].values, atol=1e-4)  # float32 altitude near 488 m

    att = topic(u, "vehicle_attitude")
    np.testing.assert_array_equal(cols(att, "q", 4), F32(log[S.ATTITUDE_Q].values))
    av = topic(u, "vehicle_angular_velocity")
    np.testing.assert_array_equal(cols(av, "xyz", 3), F32(log[S.ANGULAR_VELOCITY].values))
    np.testing.assert_array_equal(cols(av, "xyz_derivative", 3), F32(log[S.ANGULAR_ACCELERATION].values))
    va = topic(u, "vehicle_acceleration")
    np.testing.assert_array_equal(cols(va, "xyz", 3), F32(log[S.SPECIFIC_FORCE].values))
    sc = topic(u, "sensor_combined")
    np.testing.assert_array_equal(cols(sc, "gyro_rad", 3), F32(log[S.ANGULAR_VELOCITY].values))
    np.testing.assert_array_equal(cols(sc, "accelerometer_m_s2", 3), F32(log[S.SPECIFIC_FORCE].values))
    assert np.all(sc["gyro_integral_dt"] == 4000) and np.all(sc["accelerometer_timestamp_relative"] == 0)


def test_setpoints_motors_outputs_and_pwm_params(written):
    log, u, _ = written
    for name, sname in (("vehicle_thrust_setpoint", S.THRUST_SETPOINT), ("vehicle_torque_setpoint", S.TORQUE_SETPOINT)):
        np.testing.assert_array_equal(cols(topic(u, name), "xyz", 3), F32(log[sname].values))
    am = cols(topic(u, "actuator_motors"), "control", 12)
    np.testing.assert_array_equal(am[:, :4], F32(log[S.MOTOR_DEMAND].values))
    assert np.isnan(am[:, 4:]).all()  # unused motors are NaN, as PX4 logs them
    ao = topic(u, "actuator_outputs")
    out = cols(ao, "output", 16)
    np.testing.assert_array_equal(out[:, :4], F32(1000 + 1000 * log[S.MOTOR_OUTPUT].values))
    assert np.all(out[:, 4:] == 0) and np.all(ao["noutputs"] == 4)
    p = u.initial_parameters
    for i in range(1, 5):
        assert (p[f"PWM_MAIN_FUNC{i}"], p[f"PWM_MAIN_MIN{i}"], p[f"PWM_MAIN_MAX{i}"]) == (100 + i, 1000, 2000)
        assert isinstance(p[f"PWM_MAIN_FUNC{i}"], int)
    assert "PWM_MAIN_FUNC5" not in p


def test_battery_esc_land_detector_status(written):
    log, u, _ = written
    b = topic(u, "battery_status")
    t = log[S.BATTERY_VOLTAGE].t_s
    np.testing.assert_array_equal(b["voltage_v"], F32(16.4 - 0.05 * t))
    np.testing.assert_array_equal(b["current_a"], F32(10 + np.sin(t)))
    np.testing.assert_array_equal(b["scale"], F32(1.0 + 0.01 * t))
    # discharged charge: the integral of 10 + sin t is 10 t + 1 - cos t (A s) -> mAh
    np.testing.assert_allclose(b["discharged_mah"], (10 * t + 1 - np.cos(t)) / 3.6, rtol=1e-4, atol=1e-4)
    # remaining: PX4's load-compensated cell voltage, linear between BAT1_V_EMPTY and BAT1_V_CHARGED
    v_cell = (16.4 - 0.05 * t) / 4 + 0.005 * (10 + np.sin(t))
    np.testing.assert_allclose(b["remaining"], np.clip((v_cell - 3.6) / (4.05 - 3.6), 0, 1), atol=1e-6)
    assert np.all(b["cell_count"] == 4) and np.all(b["connected"] == 1)

    e = topic(u, "esc_status")
    assert np.all(e["esc_count"] == 4) and np.all(e["esc_online_flags"] == 0b1111)
    rpm = np.column_stack([e[f"esc[{i}].esc_rpm"] for i in range(4)])
    np.testing.assert_array_equal(rpm, np.rint(log[S.ESC_RPM].values).astype(np.int32))
    for i in range(4):
        np.testing.assert_array_equal(e[f"esc[{i}].esc_voltage"], F32(log[S.ESC_VOLTAGE].values[:, i]))
        np.testing.assert_array_equal(e[f"esc[{i}].esc_current"], F32(log[S.ESC_CURRENT].values[:, i]))
        assert np.all(e[f"esc[{i}].actuator_function"] == 101 + i)
    assert np.all(e["esc[4].esc_rpm"] == 0)
    # ESCs count as armed only while the vehicle is (armed 0.5 .. 5.5 s)
    armed_now = (log[S.ESC_RPM].t_s >= 0.5) & (log[S.ESC_RPM].t_s < 5.5)
    np.testing.assert_array_equal(e["esc_armed_flags"], np.where(armed_now, 15, 0))

    ld = topic(u, "vehicle_land_detected")
    np.testing.assert_array_equal(ld["landed"], [1, 0, 0, 1])
    np.testing.assert_array_equal(ld["maybe_landed"], [1, 0, 0, 1])
    vs = topic(u, "vehicle_status")
    np.testing.assert_array_equal(vs["arming_state"], [1, 2, 2, 1])  # ARMING_STATE_STANDBY / ARMED
    np.testing.assert_array_equal(vs["armed_time"], [0, *us([0.5, 0.5, 0.5])])
    np.testing.assert_array_equal(vs["takeoff_time"], [0, 0, *us([1.0, 1.0])])
    assert np.all(vs["vehicle_type"] == 1) and np.all(vs["system_type"] == 2) and not vs["is_vtol"].any()


def test_messages_dropouts_info_and_param_types(written):
    _, u, _ = written
    msgs = [(m.timestamp, m.log_level_str(), m.message) for m in u.logged_messages]
    assert msgs == [(us(1.0), "INFO", "Takeoff detected"), (us(4.0), "WARNING", "Low battery"),
                    (us(4.5), "ERROR", "extra message")]
    assert [d.duration for d in u.dropouts] == [50]
    assert u.dropouts[0].timestamp == us(3.0)  # the fast topics have a sample exactly at 3 s
    assert u.msg_info_dict["sys_name"] == "PX4" and u.msg_info_dict["ver_sw_release"] == 0x010F0000
    p = u.initial_parameters
    assert p["CA_ROTOR_COUNT"] == 4 and isinstance(p["CA_ROTOR_COUNT"], int)
    assert p["MC_AIRMODE"] == 0 and isinstance(p["MC_AIRMODE"], int)
    assert p["BAT1_N_CELLS"] == 4 and isinstance(p["BAT1_N_CELLS"], int)
    assert p["SIH_MASS"] == F32(PARAMS["SIH_MASS"]) and isinstance(p["SIH_MASS"], float)
    assert p["CA_ROTOR0_KM"] == F32(PARAMS["CA_ROTOR0_KM"])
    assert px4_param_value("MC_BAT_SCALE_EN", 1.0) == 1 and px4_param_value("THR_MDL_FAC", 1) == 1


def test_rates_hz_decimates_keeps_state_changes_and_omits(tmp_path):
    log = synthetic_log()
    path = tmp_path / "dec.ulg"
    write_px4_ulog(path, log, PARAMS, rates_hz={"actuator_motors": 10, "vehicle_attitude": 100,
                                                "vehicle_land_detected": 0.1, "esc_status": 0})
    u = ULog(str(path))
    am = topic(u, "actuator_motors")
    assert am["timestamp"].size == int(DURATION_S * 10)
    assert np.all(np.diff(am["timestamp"].astype(np.int64)) == 100_000)
    keep = np.arange(0, log[S.MOTOR_DEMAND].t_s.size, 5)
    np.testing.assert_array_equal(am["control[2]"], F32(log[S.MOTOR_DEMAND].values[keep, 2]))
    assert topic(u, "vehicle_attitude")["timestamp"].size == int(DURATION_S * 100)
    np.testing.assert_array_equal(topic(u, "vehicle_land_detected")["landed"], [1, 0, 1])  # every change kept
    assert "esc_status" not in {d.name for d in u.data_list}
    with pytest.raises(ConfigError, match="rates_hz: unknown topic 'vehicle_attitud'"):
        write_px4_ulog(tmp_path / "x.ulg", log, PARAMS, rates_hz={"vehicle_attitud": 10})
    with pytest.raises(ConfigError, match=r"rates_hz\[actuator_motors\]: rate must be >= 0"):
        write_px4_ulog(tmp_path / "x.ulg", log, PARAMS, rates_hz={"actuator_motors": -1})
    assert not (tmp_path / "x.ulg").exists()


def _with(log: FlightLog, name: S, t_s, values) -> FlightLog:
    s = log[name]
    sigs = dict(log.signals)
    sigs[name] = dataclasses.replace(s, t_s=np.asarray(t_s, float), values=np.asarray(values, float))
    return FlightLog(sigs, log.meta)


def test_bad_input_raises_config_error_and_leaves_no_file(tmp_path):
    log = synthetic_log()
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"old")
    att = log[S.ATTITUDE_Q]
    t_nan = att.t_s.copy()
    t_nan[10] = np.nan
    t_back = att.t_s.copy()
    t_back[20], t_back[21] = t_back[21], t_back[20]
    cases = [
        (_with(log, S.ATTITUDE_Q, t_nan, att.values), r"vehicle_attitude\.timestamp: signal attitude_q has a non-finite time at sample 10"),
        (_with(log, S.ATTITUDE_Q, t_back, att.values), r"vehicle_attitude\.timestamp: signal attitude_q time goes backwards at sample 21"),
        (_with(log, S.POSITION_NED, log[S.POSITION_NED].t_s, log[S.POSITION_NED].values[:, :2]),
         r"vehicle_local_position: signal position_ned has 2 columns, expected 3"),
        (synthetic_log(n_motors=13), r"actuator_motors\.control: 13 motors, PX4 logs at most 12"),
    ]
    for bad, match in cases:
        with pytest.raises(ConfigError, match=match):
            write_px4_ulog(path, bad, PARAMS)
    with pytest.raises(ConfigError, match="parameters give output 1 1100-2000 us, contradicting the recorder's "
                                          "pwm_min/pwm_max 1000-2000 us"):
        write_px4_ulog(path, log, {**PARAMS, "PWM_MAIN_MIN1": 1100}, pwm_min=1000, pwm_max=2000)
    with pytest.raises(ConfigError, match="parameter PWM_MAIN_FUNC2=201 contradicts the recorder's 102"):
        write_px4_ulog(path, log, {**PARAMS, "PWM_MAIN_FUNC2": 201})
    with pytest.raises(ConfigError, match="parameter CA_ROTOR_COUNT: PX4 stores it as int32 but the value is 4.5"):
        write_px4_ulog(path, log, {**PARAMS, "CA_ROTOR_COUNT": 4.5})
    with pytest.raises(ConfigError, match="pwm_min/pwm_max must be integers"):
        write_px4_ulog(path, log, PARAMS, pwm_min=2000, pwm_max=1000)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["flight.ulg"]


def test_formats_match_the_real_px4_log(shared_logs):
    """The layouts px4mix writes are byte-for-byte those a real PX4 (v1.15-dev SITL) logged."""
    u = ULog(str(shared_logs / "px4" / "sample_px4_events.ulg"), parse_header_only=True)
    for name, fmt in PX4_FORMATS.items():
        assert [tuple(f) for f in u.message_formats[name].fields] == [tuple(f) for f in fmt.fields], name


def test_full_flightlog_round_trip_through_px4mix_reader(written):
    log, _, path = written
    back = read_ulog(path)
    f32 = lambda v: np.asarray(v, dtype=np.float32).astype(np.float64)  # noqa: E731
    for name in (S.POSITION_NED, S.VELOCITY_NED, S.ACCELERATION_NED, S.ATTITUDE_Q, S.ANGULAR_VELOCITY,
                 S.ANGULAR_ACCELERATION, S.SPECIFIC_FORCE, S.THRUST_SETPOINT, S.TORQUE_SETPOINT, S.MOTOR_DEMAND,
                 S.MOTOR_OUTPUT, S.BATTERY_VOLTAGE, S.BATTERY_CURRENT, S.BATTERY_SCALE, S.ESC_VOLTAGE,
                 S.ESC_CURRENT, S.DISTANCE_TO_GROUND):
        a, b = log[name], back[name]
        np.testing.assert_allclose(b.t_s, a.t_s, rtol=0, atol=1e-6, err_msg=name.value)
        want = f32(a.values)
        if name == S.ATTITUDE_Q:
            want = want / np.linalg.norm(want, axis=1, keepdims=True)
        np.testing.assert_allclose(b.values, want, rtol=2e-6, atol=2e-6, err_msg=name.value)
    np.testing.assert_array_equal(back[S.ESC_RPM].values, np.rint(log[S.ESC_RPM].values))
    for name in (S.ARMED, S.LANDED, S.IN_AIR):
        np.testing.assert_array_equal(back[name].values, log[name].values, err_msg=name.value)
    assert back.meta.params["CA_ROTOR_COUNT"] == 4
    assert [m.text for m in back.meta.messages][:2] == ["Takeoff detected", "Low battery"]


def test_reader_writer_round_trip_is_idempotent(written, tmp_path):
    """read -> write -> read reproduces every signal exactly: the writer is the reader's inverse."""
    _, _, path = written
    first = read_ulog(path)
    again_path = tmp_path / "again.ulg"
    write_px4_ulog(again_path, first, first.meta.params)
    second = read_ulog(again_path)
    assert set(second.signals) == set(first.signals)
    for name, a in first.signals.items():
        b = second[name]
        np.testing.assert_array_equal(b.t_s, a.t_s, err_msg=name.value)
        np.testing.assert_allclose(b.values, a.values, rtol=1e-7, atol=1e-7, err_msg=name.value)
    assert [(m.t_s, m.level, m.text) for m in second.meta.messages] == [(m.t_s, m.level, m.text) for m in first.meta.messages]
    assert [(d.t_s, d.duration_s) for d in second.meta.dropouts] == [(d.t_s, d.duration_s) for d in first.meta.dropouts]


def test_motor_channels_and_pwm_ranges_follow_the_parameters(tmp_path):
    """Motors on outputs 5-8 by PWM_MAIN_FUNCn, per-channel ranges, and pre-1.13 global PWM_MAIN_MIN/MAX."""
    log = synthetic_log()
    cmd = log[S.MOTOR_OUTPUT].values
    funcs = {f"PWM_MAIN_FUNC{5 + i}": 101 + i for i in range(4)}
    path = tmp_path / "f.ulg"
    write_px4_ulog(path, log, {**PARAMS, **funcs, "PWM_MAIN_MIN6": 1100, "PWM_MAIN_MAX6": 1900})
    u = ULog(str(path))
    out = cols(topic(u, "actuator_outputs"), "output", 16)
    assert np.all(out[:, :4] == 0) and np.all(topic(u, "actuator_outputs")["noutputs"] == 8)
    np.testing.assert_array_equal(out[:, 4], F32(1000 + 1000 * cmd[:, 0]))
    np.testing.assert_array_equal(out[:, 5], F32(1100 + 800 * cmd[:, 1]))
    p = u.initial_parameters
    assert "PWM_MAIN_FUNC1" not in p and p["PWM_MAIN_FUNC5"] == 101
    assert (p["PWM_MAIN_MIN6"], p["PWM_MAIN_MAX6"], p["PWM_MAIN_MIN5"], p["PWM_MAIN_MAX5"]) == (1100, 1900, 1000, 2000)

    legacy = {**PARAMS, **{f"PWM_MAIN_MIN{i}": -1 for i in range(1, 9)}, **{f"PWM_MAIN_MAX{i}": -1 for i in range(1, 9)},
              "PWM_MAIN_MIN": 1230, "PWM_MAIN_MAX": 1950}
    write_px4_ulog(path, log, legacy)
    u = ULog(str(path))
    np.testing.assert_array_equal(cols(topic(u, "actuator_outputs"), "output", 4), F32(1230 + 720 * cmd))
    assert u.initial_parameters["PWM_MAIN_MIN1"] == -1  # unset per-channel values stay as given


def test_real_px4_log_survives_read_write_read(shared_logs, tmp_path):
    """A real PX4 SITL flight (pyulog's sample_px4_events.ulg): read, written by px4mix, read again; every signal
    identical in time and value (float32), including messages and the armed/in-air segments."""
    first = read_ulog(shared_logs / "px4" / "sample_px4_events.ulg")
    path = tmp_path / "rewritten.ulg"
    write_px4_ulog(path, first, first.meta.params)
    second = read_ulog(path)
    assert set(second.signals) == set(first.signals)
    for name, a in first.signals.items():
        b = second[name]
        np.testing.assert_array_equal(b.t_s, a.t_s, err_msg=name.value)
        np.testing.assert_allclose(b.values, a.values, rtol=1e-6, atol=1e-6, err_msg=name.value)
    assert second.segments.armed == first.segments.armed and second.segments.in_air == first.segments.in_air
    assert [m.text for m in second.meta.messages] == [m.text for m in first.meta.messages]
    assert second.meta.params["CA_ROTOR0_CT"] == first.meta.params["CA_ROTOR0_CT"] == pytest.approx(6.5)


def test_long_flight_is_time_ordered_across_write_windows(tmp_path):
    """45 s spans three 20 s write windows: data, strings and dropouts still come out in one time order."""
    import struct

    t = np.arange(0, 45.0, 0.1)
    sigs = {S.ATTITUDE_Q: Signal.make(S.ATTITUDE_Q, t, quat_from_euler(np.c_[0 * t, 0 * t, 0.01 * t]), "x"),
            S.BATTERY_VOLTAGE: Signal.make(S.BATTERY_VOLTAGE, t[::5] + 0.05, 16 - 0.01 * t[::5], "x")}
    meta = LogMetadata(path="long", source_format="sim", messages=[LogMessage(s, "INFO", f"at {s}") for s in (5.0, 25.0, 44.0)],
                       dropouts=[Dropout(30.0, 70.0)])
    path = tmp_path / "long.ulg"
    write_px4_ulog(path, FlightLog(sigs, meta), PARAMS)
    data = path.read_bytes()
    i, t_prev, seen = 16, 0, []
    while i < len(data):
        size, typ = struct.unpack_from("<HB", data, i)
        if typ == ord("D"):
            t_now = struct.unpack_from("<Q", data, i + 5)[0]
            assert t_now >= t_prev
            t_prev = t_now
        elif typ == ord("L"):
            t_now = struct.unpack_from("<Q", data, i + 4)[0]
            assert t_now >= t_prev
            seen.append(("L", t_now))
        elif typ == ord("O"):
            seen.append(("O", struct.unpack_from("<H", data, i + 3)[0]))
        i += 3 + size
    assert seen == [("L", us(5.0)), ("L", us(25.0)), ("O", 65535), ("O", 70000 - 65535), ("L", us(44.0))]
    u = ULog(str(path))
    assert topic(u, "vehicle_attitude")["timestamp"].size == t.size
    assert sum(d.duration for d in u.dropouts) == 70000


def test_sensor_combined_dates_slower_accelerometer_samples_by_relative_timestamp(tmp_path):
    """Gyro at 250 Hz, accelerometer at 100 Hz (offset 1 ms): each accel sample appears once, on the first gyro
    row at or after it, and timestamp + accelerometer_timestamp_relative recovers its time exactly."""
    t_g = np.arange(0, 2.0, 0.004)
    t_a = np.arange(0, 2.0, 0.01) + 0.001
    rng = np.random.default_rng(5)
    acc = rng.normal(size=(t_a.size, 3))
    sigs = {S.ANGULAR_VELOCITY: Signal.make(S.ANGULAR_VELOCITY, t_g, rng.normal(size=(t_g.size, 3)), "x"),
            S.SPECIFIC_FORCE: Signal.make(S.SPECIFIC_FORCE, t_a, acc, "x")}
    path = tmp_path / "sc.ulg"
    write_px4_ulog(path, FlightLog(sigs, LogMetadata(path="sc", source_format="sim")), PARAMS)
    sc = topic(ULog(str(path)), "sensor_combined")
    assert sc["timestamp"].size == t_g.size
    rel = sc["accelerometer_timestamp_relative"].astype(np.int64)
    valid = rel != 0x7FFFFFFF
    assert valid.sum() == t_a.size
    t_acc_us = sc["timestamp"][valid].astype(np.int64) + rel[valid]
    np.testing.assert_array_equal(t_acc_us, us(t_a).astype(np.int64))
    assert np.all((rel[valid] <= 0) & (rel[valid] > -4000))  # within one gyro period before its row
    np.testing.assert_array_equal(cols(sc, "accelerometer_m_s2", 3)[valid], F32(acc))


def test_quantities_absent_from_the_flightlog_stay_absent_after_a_round_trip(tmp_path):
    """PX4 writes NaN for what it does not estimate; the reader reports such a field as unavailable, not as data."""


    log = synthetic_log()
    del log.signals[S.ANGULAR_ACCELERATION]
    path = tmp_path / "no_derivative.ulg"
    write_px4_ulog(path, log, {"CA_ROTOR_COUNT": 4})
    back = read_ulog(path)
    assert S.ANGULAR_VELOCITY in back.signals and S.ANGULAR_ACCELERATION not in back.signals
    assert any("angular_acceleration_frd" in a and "NaN throughout" in a for a in back.meta.assumptions)
