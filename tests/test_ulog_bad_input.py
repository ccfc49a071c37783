"""Bad input for the ULog reader and the inspect/convert CLI: every damaged variant is made here from real logs."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from px4mix.cli import main
from px4mix.errors import InputFileError, LogFormatError
from px4mix.flightlog import SignalName as S
from px4mix.logs import read_log
from px4mix.logs.inspect import inspect_log
from px4mix.logs.ulog.reader import ULogDamageWarning, read_ulog, scan_frames

LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4"
pytestmark = pytest.mark.skipif(not LOGS.is_dir(), reason=f"real logs not found at {LOGS}")
EVENTS, ESC, SMALL = LOGS / "sample_px4_events.ulg", LOGS / "esc_status_log.ulg", LOGS / "sample_log_small.ulg"
_SIZES = {"int8_t": 1, "uint8_t": 1, "bool": 1, "char": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4,
          "uint32_t": 4, "float": 4, "int64_t": 8, "uint64_t": 8, "double": 8}


# --- byte-level helpers (ULog spec: uint16 size, uint8 type, payload) ---------------------------------------

def data_messages(buf: bytes, topic: str, instance: int = 0) -> np.ndarray:
    """Offsets of the 'D' messages of one topic instance."""
    P = scan_frames(buf).positions
    msg_id = None
    for p in P:
        if buf[p + 2] == ord("A") and buf[p + 3] == instance:
            size = buf[p] | buf[p + 1] << 8
            if buf[p + 6 : p + 3 + size] == topic.encode():
                msg_id = buf[p + 4] | buf[p + 5] << 8
    assert msg_id is not None, topic
    return np.array([p for p in P if buf[p + 2] == ord("D") and (buf[p + 3] | buf[p + 4] << 8) == msg_id])


def field_offset(path: Path, topic: str, field: str) -> tuple[int, str]:
    from pyulog import ULog

    with contextlib.redirect_stdout(io.StringIO()):
        fmt = ULog(str(path), [], parse_header_only=True).message_formats[topic]
    off = 0
    for ftype, n, name in fmt.fields:
        if name == field:
            return off, ftype
        off += _SIZES[ftype] * max(n, 1)
    raise KeyError(field)


def read_quiet(path):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        log = read_ulog(path)
    return log, [str(x.message) for x in w if issubclass(x.category, UserWarning)]


@pytest.fixture(scope="module")
def events_full():
    return read_ulog(EVENTS)


def assert_prefix(part, full):
    """Every signal of a partial read is an exact prefix of the full read: no garbage samples got in."""
    assert part.signals
    for name, s in part.signals.items():
        ref = full.signals[name]
        n = len(s)
        assert n <= len(ref)
        np.testing.assert_array_equal(s.t_s, ref.t_s[:n], err_msg=name.value)
        np.testing.assert_array_equal(s.values, ref.values[:n], err_msg=name.value)


def _subset_index(t_part, t_full, atol: float = 1e-9) -> np.ndarray | None:
    idx = np.clip(np.searchsorted(t_full, t_part - atol), 0, max(len(t_full) - 1, 0))
    return idx if len(t_full) and np.all(np.abs(t_full[idx] - t_part) <= atol) else None


def assert_subset(part, full, shift_s: float = 0.0, same_source_only: bool = False):
    """Every sample of a read around damage is a sample of the full read (same time, same values): a damaged
    region costs samples, it never adds any (issue 15: the rest of the file after the damage is read)."""
    for name, s in part.signals.items():
        ref = full.signals[name]
        if same_source_only and s.source != ref.source:
            continue
        idx = _subset_index(s.t_s + shift_s, ref.t_s)
        assert idx is not None and np.unique(idx).size == idx.size, name.value
        assert np.array_equal(s.values, ref.values[idx], equal_nan=True), name.value


# --- missing, empty, wrong format ----------------------------------------------------------------------------

def test_nonexistent_empty_directory_png(tmp_path):
    with pytest.raises(InputFileError, match=r"nope\.ulg: no such file"):
        read_ulog(tmp_path / "nope.ulg")
    (tmp_path / "empty.ulg").write_bytes(b"")
    with pytest.raises(LogFormatError, match=r"empty\.ulg: file is empty"):
        read_ulog(tmp_path / "empty.ulg")
    with pytest.raises(InputFileError, match="is a directory"):
        read_ulog(tmp_path)
    png = tmp_path / "photo.ulg"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    with pytest.raises(LogFormatError, match=r"photo\.ulg: this is a PNG image, not a flight log"):
        read_log(png)
    with pytest.raises(LogFormatError, match=r"photo\.ulg: not a ULog file \(bad magic bytes\)"):
        read_ulog(png)
    header_only = tmp_path / "header.ulg"
    header_only.write_bytes(EVENTS.read_bytes()[:16])
    with pytest.raises(LogFormatError, match=r"header\.ulg: .*no messages"):
        read_ulog(header_only)


# --- truncated and garbled ------------------------------------------------------------------------------------

def test_truncated_mid_message_reads_up_to_the_cut(tmp_path, events_full):
    buf = EVENTS.read_bytes()
    P = scan_frames(buf).positions
    cut_msg = int(P[len(P) // 2])
    path = tmp_path / "cut.ulg"
    path.write_bytes(buf[: cut_msg + 7])
    with pytest.warns(ULogDamageWarning, match=rf"cut\.ulg: truncated: the message at byte {cut_msg} needs"):
        log = read_ulog(path)
    assert log.meta.corruption and f"read the first {cut_msg} of {cut_msg + 7} bytes" in log.meta.corruption[0]
    assert 10.0 < log.duration_s < events_full.duration_s - 5.0
    assert_prefix(log, events_full)
    report = inspect_log(log)
    assert any(w.startswith("file damage: truncated") for w in report["warnings"])


def test_truncated_in_definitions_is_an_error(tmp_path):
    path = tmp_path / "defs_cut.ulg"
    path.write_bytes(EVENTS.read_bytes()[:5000])
    with pytest.raises(LogFormatError, match=r"defs_cut\.ulg: ULog definitions damaged at byte \d+ \(truncated"):
        read_ulog(path)


@pytest.mark.parametrize("where", ["boundary", "inside"])
def test_random_bytes_spliced_in(tmp_path, events_full, where):
    buf = EVENTS.read_bytes()
    P = scan_frames(buf).positions
    rng = np.random.default_rng(7 if where == "boundary" else 8)
    at = int(P[int(len(P) * 0.6)]) + (0 if where == "boundary" else 9)
    path = tmp_path / f"splice_{where}.ulg"
    path.write_bytes(buf[:at] + rng.integers(0, 256, 300, dtype=np.uint8).tobytes() + buf[at:])
    with pytest.warns(ULogDamageWarning, match=r"garbled: invalid message .* at byte \d+.*; 1 damaged region\(s\) "
                                               r"skipped \(\d+ bytes: \[\d+, \d+\)\), the rest read"):
        log = read_ulog(path)
    a, b = map(int, log.meta.corruption[0].split("bytes: [")[1].split(")")[0].split(", "))
    assert at - 2000 < a <= at and at + 300 <= b < at + 300 + 2000  # the skipped region covers the splice
    assert log.signals
    assert_subset(log, events_full)  # no garbage sample got in ...
    for name, sig in events_full.signals.items():  # ... and the data after the splice is read (a damaged
        assert len(sig) - 3 <= len(log.signals[name]) <= len(sig), name.value  # region costs a few samples)
    assert log.duration_s == events_full.duration_s


def test_garbled_definitions_is_an_error(tmp_path):
    buf = EVENTS.read_bytes()
    path = tmp_path / "defs_garbled.ulg"
    path.write_bytes(buf[:300] + bytes(range(200, 256)) * 4 + buf[300:])
    with pytest.raises(LogFormatError, match=r"defs_garbled\.ulg: ULog definitions damaged at byte \d+ \(garbled"):
        read_ulog(path)


# --- time stamps --------------------------------------------------------------------------------------------

def _swap_timestamps(buf: bytearray, offsets: np.ndarray, pairs: list[tuple[int, int]]) -> None:
    for i, j in pairs:
        a, b = offsets[i] + 5, offsets[j] + 5  # after 3-byte header and uint16 msg_id
        buf[a : a + 8], buf[b : b + 8] = buf[b : b + 8], buf[a : a + 8]


def test_a_few_backward_timestamps_are_sorted_with_a_warning(tmp_path, events_full):
    buf = bytearray(EVENTS.read_bytes())
    D = data_messages(bytes(buf), "vehicle_attitude")
    _swap_timestamps(buf, D, [(100, 101), (300, 301), (500, 501)])
    path = tmp_path / "swapped.ulg"
    path.write_bytes(bytes(buf))
    log, warns = read_quiet(path)
    assert any("vehicle_attitude[0]: timestamps go backwards 3 times" in w for w in warns)
    full = events_full[S.ATTITUDE_Q]
    # timestamp_sample was not swapped: attitude is stamped by it, so it is unchanged
    np.testing.assert_array_equal(log[S.ATTITUDE_Q].t_s, full.t_s)
    np.testing.assert_array_equal(log[S.ATTITUDE_Q].values, full.values)


def test_many_backward_timestamps_are_refused(tmp_path):
    buf = bytearray(EVENTS.read_bytes())
    D = data_messages(bytes(buf), "vehicle_attitude")
    _swap_timestamps(buf, D, [(k, k + 1) for k in range(10, 200, 4)])
    path = tmp_path / "scrambled.ulg"
    path.write_bytes(bytes(buf))
    with pytest.raises(LogFormatError, match=r"scrambled\.ulg: vehicle_attitude\[0\]: timestamps go backwards 48 "
                                             r"times .*no usable time base"):
        read_ulog(path)


# --- logs that read fine but cannot serve a mixer fit ---------------------------------------------------------

def test_never_armed_log():
    report = inspect_log(read_ulog(LOGS / "sample.ulg"))
    assert "never armed: the log holds no flight" in report["warnings"]
    assert report["supports"]["fit"]["supported"] is False and "never armed" in report["supports"]["fit"]["missing"]
    assert report["in_air_s"] == 0.0 and report["flights"] == []


def test_ground_only_log(tmp_path):
    """esc_status_log with the land detector patched to 'landed' throughout: armed but never in the air."""
    buf = bytearray(ESC.read_bytes())
    off, ftype = field_offset(ESC, "vehicle_land_detected", "landed")
    assert ftype == "bool"
    for p in data_messages(bytes(buf), "vehicle_land_detected"):
        buf[p + 5 + off] = 1
    path = tmp_path / "ground.ulg"
    path.write_bytes(bytes(buf))
    report = inspect_log(read_ulog(path))
    assert report["armed_s"] > 39 and report["in_air_s"] == 0.0
    assert "armed but never in the air: a ground-only log" in report["warnings"]
    assert any("0.0 s of multicopter flight" in m for m in report["supports"]["fit"]["missing"])


def test_fixed_wing_log(tmp_path):
    buf = bytearray(ESC.read_bytes())
    key = b"\x10int32_t MAV_TYPE"
    i = buf.find(key)
    assert i > 0 and struct.unpack_from("<i", buf, i + len(key))[0] == 2
    struct.pack_into("<i", buf, i + len(key), 1)  # MAV_TYPE_FIXED_WING
    path = tmp_path / "plane.ulg"
    path.write_bytes(bytes(buf))
    log = read_ulog(path)
    assert log.meta.vehicle_type == "fixed_wing"
    report = inspect_log(log)
    assert "vehicle type is fixed_wing: px4mix models multicopter mixers" in report["warnings"]
    for cmd in ("fit", "gap", "sim"):
        assert report["supports"][cmd]["missing"][0] == "vehicle type is fixed_wing, not a multicopter"


def test_vtol_in_fixed_wing_mode(tmp_path):
    buf = bytearray(SMALL.read_bytes())
    off, ftype = field_offset(SMALL, "vehicle_status", "vehicle_type")
    D = data_messages(bytes(buf), "vehicle_status")
    for p in D[5:9]:
        buf[p + 5 + off] = 2  # VEHICLE_TYPE_FIXED_WING
    path = tmp_path / "vtol_fw.ulg"
    path.write_bytes(bytes(buf))
    log = read_ulog(path)
    ref = read_ulog(SMALL)
    t = ref[S.ARMED].t_s
    assert log.segments.fixed_wing == [(pytest.approx(t[5]), pytest.approx(t[9]))]
    report = inspect_log(log)
    assert any(w.startswith("VTOL flew 2.0 s as a fixed wing") for w in report["warnings"])
    assert report["fixed_wing_s"] == pytest.approx(t[9] - t[5], abs=1e-3)


def test_log_without_motor_outputs(tmp_path):
    buf = ESC.read_bytes().replace(b"actuator_outputs", b"actuator_xutputs")  # renames format + subscriptions
    path = tmp_path / "no_motors.ulg"
    path.write_bytes(buf)
    log = read_ulog(path)
    assert not log.has(S.MOTOR_OUTPUT) and not log.has(S.MOTOR_DEMAND)
    report = inspect_log(log)
    assert "no motor outputs in the log: a mixer cannot be fitted from it" in report["warnings"]
    assert "no motor commands (actuator_outputs / actuator_motors or equivalent)" in report["supports"]["fit"]["missing"]
    # gap needs the motor outputs (its residuals are per-rotor thrusts): inspect says what gap will do
    assert report["supports"]["gap"]["supported"] is False
    assert "motor_output" in report["supports"]["gap"]["missing"][0]


def test_input_is_never_modified(tmp_path):
    path = tmp_path / "copy.ulg"
    path.write_bytes(ESC.read_bytes())
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    read_ulog(path)
    assert main(["convert", str(path), "--to", "csv", "--out", str(tmp_path / "copy.csv")]) == 0
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.csv", "copy.ulg"]  # no temp files left


# --- the CLI, called in-process -------------------------------------------------------------------------------

def test_cli_errors_are_one_line_with_exit_codes(tmp_path, capsys):
    png = tmp_path / "photo.ulg"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    assert main(["inspect", str(png)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("px4mix inspect: error: ") and "PNG image" in err[0]
    assert main(["inspect", str(tmp_path / "missing.ulg")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"px4mix inspect: error: {tmp_path / 'missing.ulg'}: no such file"]
    assert main(["convert", str(ESC), "--to", "csv", "--rate", "0", "--out", str(tmp_path / "x.csv")]) == 6
    assert "--rate must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_cli_inspect_json_and_text(capsys):
    assert main(["inspect", "--json", str(ESC)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["format"] == "ulog" and report["rotor_count"] == 4 and report["battery"]["v_min"] == 21.748
    assert main(["inspect", str(ESC)]) == 0
    out = capsys.readouterr().out
    assert "esc_status_log.ulg: ulog log, px4 v1.9.0" in out and "motor_output" in out and "fit        no:" in out


def test_cli_inspect_damaged_file_reads_with_a_warning(tmp_path, capsys):
    buf = ESC.read_bytes()
    P = scan_frames(buf).positions
    path = tmp_path / "cut.ulg"
    path.write_bytes(buf[: int(P[len(P) // 2]) + 10])
    assert main(["inspect", str(path)]) == 0
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("px4mix inspect: warning: ") and "cut.ulg: truncated" in err[0]
    assert "WARNING    file damage: truncated: the message at byte" in captured.out


# --- fuzz: junk spliced in anywhere and the file cut anywhere ----------------------------------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

_FUZZ_BASE_BYTES = 200_000  # a prefix of sample_px4_events.ulg (definitions end near 64 kB) keeps examples fast


def _fuzz_base() -> bytes:
    buf = EVENTS.read_bytes()
    P = scan_frames(buf).positions
    return buf[: int(P[np.searchsorted(P, _FUZZ_BASE_BYTES)])]  # ends on a message boundary: undamaged


class _Quiet:
    def __init__(self, log):
        self.signals, self.meta = log.signals, log.meta

    def __repr__(self) -> str:  # hypothesis prints fixtures in a falsifying example: keep that readable
        return "<undamaged read of the fuzz base>"


@pytest.fixture(scope="module")
def fuzz_base_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("ulog_base") / "base.ulg"
    p.write_bytes(_fuzz_base())
    log, damage = read_quiet(p)
    assert log.meta.corruption == [] and log.duration_s > 2.0
    return _Quiet(log)


# junk that frames like a message: a plausible size and a ULog message type, then any bytes
_ulog_junk = st.builds(lambda size, kind, body: struct.pack("<HB", size, kind) + body, st.integers(0, 300),
                       st.sampled_from(b"ABDFILMOPQRS"), st.binary(max_size=150))


@settings(max_examples=25, deadline=None)
@given(data=st.data(), junk=st.binary(min_size=1, max_size=200) | _ulog_junk)
def test_damaged_ulog_never_breaks_the_reader(tmp_path_factory, fuzz_base_log, data, junk):
    """Either a LogFormatError naming the file, or a read that reports the damage at a byte offset and whose
    every sample is a sample of the undamaged read (junk never becomes samples; after the junk reading resumes). Regression:
    at=90671 junk=b'\\x00' cut=90672 leaves 8 ms of data, where vehicle_acceleration beats sensor_combined
    as the faster specific-force source: a different source, not garbage; at=87537 junk=b'\\x00' cut=87538
    starts the time base 4 ms later (t0_us is the earliest timestamp read), so times are compared as t0 + t_s."""
    base = _fuzz_base()
    at = data.draw(st.integers(0, len(base)), label="at")
    cut = data.draw(st.integers(1, len(base) + len(junk)), label="cut")
    p = tmp_path_factory.mktemp("ulog_fuzz") / "damaged.ulg"
    p.write_bytes((base[:at] + junk + base[at:])[:cut])
    try:
        log, _ = read_quiet(p)
    except LogFormatError as e:
        assert "damaged.ulg" in str(e) and "\n" not in str(e)
        return
    assert all("byte" in c for c in log.meta.corruption)
    assert all(np.all(np.diff(s.t_s) >= 0) for s in log.signals.values())
    # t0 is the earliest timestamp read; a message logged after the cut may carry an earlier one
    shift_s = (log.meta.extra["t0_us"] - fuzz_base_log.meta.extra["t0_us"]) * 1e-6
    # a source picked as "fastest" from a few samples may differ; samples of the same source are a subset
    assert_subset(log, fuzz_base_log, shift_s, same_source_only=True)
