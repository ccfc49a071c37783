"""Every real ULog in ../shared/logs/px4 read into a FlightLog, with numbers checked against the raw topics."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from px4mix.flightlog import SignalName as S
from px4mix.logs.ulog.reader import read_ulog, read_ulog_params

LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4"
pytestmark = pytest.mark.skipif(not LOGS.is_dir(), reason=f"real logs not found at {LOGS}")

_cache: dict[str, object] = {}


def load(name: str):
    if name not in _cache:
        _cache[name] = read_ulog(LOGS / name)
    return _cache[name]


def raw(name: str, topics: list[str]) -> dict:
    from pyulog import ULog

    with contextlib.redirect_stdout(io.StringIO()):
        u = ULog(str(LOGS / name), topics)
    return {(d.name, d.multi_id): d.data for d in u.data_list}


def test_px4_events_output_is_1000_plus_1000_motors():
    """PX4 >= 1.14 SITL with THR_MDL_FAC=0: actuator_outputs = 1000 + 1000 * actuator_motors (integer us)."""
    r = raw("sample_px4_events.ulg", ["actuator_motors", "actuator_outputs"])
    am, ao = r[("actuator_motors", 0)], r[("actuator_outputs", 0)]
    assert np.array_equal(am["timestamp"], ao["timestamp"])  # aligned sample by sample
    for i in range(4):
        c, o = np.nan_to_num(am[f"control[{i}]"]), ao[f"output[{i}]"].astype(float)
        running = o >= 1000
        assert running.sum() >= 150
        assert np.max(np.abs(o[running] - (1000 + 1000 * c[running]))) <= 0.5  # rounded to whole us
        assert np.all(o[~running] == 900) and np.all(c[~running] < 0.003)  # disarmed: PWM_MAIN_DISn

    log = load("sample_px4_events.ulg")
    md, mo = log[S.MOTOR_DEMAND], log[S.MOTOR_OUTPUT]
    assert np.array_equal(md.t_s, mo.t_s)
    on = mo.values > 0
    assert np.max(np.abs(mo.values[on] - md.values[on])) <= 0.0005 + 1e-9
    assert np.all(md.values[~on] < 0.003)
    assert mo.values.max() == pytest.approx(0.556, abs=1e-9)
    assert "PWM_MAIN_FUNCn" in " ".join(log.meta.assumptions)
    assert any("default 1000-2000" in a for a in log.meta.assumptions)


def test_px4_events_modern_topics_and_metadata():
    log = load("sample_px4_events.ulg")
    m = log.meta
    assert (m.source_format, m.autopilot, m.vehicle_type, m.rotor_count) == ("ulog", "px4", "multicopter", 4)
    assert m.autopilot_version.startswith("v1.15.0") and m.hardware == "PX4_SITL"
    assert log.duration_s == pytest.approx(31.13, abs=0.01)
    assert log[S.THRUST_SETPOINT].rate_hz == pytest.approx(50.0, abs=0.1)
    assert log[S.TORQUE_SETPOINT].source == "vehicle_torque_setpoint[0] xyz"
    assert log[S.ANGULAR_ACCELERATION].source.endswith("xyz_derivative")
    assert log[S.MOTOR_DEMAND].rate_hz == pytest.approx(10.0, abs=0.05)
    assert log[S.SPECIFIC_FORCE].rate_hz == pytest.approx(250.0, abs=0.5)
    # hover: thrust setpoint z about -MPC_THR_HOVER-ish, accelerometer z about -g on the ground
    f_z = log[S.SPECIFIC_FORCE].values[:100, 2]
    assert np.median(f_z) == pytest.approx(-9.81, abs=0.2)
    q = log[S.ATTITUDE_Q].values
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    height = -log[S.POSITION_NED].values[:, 2]
    assert np.nanmax(height) == pytest.approx(2.16, abs=0.05)  # takeoff to ~2.2 m
    assert m.params["CA_ROTOR0_CT"] == pytest.approx(6.5) and m.params["THR_MDL_FAC"] == 0.0
    texts = [x.text for x in m.messages]
    assert "[commander] Takeoff detected" in texts and "[commander] Ready for takeoff!" in texts  # ANSI stripped
    takeoff = next(x.t_s for x in m.messages if x.text == "[commander] Takeoff detected")
    assert log.segments.takeoffs_s[0] == pytest.approx(takeoff, abs=0.5)
    assert log[S.ESC_RPM].values.shape[1] == 4 and log[S.ESC_RPM].values.max() == 3324.0
    assert not log.has(S.BATTERY_CURRENT)  # SITL battery reports current_a = -1
    assert log[S.BATTERY_VOLTAGE].values.min() == pytest.approx(15.75, abs=0.01)


def test_esc_status_log_uavcan_outputs_rpm_and_battery():
    log = load("esc_status_log.ulg")
    m = log.meta
    assert m.autopilot_version.startswith("v1.9.0") and m.hardware.startswith("PX4_FMU_V3")
    assert log.duration_s == pytest.approx(39.98, abs=0.01)
    rpm = log[S.ESC_RPM].values
    assert (rpm.min(), rpm.max()) == (1334.0, 2976.0)
    v = log[S.BATTERY_VOLTAGE].values[:, 0]
    assert v.max() == pytest.approx(22.58, abs=0.01) and v.min() == pytest.approx(21.75, abs=0.01)
    a = log[S.BATTERY_CURRENT].values[:, 0]
    assert a.min() == pytest.approx(26.64, abs=0.01) and a.max() == pytest.approx(73.90, abs=0.01)
    mo = log[S.MOTOR_OUTPUT]
    assert mo.source == "actuator_outputs[1] output channels 1,2,3,4"
    r = raw("esc_status_log.ulg", ["actuator_outputs"])[("actuator_outputs", 1)]
    assert np.allclose(mo.values[:, 3], r["output[3]"] / 8191.0)  # UAVCAN RawCommand full scale
    assert mo.values.max() == pytest.approx(6158.4116 / 8191, abs=1e-6)
    assert any("UAVCAN ESC raw" in x for x in m.assumptions)
    height = -log[S.POSITION_NED].values[:, 2]
    assert 6.4 < height.min() < 6.6 and 16.6 < height.max() < 16.8  # flying at 6-17 m
    assert log.segments.in_air_source == "land_detector"
    assert log.segments.in_air == [(0.0, pytest.approx(38.867, abs=0.01))]  # log starts in the air
    assert log[S.ANGULAR_VELOCITY].source.startswith("vehicle_attitude[0] rollspeed")  # legacy rates


def test_robologs_battery_and_message():
    log = load("robologs_short_hops.ulg")
    v = log[S.BATTERY_VOLTAGE].values[:, 0]
    assert v.max() == pytest.approx(14.31, abs=0.01) and v.min() == pytest.approx(12.95, abs=0.01)
    msg = [x for x in log.meta.messages if "Dangerous battery level!" in x.text]
    assert len(msg) == 1 and msg[0].level == "error"
    assert log.duration_s == pytest.approx(8.98, abs=0.01)
    assert len(log.segments.in_air) == 2 and log.segments.in_air_s == pytest.approx(2.68, abs=0.01)
    # one actuator_outputs instance written by two drivers: the moving one (noutputs=0) carries the motors
    assert log[S.MOTOR_OUTPUT].source.startswith("actuator_outputs[0] (noutputs=0)")
    assert any("PWM_MAIN_MIN/PWM_MAIN_MAX=1230/1950" in w for w in log.meta.warnings)


def test_sample_log_small_vtol_multi_instance_and_header_mismatch():
    log = load("sample_log_small.ulg")
    m = log.meta
    assert m.vehicle_type == "vtol" and m.rotor_count == 4 and m.hardware.startswith("CUBEPILOT_CUBEORANGE")
    assert m.header_duration_s == pytest.approx(1174.06, abs=0.01)
    assert log.duration_s == pytest.approx(6.50, abs=0.01)
    assert any("header/data duration mismatch" in w and "1174.1 s" in w for w in m.warnings)
    # two actuator_outputs instances: the four MC motors are channels 5-8 of instance 0
    assert log[S.MOTOR_OUTPUT].source == "actuator_outputs[0] output channels 5,6,7,8"
    # two batteries: the 6S flight battery (instance 0, ~23.4 V), not the 12S one (~49.8 V)
    assert log[S.BATTERY_VOLTAGE].source == "battery_status[0] voltage_v"
    assert 23.3 < log[S.BATTERY_VOLTAGE].values.min() < log[S.BATTERY_VOLTAGE].values.max() < 23.5
    th = log[S.THRUST_SETPOINT]
    assert len(th) == 1812 and "actuator_controls_0" in th.source
    r = raw("sample_log_small.ulg", ["actuator_controls_0"])[("actuator_controls_0", 0)]
    assert np.array_equal(th.values[:, 2], -r["control[3]"].astype(float))
    assert np.array_equal(log[S.TORQUE_SETPOINT].values[:, 1], r["control[1]"].astype(float))
    assert log.segments.fixed_wing == []  # multicopter mode throughout
    assert len(m.dropouts) == 1 and m.dropouts[0].duration_s == pytest.approx(0.030)


def test_sample_appended_multiple_never_armed():
    log = load("sample_appended_multiple.ulg")
    assert log.meta.extra["appended_offsets"] == [434369, 451825, 469281]
    assert log.segments.armed == [] and log.segments.in_air == []
    assert log.duration_s == pytest.approx(9.64, abs=0.01)
    assert np.all(log[S.MOTOR_OUTPUT].values == 0.0)  # 900 us disarmed -> 0
    assert log[S.ANGULAR_VELOCITY].rate_hz == pytest.approx(250.0, abs=0.5)


def test_sample_tagged_and_default_params():
    log = load("sample_logging_tagged_and_default_params.ulg")
    texts = [x.text for x in log.meta.messages]
    assert texts.count("tagged message test") == 3  # tagged log messages are kept
    assert log.meta.autopilot_version.startswith("v1.13.0")
    assert log.segments.armed == [] and log.segments.in_air_source == "land_detector"
    assert log[S.POSITION_NED].rate_hz == pytest.approx(125.0, abs=0.1)
    assert not log.has(S.BATTERY_CURRENT)


def test_sample_old_format_dropouts():
    log = load("sample.ulg")
    m = log.meta
    assert len(m.dropouts) == 4 and sum(d.duration_s for d in m.dropouts) == pytest.approx(0.119)
    assert m.autopilot_version == "git fd483321" and m.hardware == "AUAV_X21"
    assert log.duration_s == pytest.approx(68.92, abs=0.01)
    assert log[S.ANGULAR_VELOCITY].source == "sensor_combined[0] gyro_rad"
    assert log.segments.armed == []
    assert any("PWM_MIN/PWM_MAX" in a for a in m.assumptions)


def test_params_only_reader():
    p = read_ulog_params(LOGS / "sample_px4_events.ulg")
    assert len(p) == 875 and p["CA_ROTOR_COUNT"] == 4.0 and p["CA_ROTOR1_PY"] == pytest.approx(-0.1875)


def test_changed_parameters_are_noted():
    changed = load("sample.ulg").meta.extra["changed_params"]
    assert [c["name"] for c in changed] == ["COM_AUTOS_PAR", "MPC_Z_VEL_MAX_DN", "COM_AUTOS_PAR",
                                            "MPC_Z_VEL_MAX_DN", "COM_AUTOS_PAR", "COM_AUTOS_PAR"]
    assert [c["value"] for c in changed][:3] == [0.0, 1.0, 1.0] and changed[0]["t_s"] == pytest.approx(45.625, abs=1e-3)


def test_px4mix_written_ulog_reads_back_identically(tmp_path):
    """The project's own ULog writer (simulator recordings) and this reader agree signal by signal."""
    from px4mix.logs.px4.ulog_writer import write_px4_ulog

    src = load("sample_px4_events.ulg")
    back = read_ulog(write_px4_ulog(tmp_path / "rt.ulg", src, src.meta.params))
    assert back.signals.keys() == src.signals.keys()
    for name, s in src.signals.items():
        b = back[name]
        np.testing.assert_array_equal(b.t_s, s.t_s, err_msg=name.value)
        np.testing.assert_allclose(b.values, s.values, rtol=0, atol=2e-9, err_msg=name.value)  # float32 q
    assert back.segments.in_air == src.segments.in_air and back.meta.rotor_count == 4
