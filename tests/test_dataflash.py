"""DataFlash reader on the real ArduCopter 3.3 log171.bin and the truncated ArduPlane test.BIN, plus damage."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from px4mix.errors import LogFormatError
from px4mix.flightlog import SignalName as S
from px4mix.frames import euler_from_quat, wrap_pi
from px4mix.logs import read_log
from px4mix.logs.dataflash import read_dataflash
from px4mix.logs.readers_common import LogDamageWarning


def _shared() -> Path:
    root = Path(__file__).resolve().parents[1].parent / "shared" / "logs"
    if not root.is_dir():
        pytest.skip(f"real logs not found at {root}")
    return root


@pytest.fixture(scope="module")
def copter():
    path = _shared() / "ardupilot" / "log171.bin"
    before = path.stat().st_mtime_ns, path.stat().st_size
    with warnings.catch_warnings():
        warnings.simplefilter("error", LogDamageWarning)  # the real log is intact: no damage reported
        log = read_log(path)
    assert (path.stat().st_mtime_ns, path.stat().st_size) == before
    return log


def test_log171_metadata(copter):
    m = copter.meta
    assert m.source_format == "dataflash" and m.autopilot == "ardupilot" and m.autopilot_version == "3.3-dev"
    assert m.vehicle_type == "multicopter" and m.rotor_count == 4  # MSG "Frame: QUAD"
    assert m.hardware.startswith("PX4v2")
    assert len(m.params) == 491
    assert m.params["MOT_THST_EXPO"] == pytest.approx(0.8, abs=1e-7)
    assert (m.params["RC3_MIN"], m.params["RC3_MAX"]) == (1000.0, 1900.0) and "MOT_PWM_MIN" not in m.params
    assert copter.duration_s == pytest.approx(242.612, abs=1e-3)  # TimeMS 11459 .. 254071
    assert m.extra["modes"] == [(0.0, 5), (63.159, 5), (205.75, 1)]  # LOITER, LOITER, ACRO
    assert m.corruption == []


def test_log171_rates_and_outputs(copter):
    rcou, imu = copter[S.MOTOR_OUTPUT], copter[S.SPECIFIC_FORCE]
    assert len(rcou) == len(imu) == 11916
    assert rcou.rate_hz == pytest.approx(50.0, rel=1e-6)  # median; dropouts bring the mean to 49.1 Hz
    assert (len(rcou) - 1) / (rcou.t_s[-1] - rcou.t_s[0]) == pytest.approx(49.11, abs=0.01)
    assert copter[S.EULER].rate_hz == pytest.approx(9.90, abs=0.01)
    # PWM normalised with RC3_MIN/MAX (no MOT_PWM_* in ArduCopter 3.3): 1000 -> 0, 1853 -> 0.9478
    assert rcou.values.min() == 0.0 and rcou.values.max() == pytest.approx(853 / 900)
    assert any("RC3_MIN/RC3_MAX (1000-1900 us)" in a for a in copter.meta.assumptions)
    tsp = copter[S.THRUST_SETPOINT]
    assert tsp.values[:, 2].min() == pytest.approx(-0.619)  # CTUN.ThrOut 619 / 1000
    assert np.all(tsp.values[:, :2] == 0)


def test_log171_battery_sag(copter):
    v, i = copter[S.BATTERY_VOLTAGE], copter[S.BATTERY_CURRENT]
    assert v.values[0, 0] == pytest.approx(16.54) and v.values[-1, 0] == pytest.approx(14.94)
    assert v.values.min() == pytest.approx(14.91) and v.values.max() == pytest.approx(16.54)
    assert i.values.max() == pytest.approx(27.44) and i.values.min() == pytest.approx(0.52)


def test_log171_physics_and_frames(copter):
    f = copter[S.SPECIFIC_FORCE]
    arm_t = copter[S.ARMED].t_s[1]
    ground = f.values[f.t_s < arm_t]
    assert ground[:, 2].mean() == pytest.approx(-9.58, abs=0.05)  # FRD: accelerometer reads -g on z at rest
    assert np.linalg.norm(ground, axis=1).mean() == pytest.approx(9.59, abs=0.05)
    # IMU gyro is FRD body rate in rad/s: RATE logs the same rates in centidegrees/s
    w, rate = copter[S.ANGULAR_VELOCITY], copter.meta.extra["RATE"]
    for k, col in enumerate("RPY"):
        x = np.interp(rate["t_s"], w.t_s, w.values[:, k])
        slope = np.polyfit(x, np.radians(rate[col] / 100), 1)[0]
        assert 0.95 < slope < 1.02
    # EKF velocity is the derivative of EKF position (NED), and -PD is CTUN's altitude
    p, vel = copter[S.POSITION_NED], copter[S.VELOCITY_NED]
    dp = np.gradient(p.values, p.t_s, axis=0)
    assert np.corrcoef(dp[:, 0], vel.values[:, 0])[0, 1] > 0.95
    ctun = copter.meta.extra["CTUN"]
    assert np.corrcoef(ctun["Alt"], -np.interp(ctun["t_s"], p.t_s, p.values[:, 2]))[0, 1] > 0.999
    assert -p.values[:, 2].min() == pytest.approx(11.11, abs=0.01)
    eul = copter[S.EULER].values
    assert np.abs(wrap_pi(euler_from_quat(copter[S.ATTITUDE_Q].values) - eul)).max() < 1e-9
    assert np.all(np.abs(eul) <= np.pi)
    assert np.degrees(np.abs(eul[:, 0]).max()) == pytest.approx(180.0, abs=1.5)  # the ACRO flip at the end


def test_log171_armed_and_landed_from_events(copter):
    armed, landed = copter[S.ARMED], copter[S.LANDED]
    assert armed.values[:, 0].tolist() == [0.0, 1.0] and armed.t_s[1] == pytest.approx(61.147)  # EV 10
    assert landed.values[:, 0].tolist() == [1.0, 0.0] and landed.t_s[1] == pytest.approx(71.385)  # EV 28
    assert np.array_equal(copter[S.IN_AIR].values, 1 - landed.values)


def test_test_bin_truncated_arduplane():
    path = _shared() / "mavlink" / "test.BIN"
    with pytest.warns(LogDamageWarning, match=r"truncated mid-message: AHR2 at byte offset 65512 needs 45 bytes, 24"):
        log = read_dataflash(path)
    m = log.meta
    assert m.vehicle_type == "fixed_wing" and m.rotor_count is None and m.autopilot_version == "3.8.2-dev"
    assert not log.has(S.MOTOR_OUTPUT) and not log.has(S.THRUST_SETPOINT)
    assert any("RCOU drives servos" in w for w in m.warnings)
    assert m.extra["RCOU"]["pwm_us"].shape == (23, 14) and m.extra["RCOU"]["pwm_us"][0, 2] == 1100
    assert len(m.params) == 809 and m.params["FORMAT_VERSION"] == 13.0
    assert len(log[S.SPECIFIC_FORCE]) == 45 and log[S.SPECIFIC_FORCE].rate_hz == pytest.approx(49.94, abs=0.01)
    assert log[S.BATTERY_VOLTAGE].values[0, 0] == pytest.approx(12.3957, abs=1e-4)  # BAT.Volt is already volts
    assert log.duration_s == pytest.approx(1.0516, abs=1e-4)
    assert m.messages[0].text == "ArduPlane V3.8.2-dev (8178ab40)"


def test_cut_and_spliced_copies_of_log171(tmp_path):
    data = (_shared() / "ardupilot" / "log171.bin").read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:1_000_003])
    with pytest.warns(LogDamageWarning, match=r"truncated mid-message: \w+ at byte offset (\d+)") as rec:
        log = read_dataflash(cut)
    off = int(str(rec[0].message).split("byte offset ")[1].split()[0])
    assert 1_000_003 - 200 < off < 1_000_003
    assert log.duration_s == pytest.approx(81.3, abs=0.5)  # a third of the file: the first ~80 s
    junk = np.random.default_rng(1).integers(0, 256, 100, dtype=np.uint8).tobytes()
    spliced = tmp_path / "spliced.bin"
    spliced.write_bytes(data[:1_500_000] + junk + data[1_500_000:])
    with pytest.warns(LogDamageWarning, match=r"corrupt data: skipped 100 bytes at byte offset 15000\d\d"):
        log = read_dataflash(spliced)
    assert len(log[S.MOTOR_OUTPUT]) in (11915, 11916)  # at most the message the junk landed in


def test_bad_dataflash_inputs(tmp_path):
    png = tmp_path / "fake.bin"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(LogFormatError, match=r"fake\.bin: not an ArduPilot DataFlash log"):
        read_dataflash(png)
    with pytest.raises(LogFormatError, match=r"fake\.bin: this is a PNG image"):
        read_log(png)
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="file is empty"):
        read_dataflash(empty)
    header_only = tmp_path / "header.bin"
    header_only.write_bytes(b"\xa3\x95\x80" + bytes(20))
    with pytest.raises(LogFormatError, match=r"header\.bin: no"):
        read_dataflash(header_only)
