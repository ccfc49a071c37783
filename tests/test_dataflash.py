"""DataFlash reader on the real ArduCopter 3.3 log171.bin and the truncated ArduPlane test.BIN, plus damage."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import numpy as np
import pytest

from px4mix.errors import LogFormatError
from px4mix.flightlog import SignalName as S
from px4mix.frames import euler_from_quat, wrap_pi
from px4mix.logs import read_log
from px4mix.logs.dataflash.reader import read_dataflash
from px4mix.logs.common import LogDamageWarning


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
    assert not copter.has(S.TORQUE_SETPOINT)  # ArduCopter 3.3 RATE outputs are not normalised
    assert any("RATE ROut/POut/YOut reach 5000" in a for a in copter.meta.assumptions)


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


def _pymavlink_utc_of_first(path: Path, msg_type: str) -> float:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    try:
        return float(conn.recv_match(type=[msg_type])._timestamp)
    finally:
        conn.close()  # else its file is closed by the collector inside a later test's warning capture


def test_start_time_from_the_first_gps_fix(copter):
    """Old (Week/TimeMS + boot time T) and new (GWk/GMS) GPS layouts. pymavlink's own GPS clock is the oracle: it
    subtracts a fixed 18 leap seconds, right from 2017 only, so a 2015 log sits 1 s from it (GPS - UTC was 17 s)."""
    first_imu = copter[S.ANGULAR_VELOCITY].t_s[0]
    assert copter.meta.extra["start_time_source"] == "gps"
    assert copter.meta.start_time_utc_s + first_imu == pytest.approx(
        _pymavlink_utc_of_first(_shared() / "ardupilot" / "log171.bin", "IMU") + 1.0, abs=2e-3)  # 2015-11-21
    path = _shared() / "mavlink" / "test.BIN"
    with pytest.warns(LogDamageWarning):
        plane = read_dataflash(path)
    assert plane.meta.start_time_utc_s + plane[S.ANGULAR_VELOCITY].t_s[0] == pytest.approx(
        _pymavlink_utc_of_first(path, "IMU"), abs=1e-6)  # 2017-10-29: both count 18 leap seconds


def test_no_gps_fix_means_no_start_time():
    from px4mix.logs.dataflash.reader import gps_start_utc_s

    no_fix = {"GWk": np.array([0.0, 0.0]), "GMS": np.array([0.0, 0.0]), "Status": np.array([1.0, 1.0]),
              "t_s": np.array([1.0, 2.0])}
    assert gps_start_utc_s(no_fix) is None and gps_start_utc_s(None) is None
    fix = {**no_fix, "GWk": np.array([0.0, 2000.0]), "GMS": np.array([0.0, 1000.0]), "Status": np.array([1.0, 3.0])}
    # week 2000 starts 2018-05-06T00:00:00 GPS = 1525132800 + 18 s POSIX; the fix came 2 s after the log's start
    assert gps_start_utc_s(fix) == pytest.approx(315964800 + 2000 * 604800 + 1.0 - 18 - 2.0)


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


# --- a modern (ArduCopter 4.x layout) DataFlash file written here, for the paths log171 does not exercise -------

_STRUCT = {"Q": "Q", "f": "f", "B": "B", "H": "H", "I": "I", "h": "h", "i": "i", "N": "16s", "Z": "64s", "n": "4s"}


class _DF:
    def __init__(self):
        self.buf, self.types = bytearray(), {}

    def fmt(self, name, fmt, cols):
        import struct

        tid = 129 + len(self.types)
        length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in fmt))
        self.types[name] = (tid, fmt)
        self.buf += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", tid, length, name.encode(), fmt.encode(), cols.encode())

    def msg(self, name, *vals):
        import struct

        tid, fmt = self.types[name]
        vals = [v.encode() if isinstance(v, str) else v for v in vals]
        self.buf += bytes([0xA3, 0x95, tid]) + struct.pack("<" + "".join(_STRUCT[c] for c in fmt), *vals)


def _modern_log(path):
    d = _DF()
    d.fmt("PARM", "QNf", "TimeUS,Name,Value")
    d.fmt("MSG", "QZ", "TimeUS,Message")
    d.fmt("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    d.fmt("XKF1", "QBffffff", "TimeUS,C,VN,VE,VD,PN,PE,PD")
    d.fmt("RCOU", "Q" + "H" * 14, "TimeUS," + ",".join(f"C{k}" for k in range(1, 15)))
    d.fmt("CTUN", "Qff", "TimeUS,ThO,Alt")
    d.fmt("BAT", "QBff", "TimeUS,Inst,Volt,Curr")
    d.fmt("ARM", "QBH", "TimeUS,ArmState,ArmChecks")
    d.fmt("ESC", "QBiff", "TimeUS,Instance,RPM,Volt,Curr")
    d.fmt("EV", "QB", "TimeUS,Id")
    d.fmt("RATE", "Qfffffffff", "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut")
    t0 = 5_000_000
    d.msg("MSG", t0, "ArduCopter V4.5.1 (abcdef12)")
    d.msg("MSG", t0, "CubeOrange 00000000")
    for name, v in [("MOT_PWM_MIN", 1100), ("MOT_PWM_MAX", 1900), ("FRAME_CLASS", 2)] + [
            (f"SERVO{k}_FUNCTION", 32 + k) for k in range(1, 7)]:
        d.msg("PARM", t0, name, float(v))
    for k in range(100):
        t = t0 + 10_000 * k
        for inst, g in ((0, 1.0), (1, -1.0)):
            d.msg("IMU", t, inst, 0.01 * k * g, 0.0, 0.0, 0.0, 0.0, -9.80665 * g)
            d.msg("XKF1", t, inst, 1.0 * g, 0.0, 0.0, 0.01 * k * g, 0.0, -2.0)
            d.msg("BAT", t, inst, 25.2 - 0.01 * k - inst, 30.0 + inst)
            d.msg("ESC", t, inst, 5000 + 10 * k + 1000 * inst, 24.0, 5.0)
        d.msg("RCOU", t, *([1500] * 6 + [1100 + 8 * k] + [0] * 7))
        d.msg("CTUN", t, 0.4 + 0.001 * k, 2.0)
        d.msg("RATE", t, 0.0, 0.0, 0.01 * k - 0.5, 0.0, 0.0, -0.2, 0.0, 0.0, 0.05)
        if k == 10:
            d.msg("ARM", t, 1, 0)
        if k == 90:
            d.msg("ARM", t, 0, 0)
            d.msg("EV", t, 18)
    path.write_bytes(bytes(d.buf))
    return path


def test_modern_dataflash_layout(tmp_path):
    log = read_dataflash(_modern_log(tmp_path / "modern.bin"))
    m = log.meta
    assert m.vehicle_type == "multicopter" and m.rotor_count == 6 and m.autopilot_version == "4.5.1"
    assert m.hardware.startswith("CubeOrange") and m.corruption == []
    assert log.duration_s == pytest.approx(0.99)
    u = log[S.MOTOR_OUTPUT].values
    assert u.shape == (100, 6) and np.all(u == 0.5)  # 1500 us in MOT_PWM_MIN/MAX 1100-1900
    assert any("SERVOn_FUNCTION" in a and "MOT_PWM_MIN/MOT_PWM_MAX (1100-1900 us)" in a for a in m.assumptions)
    assert np.allclose(log[S.SPECIFIC_FORCE].values[:, 2], -9.80665) and log[S.ANGULAR_VELOCITY].values[-1, 0] == pytest.approx(0.99)
    assert np.allclose(read_dataflash(tmp_path / "modern.bin", imu_instance=1)[S.SPECIFIC_FORCE].values[:, 2], 9.80665)
    assert np.all(log[S.VELOCITY_NED].values[:, 0] == 1.0) and log[S.POSITION_NED].values[-1, 0] == pytest.approx(0.99)
    assert log[S.BATTERY_VOLTAGE].values[0, 0] == pytest.approx(25.2) and np.allclose(log[S.BATTERY_CURRENT].values, 30.0)
    assert log[S.THRUST_SETPOINT].values[-1, 2] == pytest.approx(-0.499)  # float ThO: no /1000
    assert log[S.ARMED].values[:, 0].tolist() == [1.0, 0.0] and log[S.ARMED].t_s.tolist() == pytest.approx([0.1, 0.9])
    assert log[S.LANDED].values[:, 0].tolist() == [0.0, 1.0]
    tq = log[S.TORQUE_SETPOINT].values  # RATE ROut/POut/YOut, normalised in ArduCopter >= 3.4
    assert tq[0] == pytest.approx([-0.5, -0.2, 0.05]) and tq[-1, 0] == pytest.approx(0.49)
    rpm = log[S.ESC_RPM]
    assert rpm.values.shape == (100, 2) and rpm.values[-1].tolist() == [5990.0, 6990.0]


# --- regressions found by hypothesis (test_damaged_test_bin_never_breaks_the_reader) --------------------------

def _damaged(tmp_path, at, junk, cut=None) -> Path:
    data = (_shared() / "mavlink" / "test.BIN").read_bytes()
    p = tmp_path / f"damaged_{at}.bin"
    p.write_bytes((data[:at] + junk + data[at:])[:cut])
    return p


def _read_reporting(path: Path):
    """(log, damage warning texts); the log also carries every text in meta.corruption."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_dataflash(path)
    texts = [str(w.message) for w in caught if issubclass(w.category, LogDamageWarning)]
    assert [t.split(": ", 1)[1] for t in texts] == log.meta.corruption
    return log, texts


