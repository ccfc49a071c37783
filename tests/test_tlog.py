"""tlog reader: the real capture, damaged files, several senders in one file, PX4/ArduPilot param encodings."""

from __future__ import annotations

import io
import struct
import warnings

import numpy as np
import pytest

from px4mix.errors import ConfigError, InsufficientDataError, LogFormatError
from px4mix.flightlog import SignalName as S
from px4mix.logs import read_log
from px4mix.logs.common import LogDamageWarning
from px4mix.logs.tlog.reader import read_tlog
from px4mix.logs.tlog.framing import dialect_module
from px4mix.logs.tlog.writer import TlogWriter

M = dialect_module()


def hb(mav_type=2, autopilot=12, armed=False):
    return M.MAVLink_heartbeat_message(mav_type, autopilot, 1 | (128 if armed else 0), 0, 4 if armed else 3, 3)


def attitude(t, roll):
    return M.MAVLink_attitude_message(int(t * 1e3), roll, 0.0, 0.0, 0.01, 0.02, 0.03)


def records(n=50, mavlink2=True):
    """A small vehicle tlog written record by record; returns (bytes, record start offsets)."""
    buf = io.BytesIO()
    w = TlogWriter(buf, mavlink2=mavlink2)
    offsets = []
    for k in range(n):
        offsets.append(buf.tell())
        t = k * 0.1
        w.write(hb() if k % 10 == 0 else attitude(t, 0.001 * k), t)
    return buf.getvalue(), offsets


def read_bytes(tmp_path, data, name="x.tlog", **kw):
    p = tmp_path / name
    p.write_bytes(data)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_tlog(p, **kw)
    return log, [str(w.message) for w in caught if issubclass(w.category, LogDamageWarning)]


def test_real_capture_one_battery_status_then_trailing_garbage(shared_logs):
    path = shared_logs / "mavlink" / "capture.mav2.battery_status.tlog"
    before = path.read_bytes()
    with pytest.warns(LogDamageWarning, match=r"trailing garbage: 14 bytes from byte offset 56"):
        log = read_log(path)
    assert path.read_bytes() == before  # the input is never modified
    assert log.meta.source_format == "tlog" and log.meta.extra["mavlink_versions"] == {"v1": 0, "v2": 1}
    assert log[S.BATTERY_VOLTAGE].values[0, 0] == pytest.approx(12.587)  # voltages[0] = 12587 mV, rest UINT16_MAX
    assert log[S.BATTERY_CURRENT].values[0, 0] == 0.0
    assert log[S.BATTERY_VOLTAGE].t_s[0] == 0.0
    assert sorted(s.value for s in log.signals) == ["battery_current", "battery_voltage"]
    assert "no autopilot HEARTBEAT" in log.meta.assumptions[0] and "sysid 1 compid 1" in log.meta.assumptions[0]
    assert log.meta.start_time_utc_s is None  # 47.3 s: a boot time, not Unix time


def test_clean_file_reads_without_damage(tmp_path):
    data, _ = records()
    log, damage = read_bytes(tmp_path, data)
    assert damage == [] and len(log[S.EULER]) == 45 and len(log[S.ARMED]) == 5
    assert log[S.EULER].values[-1, 0] == pytest.approx(0.049, rel=1e-6)
    assert log.duration_s == pytest.approx(4.9)


@pytest.mark.parametrize("mavlink2", [True, False])
def test_truncated_mid_packet_reads_up_to_the_cut(tmp_path, mavlink2):
    data, offsets = records(mavlink2=mavlink2)
    cut = offsets[37] + 15  # inside record 37
    log, damage = read_bytes(tmp_path, data[:cut])
    assert len(damage) == 1 and f"truncated mid-packet: 15 bytes from byte offset {offsets[37]}" in damage[0]
    assert len(log[S.EULER]) + len(log[S.ARMED]) == 37
    assert log.meta.corruption and str(offsets[37]) in log.meta.corruption[0]


def test_random_bytes_spliced_in_are_skipped_with_offset(tmp_path):
    data, offsets = records()
    junk = np.random.default_rng(7).integers(0, 256, 37, dtype=np.uint8).tobytes()
    at = offsets[20]
    log, damage = read_bytes(tmp_path, data[:at] + junk + data[at:])
    assert damage == [f"{tmp_path / 'x.tlog'}: corrupt data: skipped 37 bytes at byte offset {at}"]
    assert len(log[S.EULER]) == 45  # nothing lost around the junk
    # junk inside a record destroys that record only (its CRC fails)
    inside = offsets[25] + 12
    log, damage = read_bytes(tmp_path, data[:inside] + junk + data[inside:])
    assert len(log[S.EULER]) == 44 and f"byte offset {offsets[25]}" in damage[0]