def _raises_quietly(path: Path, match: str):
    with warnings.catch_warnings(), pytest.raises(LogFormatError, match=match):
        warnings.simplefilter("ignore", LogDamageWarning)  # warned before the error: the error repeats the first
        read_dataflash(path)


def test_fmt_record_without_the_mapped_fields_is_reported(tmp_path):
    """at=744 junk=b'\x01': the byte lands in IMU's FMT column list ('\x01GyrX'); was KeyError 'GyrX'."""
    log, _ = _read_reporting(_damaged(tmp_path, 744, b"\x01"))
    assert log.meta.corruption == [
        "corrupt data: skipped 1 bytes at byte offset 801",
        "truncated mid-message: AHR2 at byte offset 65513 needs 45 bytes, 24 present; read up to byte offset 65513",
        "corrupt FMT record for IMU at byte offset 712: bad column name '\\x01GyrX'; 45 IMU messages not read"]
    assert not log.has(S.SPECIFIC_FORCE) and not log.has(S.ANGULAR_VELOCITY)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogDamageWarning)
        clean = read_dataflash(_shared() / "mavlink" / "test.BIN")
    assert set(clean.signals) - set(log.signals) == {S.SPECIFIC_FORCE, S.ANGULAR_VELOCITY}
    for name, sig in log.signals.items():  # everything else is read exactly as from the undamaged file
        assert np.array_equal(sig.t_s, clean[name].t_s) and np.array_equal(sig.values, clean[name].values)
    assert len(log[S.EULER]) == 24 and len(log.meta.params) == 809
    _raises_quietly(_damaged(tmp_path, 744, b"\x01", 15566), r"damaged_744\.bin: no timed DataFlash messages found \(")


def test_fmt_record_whose_length_does_not_match_its_fields_is_reported(tmp_path):
    """at=720 junk=b'\x00': IMU's format string becomes empty but its length stays 53; was a numpy
    ValueError from the record view, which then kept the mmap exported (BufferError on close)."""
    log, texts = _read_reporting(_damaged(tmp_path, 720, b"\x00"))
    assert texts[-1].endswith("damaged_720.bin: corrupt FMT record for IMU at byte offset 712: no fields; "
                              "45 IMU messages not read")
    assert not log.has(S.SPECIFIC_FORCE) and len(log[S.BATTERY_VOLTAGE]) > 0
    _raises_quietly(_damaged(tmp_path, 720, b"\x00", 15566), r"damaged_720\.bin: no timed DataFlash messages")


def test_format_validation_catches_each_inconsistency():
    from pymavlink.DFReader import DFFormat

    from px4mix.logs.dataflash.reader import format_problem

    assert format_problem(DFFormat(133, "IMU", 3 + 8 + 12, "Qfff", "TimeUS,GyrX,GyrY,GyrZ")) is None
    assert format_problem(DFFormat(133, "IMU", 3 + 8 + 12, "Qff", "TimeUS,GyrX,GyrY,GyrZ")) == \
        "3 format chars for 4 columns"
    assert format_problem(DFFormat(133, "IMU", 24, "Qfff", "TimeUS,GyrX,GyrY,GyrZ")) == \
        "length 24 but its fields 'Qfff' take 23 bytes"
    assert format_problem(DFFormat(133, "IMU", 23, "Qfff", "TimeUS,GyrX,GyrX,GyrZ")) == "duplicate column names"
    assert format_problem(DFFormat(133, "IMU", 3, "", "")) == "no fields"