def test_bit_flip_fails_crc_and_loses_one_record(tmp_path):
    data, offsets = records()
    b = bytearray(data)
    b[offsets[33] + 8 + 12] ^= 0x10
    log, damage = read_bytes(tmp_path, bytes(b))
    assert len(log[S.EULER]) == 44 and f"at byte offset {offsets[33]}" in damage[0]
    assert any("CRC" in w for w in log.meta.warnings)


def test_empty_and_wrong_format(tmp_path):
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(LogFormatError, match=r"empty\.tlog: file is empty"):
        read_tlog(tmp_path / "empty.tlog")
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
    (tmp_path / "image.tlog").write_bytes(png)
    with pytest.raises(LogFormatError, match=r"image\.tlog: this is a PNG image, not a flight log"):
        read_log(tmp_path / "image.tlog")
    with pytest.raises(LogFormatError, match=r"image\.tlog: no MAVLink packets found"):
        read_tlog(tmp_path / "image.tlog")
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_tlog(tmp_path / "missing.tlog")


def test_gcs_and_radio_only_is_not_a_vehicle(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    for k in range(10):
        w.write(hb(mav_type=6, autopilot=8), k * 1.0, sysid=255, compid=190)  # QGroundControl
        w.write(M.MAVLink_radio_status_message(180, 170, 90, 20, 10, 0, 0), k + 0.5, sysid=51, compid=68)
    (tmp_path / "gcs.tlog").write_bytes(buf.getvalue())
    with pytest.raises(InsufficientDataError, match=r"gcs\.tlog: no vehicle in this tlog.*255/190 \(10 msgs\)"):
        read_tlog(tmp_path / "gcs.tlog")


def multi_sender_file(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    for k in range(40):
        t = k * 0.05
        if k % 20 == 0:
            w.write(hb(mav_type=6, autopilot=8), t, sysid=255, compid=190)
            w.write(hb(mav_type=18, autopilot=8), t, sysid=1, compid=191)  # companion computer
            w.write(hb(armed=k > 0), t, sysid=1, compid=1)
        w.write(attitude(t, 0.1), t, sysid=1, compid=1)
        if k % 4 == 0:
            w.write(attitude(t, -0.7), t, sysid=1, compid=191)
    p = tmp_path / "multi.tlog"
    p.write_bytes(buf.getvalue())
    return p


def test_several_senders_pick_the_autopilot_and_allow_override(tmp_path):
    p = multi_sender_file(tmp_path)
    log = read_tlog(p)
    assert np.all(log[S.EULER].values[:, 0] == pytest.approx(0.1))
    assert len(log[S.EULER]) == 40
    assert "sysid 1 compid 1 (autopilot HEARTBEAT" in log.meta.assumptions[0]
    assert "255/190" in log.meta.assumptions[0] and "override" in log.meta.assumptions[0]
    assert log[S.ARMED].values[:, 0].tolist() == [0.0, 1.0]
    other = read_tlog(p, sysid=1, compid=191)
    assert len(other[S.EULER]) == 10 and np.all(other[S.EULER].values[:, 0] == pytest.approx(-0.7))
    with pytest.raises(ConfigError, match=r"no messages from sysid 7 compid None"):
        read_tlog(p, sysid=7)


def _param(name, value, ptype):
    return M.MAVLink_param_value_message(name.encode(), value, ptype, 2, 0)


@pytest.mark.parametrize("autopilot,encode", [(12, "bytewise"), (3, "cast")])
def test_int_params_px4_bytewise_and_ardupilot_cast(tmp_path, autopilot, encode):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    w.write(hb(autopilot=autopilot), 0.0)
    raw = struct.unpack("<f", struct.pack("<i", 1500))[0] if encode == "bytewise" else 1500.0
    w.write(_param("PWM_MAIN_MIN", raw, 6), 0.1)  # MAV_PARAM_TYPE_INT32
    w.write(_param("MPC_THR_HOVER", 0.35, 9), 0.2)  # REAL32
    w.write(attitude(0.3, 0.0), 0.3)
    log, _ = read_bytes(tmp_path, buf.getvalue())
    assert log.meta.params["PWM_MAIN_MIN"] == 1500.0
    assert log.meta.params["MPC_THR_HOVER"] == pytest.approx(0.35, rel=1e-7)
    assert log.meta.autopilot == {12: "px4", 3: "ardupilot"}[autopilot]


def test_servo_output_raw_uses_param_range_and_output_functions(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    w.write(hb(mav_type=2), 0.0)
    # motors on outputs 5..8 (PWM_MAIN_FUNC5..8 = Motor 1..4), range 1000-2000 default
    for i in range(4):
        w.write(M.MAVLink_param_value_message(f"PWM_MAIN_FUNC{5 + i}".encode(),
                                              struct.unpack("<f", struct.pack("<i", 101 + i))[0], 6, 4, i), 0.1)
    for k in range(10):
        pwm = [1500] * 4 + [1000 + 100 * k + 10 * i for i in range(4)] + [0] * 8
        w.write(M.MAVLink_servo_output_raw_message(k, 0, *pwm), 0.2 + 0.1 * k)
    log, _ = read_bytes(tmp_path, buf.getvalue())
    u = log[S.MOTOR_OUTPUT].values
    assert u.shape == (10, 4)
    assert np.allclose(u[3], [0.30, 0.31, 0.32, 0.33])
    assert any("servo[5, 6, 7, 8]: PWM_MAIN_FUNCn" in a and "default 1000-2000 us" in a for a in log.meta.assumptions)


def test_highres_imu_sys_status_and_extended_state(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf, mavlink2=False)
    w.write(hb(mav_type=13, autopilot=3), 0.0)  # ArduPilot hexarotor, MAVLink 1
    for k in range(5):
        t = 0.1 * (k + 1)
        w.write(M.MAVLink_highres_imu_message(k, 0.1 * k, 0.0, -9.81, 1.0, 2.0, 3.0, 0, 0, 0, 0, 0, 0, 0, 0b111, 0), t)
        w.write(M.MAVLink_sys_status_message(0, 0, 0, 0, 22200 - 100 * k, 1234, -1, 0, 0, 0, 0, 0, 0), t)
        w.write(M.MAVLink_extended_sys_state_message(0, 1 if k < 2 else 2), t)
    log, _ = read_bytes(tmp_path, buf.getvalue())
    assert log.meta.vehicle_type == "multicopter" and log.meta.rotor_count == 6 and log.meta.autopilot == "ardupilot"
    assert np.allclose(log[S.SPECIFIC_FORCE].values[:, 2], -9.81) and log[S.SPECIFIC_FORCE].values[4, 0] == pytest.approx(0.4)
    assert not log.has(S.ANGULAR_VELOCITY)  # fields_updated says the gyro fields are not valid
    assert np.allclose(log[S.BATTERY_VOLTAGE].values[:, 0], [22.2, 22.1, 22.0, 21.9, 21.8])
    assert np.allclose(log[S.BATTERY_CURRENT].values[:, 0], 12.34)
    assert log[S.LANDED].values[:, 0].tolist() == [1, 1, 0, 0, 0] and log[S.IN_AIR].values[:, 0].tolist() == [0, 0, 1, 1, 1]
    assert log.meta.extra["mavlink_versions"] == {"v1": 16, "v2": 0}


def test_px4_actuator_output_status_pwm_and_backwards_timestamps(tmp_path):
    """PX4 streams actuator_outputs (PWM us, active = count) in ACTUATOR_OUTPUT_STATUS; no SERVO_OUTPUT_RAW."""
    buf = io.BytesIO()
    w = TlogWriter(buf)
    w.write(hb(mav_type=2), 0.0)
    for k in range(10):
        act = [1000.0 + 100 * k + i for i in range(4)] + [900.0] * 4 + [0.0] * 24
        w.write(M.MAVLink_actuator_output_status_message(k, 8, act), 0.1 + 0.1 * k if k != 5 else 0.35)
    log, _ = read_bytes(tmp_path, buf.getvalue())
    u = log[S.MOTOR_OUTPUT]
    assert u.values.shape == (10, 4)  # rotor count 4 from MAV_TYPE_QUADROTOR, not the 8 active outputs
    assert np.allclose(u.values[-1], [0.9, 0.901, 0.902, 0.903])
    assert np.all(np.diff(u.t_s) >= 0) and u.t_s[3] == pytest.approx(0.35)  # sorted
    assert any("timestamp earlier than the record before" in x for x in log.meta.warnings)
    assert any("ACTUATOR_OUTPUT_STATUS (PX4 actuator_outputs, PWM-like)" in a for a in log.meta.assumptions)


from hypothesis import given, settings, strategies as st  # noqa: E402

_CLEAN, _OFFSETS = records(n=40)


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(min_value=1, max_value=len(_CLEAN) - 1))
def test_any_truncation_reads_exactly_the_complete_records(tmp_path_factory, cut):
    p = tmp_path_factory.mktemp("cut") / "cut.tlog"
    p.write_bytes(_CLEAN[:cut])
    complete = sum(1 for k, o in enumerate(_OFFSETS) if (_OFFSETS + [len(_CLEAN)])[k + 1] <= cut)
    if complete == 0:
        with pytest.raises(LogFormatError, match="no MAVLink packets found"):
            read_tlog(p)
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_tlog(p)
    n = sum(len(s) for s in log.signals.values() if s.name in (S.EULER, S.ARMED))
    assert n == complete
    partial = cut not in _OFFSETS
    assert (len([w for w in caught if issubclass(w.category, LogDamageWarning)]) == 1) == partial


@settings(max_examples=60, deadline=None)
@given(at=st.integers(min_value=0, max_value=len(_CLEAN)), junk=st.binary(min_size=1, max_size=300))
def test_spliced_junk_costs_at_most_the_record_it_lands_in(tmp_path_factory, at, junk):
    p = tmp_path_factory.mktemp("junk") / "junk.tlog"
    p.write_bytes(_CLEAN[:at] + junk + _CLEAN[at:])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_tlog(p)
    n = len(log[S.EULER]) + len(log[S.ARMED])
    assert 39 <= n <= 40  # CRC-checked framing: junk never becomes a message, and never costs two


def test_fixed_wing_outputs_are_not_motors(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    w.write(hb(mav_type=1, autopilot=3), 0.0)  # ArduPlane
    for k in range(5):
        w.write(M.MAVLink_servo_output_raw_message(k, 0, 1500, 1400, 1100 + 100 * k, 1500, *([0] * 12)), 0.1 * (k + 1))
    log, _ = read_bytes(tmp_path, buf.getvalue())
    assert log.meta.vehicle_type == "fixed_wing" and not log.has(S.MOTOR_OUTPUT)
    assert log.meta.extra["servo_output_raw"]["pwm_us"][:, 2].tolist() == [1100, 1200, 1300, 1400, 1500]
    assert any("not multicopter motors" in x for x in log.meta.warnings)


def test_ardupilot_esc_telemetry_for_an_octocopter(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)
    w.write(hb(mav_type=14, autopilot=3), 0.0)  # octorotor
    for k in range(6):
        t = 0.1 * (k + 1)
        w.write(M.MAVLink_esc_telemetry_1_to_4_message([30] * 4, [1650] * 4, [1200 + k, 0, 0, 0], [0] * 4,
                                                       [4000 + 100 * k + i for i in range(4)], [k] * 4), t)
        w.write(M.MAVLink_esc_telemetry_5_to_8_message([30] * 4, [1640] * 4, [900] * 4, [0] * 4,
                                                       [5000 + 100 * k + i for i in range(4)], [k] * 4), t + 0.01)
    log, _ = read_bytes(tmp_path, buf.getvalue())
    rpm = log[S.ESC_RPM].values
    assert rpm.shape == (6, 8) and rpm[0, :4].tolist() == [4000, 4001, 4002, 4003]
    assert rpm[1, 4:].tolist() == pytest.approx([5090, 5091, 5092, 5093])  # 5-8 (t = 0.11, 0.21 s) interpolated to 0.2 s
    assert np.isnan(rpm[0, 4])  # before the first 5_TO_8 message: no value, not an extrapolation
    assert log[S.ESC_VOLTAGE].values[2, 0] == pytest.approx(16.5) and log[S.ESC_CURRENT].values[5, 0] == pytest.approx(12.05)


def test_messages_outside_the_dialect_are_skipped_without_damage(tmp_path):
    buf = io.BytesIO()
    w = TlogWriter(buf)  # ardupilotmega: ESC_TELEMETRY_1_TO_4 (11030) is not in the common dialect
    w.write(hb(), 0.0)
    esc = M.MAVLink_esc_telemetry_1_to_4_message([30] * 4, [1650] * 4, [100] * 4, [0] * 4, [4000] * 4, [1] * 4)
    for k in range(20):
        w.write(attitude(0.1 * k, 0.01 * k), 0.1 * k)
        for _ in range(k % 3):  # zero, one or two unknown messages in a row
            w.write(esc, 0.1 * k + 0.01)
    log, damage = read_bytes(tmp_path, buf.getvalue(), dialect="common")
    assert damage == [] and len(log[S.EULER]) == 20
    assert any("11030 x19" in x for x in log.meta.warnings)  # 0+1+2+0+1+2... over 20 steps