def test_a_decode_error_does_not_leave_the_file_mapped(tmp_path, monkeypatch):
    """at=720 junk=b'\x00' cut=15566 raised BufferError("cannot close exported pointers exist") from
    reader.close(): a traceback frame still held a numpy view of the mmap. The original error must surface."""
    import px4mix.logs.dataflash.reader as df

    def boom(data, fmt, offsets):
        view = data[:10]  # noqa: F841 - a live view of the mmap in a frame the traceback keeps
        raise ZeroDivisionError("decoder bug")

    monkeypatch.setattr(df, "_decode", boom)
    with pytest.raises(ZeroDivisionError, match="decoder bug"):
        read_dataflash(_damaged(tmp_path, 720, b"\x00", 15566))
    with pytest.raises(ZeroDivisionError, match="decoder bug"):
        read_dataflash(_shared() / "mavlink" / "test.BIN")


def test_truncated_only_message_of_a_type_is_not_an_empty_signal(tmp_path):
    """at=3 junk=b'\x00' cut=15566: the one IMU message is cut off; it used to become a signal without
    samples (and segmentation then failed on it). Now no timed message is complete: a clean error."""
    _raises_quietly(_damaged(tmp_path, 3, b"\x00", 15566), r"damaged_3\.bin: no timed DataFlash messages found "
                    r"\(corrupt data: skipped 1 bytes at byte offset 89 \.\.\.\)")


def test_fmt_record_with_an_unknown_format_char_costs_only_its_type(tmp_path):
    """Fuzz (modern layout, at=93 junk=b'\\x03\\n'): pymavlink raised on the whole file for MSG's FMT record
    turned into name '\\nKMS' with format char 'G'; the error also spanned two lines. Now that type is skipped,
    the rest is read, and every message is one line."""
    data = _modern_log(tmp_path / "m.bin").read_bytes()
    p = tmp_path / "fmt_char.bin"
    p.write_bytes(data[:93] + b"\x03\n" + data[93:])
    before = p.read_bytes()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_dataflash(p)
    assert p.read_bytes() == before  # the blanking happens in a private copy
    assert log.meta.corruption[0] == ("corrupt FMT record for '\\nKMS' at byte offset 89: unsupported format "
                                      "char 'G'; its messages not read")
    assert all("\n" not in str(w.message) for w in caught)
    assert log.meta.messages == [] and log.meta.vehicle_type == "unknown"  # the MSG records went with their FMT
    clean = read_dataflash(tmp_path / "m.bin")
    assert np.array_equal(log[S.SPECIFIC_FORCE].values, clean[S.SPECIFIC_FORCE].values)
    assert np.array_equal(log[S.ESC_RPM].values, clean[S.ESC_RPM].values)
    p.write_bytes(before[:178])
    _raises_quietly(p, r"fmt_char\.bin: no timed DataFlash messages found \(corrupt FMT record for '\\nKMS' at byte "
                       r"offset 89")


from hypothesis import example, given, settings, strategies as st  # noqa: E402


# junk that starts like a message: a header, any type id (0x80: a forged FMT record), any body
_df_junk = st.builds(lambda t, body: b"\xa3\x95" + bytes([t]) + body, st.integers(0, 255), st.binary(max_size=120))


def _read_spliced(tmp_dir: Path, base: bytes, at: int, junk: bytes, cut: int):
    """``junk`` spliced into ``base`` at ``at``, the file cut at ``cut``, then read. The contract: either a clean
    one-line LogFormatError naming the file (returns None), or a log whose damage report names byte offsets and
    whose signals stay time-ordered (returns the log and the damaged file's path)."""
    p = tmp_dir / "damaged.bin"
    p.write_bytes((base[:at] + junk + base[at:])[:cut])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            log = read_dataflash(p)
        except LogFormatError as e:
            assert "damaged.bin" in str(e) and "\n" not in str(e)
            return None
    assert all("byte offset" in c for c in log.meta.corruption)
    assert all(np.all(np.diff(s.t_s) >= 0) for s in log.signals.values())
    return log, p


@settings(max_examples=25, deadline=None)
@example(at=744, junk=b"\x01", cut=15566)
@example(at=720, junk=b"\x00", cut=15566)
@example(at=3, junk=b"\x00", cut=15566)
@example(at=55774, junk=b"\x00", cut=55804)  # a byte inside the last message, cut where it now ends: no trace
@given(at=st.integers(min_value=0, max_value=65535), junk=st.binary(min_size=1, max_size=200) | _df_junk,
       cut=st.integers(min_value=2, max_value=65536))
def test_damaged_test_bin_never_breaks_the_reader(tmp_path_factory, at, junk, cut):
    """Junk spliced in anywhere and the file cut anywhere: either a clean LogFormatError, or a log whose
    damage report names byte offsets; never another exception."""
    read = _read_spliced(tmp_path_factory.mktemp("df"), (_shared() / "mavlink" / "test.BIN").read_bytes(), at, junk, cut)
    if read is None:
        return
    log, p = read
    # DataFlash has no checksums: damage can only go unreported when the bytes still form back-to-back messages
    assert log.meta.corruption or _back_to_back_messages(p.read_bytes())


@functools.lru_cache(maxsize=4)
def _message_lengths(path: Path) -> dict[int, int]:
    from pymavlink.DFReader import DFReader_binary

    reader = DFReader_binary(str(path))
    lengths = {k: f.len for k, f in reader.formats.items()}
    reader.close()
    return lengths


def _back_to_back_messages(data: bytes, base: Path | None = None) -> bool:
    """Independent check: headers at every message boundary, with the base log's message lengths, up to EOF."""
    lengths, ofs = _message_lengths(base or _shared() / "mavlink" / "test.BIN"), 0
    while ofs < len(data):
        if data[ofs : ofs + 2] != b"\xa3\x95" or ofs + 2 >= len(data) or data[ofs + 2] not in lengths:
            return False
        ofs += lengths[data[ofs + 2]]
    return ofs == len(data)


@pytest.fixture(scope="module")
def modern_bytes(tmp_path_factory) -> bytes:
    class _Bytes(bytes):
        def __repr__(self) -> str:  # hypothesis prints fixtures in a falsifying example
            return f"<{len(self)} bytes of the modern layout>"

    return _Bytes(_modern_log(tmp_path_factory.mktemp("modern") / "m.bin").read_bytes())


@settings(max_examples=25, deadline=None)
@given(data=st.data(), junk=st.binary(min_size=1, max_size=120) | _df_junk)
def test_damaged_modern_layout_never_breaks_the_reader(tmp_path_factory, modern_bytes, data, junk):
    """The multicopter paths (RCOU motors, CTUN, RATE torque, BAT, ESC, ARM, EV) under the same damage."""
    at = data.draw(st.integers(0, len(modern_bytes)), label="at")
    cut = data.draw(st.integers(2, len(modern_bytes) + len(junk)), label="cut")
    read = _read_spliced(tmp_path_factory.mktemp("dfm"), modern_bytes, at, junk, cut)
    if read is None:
        return
    log, _ = read
    if log.has(S.MOTOR_OUTPUT):
        assert np.all((log[S.MOTOR_OUTPUT].values >= 0) & (log[S.MOTOR_OUTPUT].values <= 1))


@settings(max_examples=20, deadline=None)
@given(data=st.data(), junk=st.binary(min_size=1, max_size=120) | _df_junk)
def test_damaged_log171_prefix_never_breaks_the_reader(tmp_path_factory, data, junk):
    """ArduCopter 3.3 layout (TimeMS, integer CURR, RCOU Ch1.., CTUN ThrOut): the first 100 kB, which hold
    every FMT and PARM record, damaged the same way."""
    base = (_shared() / "ardupilot" / "log171.bin").read_bytes()[:100_000]
    at = data.draw(st.integers(0, len(base)), label="at")
    cut = data.draw(st.integers(2, len(base) + len(junk)), label="cut")
    read = _read_spliced(tmp_path_factory.mktemp("df171"), base, at, junk, cut)
    if read is None:
        return
    log, p = read
    assert log.meta.corruption or _back_to_back_messages(p.read_bytes(), _shared() / "ardupilot" / "log171.bin")
