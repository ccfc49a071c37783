"""Regression tests for what the fuzz campaign (tools/fuzz_campaign.py, issue 15) found. Each damaged input is
rebuilt here from a real log in ../shared/logs by the mutation the campaign recorded (never copied into the
repo), or is a small file under tests/data/fuzz/ (run by ``test_kept_reproducers_are_clean``)."""

from __future__ import annotations

import json
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from px4mix.cli import main  # noqa: E402
from px4mix.errors import ConfigError, LogFormatError  # noqa: E402
from px4mix.logs import read_log  # noqa: E402
from px4mix.logs.ulog.reader import read_ulog_params  # noqa: E402
from tools.fuzz import mutate as M  # noqa: E402
from tools.fuzz.targets import TARGETS, Input  # noqa: E402
from tools.fuzz.worker import FAILURES, make_input, run_one, write_input  # noqa: E402

LOGS = ROOT.parent / "shared" / "logs"
EVENTS = LOGS / "px4" / "sample_px4_events.ulg"
DATA = ROOT / "tests" / "data" / "fuzz"
needs_logs = pytest.mark.skipif(not EVENTS.is_file(), reason=f"real logs not found at {LOGS}")


def _read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_log(path)


def _message(data: bytes, typ: bytes, startswith: bytes):
    for off, size, t in M.ulog_messages(data, 200000):
        if t == typ[0] and startswith in data[off + 3: off + 3 + size]:
            return off, size, t
    raise AssertionError(startswith)


def _retype_param(data: bytes, name: str, new_type: str) -> tuple[bytes, int]:
    """The campaign's ``ulog_info_or_param`` 'key type' mutation on one named parameter."""
    off, size, t = _message(data, b"P", f" {name}".encode())
    body = data[off + 3: off + 3 + size]
    klen = body[0]
    key = f"{new_type} {name}".encode()
    return M._replace_msg(data, off, size, t, bytes([len(key)]) + key + body[1 + klen:]), off


@pytest.fixture(scope="module")
def events_full():
    return _read(EVENTS)


@needs_logs
@pytest.mark.parametrize("new_type", ["uint8_t[4]", "int32_t[0]", "char[4]", "bogus"])
def test_param_with_damaged_type_costs_that_parameter_only(tmp_path, events_full, new_type):
    """60 of the issue's 62 internal errors: pyulog hands back raw bytes (or a str for char[]) for a parameter
    whose type a flipped byte changed, and float() of it raised ValueError (ulog.py:343)."""
    data, off = _retype_param(EVENTS.read_bytes(), "THR_MDL_FAC", new_type)
    p = tmp_path / "p.ulg"
    p.write_bytes(data)
    log = _read(p)
    assert "THR_MDL_FAC" not in log.meta.params
    assert len(log.meta.params) == len(events_full.meta.params) - 1
    assert any(f"parameter THR_MDL_FAC (message at byte {off})" in c for c in log.meta.corruption)
    for name, sig in events_full.signals.items():  # the data section is untouched, so every signal reads whole
        np.testing.assert_array_equal(log.signals[name].values, sig.values)
    params = read_ulog_params(p)  # the vehicle path (`--vehicle LOG.ulg`) had the same float() crash
    assert "THR_MDL_FAC" not in params and params["CA_ROTOR0_CT"] == events_full.meta.params["CA_ROTOR0_CT"]


@needs_logs
def test_format_without_timestamp_skips_that_topic_and_reads_the_rest(tmp_path, events_full):
    """2 of the 62: a damaged format definition without a timestamp field raised KeyError('timestamp')
    (ulog.py:246); pyulog also stopped parsing the whole data section at that topic's first message."""
    data = EVENTS.read_bytes()
    off, size, t = _message(data, b"F", b"vehicle_angular_velocity:")
    text = data[off + 3: off + 3 + size].replace(b"uint64_t timestamp;", b"uint64_t timestamq;", 1)
    p = tmp_path / "f.ulg"
    p.write_bytes(M._replace_msg(data, off, size, t, text))
    log = _read(p)
    assert log.meta.corruption == [f"format definition of vehicle_angular_velocity at byte {off} has no uint64_t "
                                   "timestamp field: topic skipped"]
    lost = set(events_full.signals) - set(log.signals)
    assert [s.value for s in lost] == ["angular_acceleration_frd"]  # only what that topic alone provides
    for name in ("motor_output", "thrust_setpoint", "attitude_q", "battery_voltage"):
        from px4mix.flightlog import SignalName

        s = SignalName(name)
        np.testing.assert_array_equal(log.signals[s].values, events_full.signals[s].values)


@needs_logs
@pytest.mark.parametrize("damage", ["junk", "duplicate", "zeros"])
def test_a_damaged_data_region_costs_that_region_only(tmp_path, events_full, damage):
    """The campaign's ULog damage (random bytes, duplicated and zeroed ranges in the data section): reading
    resumes where the framing does, so the data after the damage is read; no sample is invented (every sample
    is one of the undamaged read) and a duplicated range adds no stale samples. Before, everything after the
    first damaged byte was lost."""
    from px4mix.logs.ulog.reader import scan_frames

    src = EVENTS.read_bytes()
    P = scan_frames(src).positions
    a, b = int(P[int(len(P) * 0.5)]), int(P[int(len(P) * 0.55)])
    data = {"junk": src[:a + 5] + bytes(range(256)) * 3 + src[a + 5:], "duplicate": src[:b] + src[a + 5:b] + src[b:],
            "zeros": src[:a + 5] + bytes(4000) + src[a + 4005:]}[damage]
    p = tmp_path / "d.ulg"
    p.write_bytes(data)
    log = _read(p)
    assert "damaged region(s) skipped" in log.meta.corruption[0] and "the rest read" in log.meta.corruption[0]
    lost = 0
    for name, ref in events_full.signals.items():
        got = log.signals[name]
        idx = np.searchsorted(ref.t_s, got.t_s)
        assert np.array_equal(ref.t_s[idx], got.t_s) and np.array_equal(ref.values[idx], got.values, equal_nan=True), name
        lost += len(ref) - len(got)
    assert log.duration_s == events_full.duration_s
    assert lost <= {"junk": 5, "duplicate": 5, "zeros": 200}[damage], lost


@needs_logs
def test_cli_reports_damaged_params_and_exits_0_not_1(tmp_path, capsys):
    data, _ = _retype_param(EVENTS.read_bytes(), "MPC_THR_HOVER", "uint8_t[4]")
    p = tmp_path / "p.ulg"
    p.write_bytes(data)
    before = p.read_bytes()
    assert main(["-q", "inspect", str(p)]) == 0
    assert p.read_bytes() == before  # inputs are never modified


@needs_logs
def test_damaged_definitions_do_not_hang_the_parameter_reader(tmp_path):
    """pyulog's definitions loop steps back over an unknown message and can spin forever on a truncated one;
    the campaign's vehicle target hung there (seed 15: quadrotor_local.ulg definitions + 20 kB, bytes
    [20103, 20109) duplicated at 90332). The framing scan now cuts the definitions at the damage first."""
    data = (LOGS / "px4" / "quadrotor_local.ulg").read_bytes()
    msgs = M.ulog_messages(data, 200000)
    defs_end = next(o for o, s, t in msgs if t in b"ADL")
    head = data[: defs_end + 20000]
    head = head[:90332] + head[20103:20109] + head[90332:]
    p = tmp_path / "v.ulg"
    p.write_bytes(head)
    outcome, det = run_one(TARGETS["vehicle"], p, 20.0)
    assert outcome == "ok", det
    params = read_ulog_params(p)
    assert len(params) > 100  # the parameters before the damage


def _scenario(tmp_path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("body, match", [
    ("vehicle = 0.0\n[[mission]]\ntype = 'land'\n", r"vehicle must be a preset name or a file path, got 0.0"),
    ("mission = ['x']\n", r"mission\[0\]: must be a table with a type, got str"),
    ("[[mission]]\ntype = [1, 2]\n", r"mission\[0\]: unknown type \[1, 2\]"),
    ("[[mission]]\ntype = 'waypoints'\npoints = [[0.0, -9223372036854775808, 5.0]]\n",
     r"mission\[0\] \(waypoints\): points must be"),
    ("[[mission]]\ntype = 'hover'\nduration_s = 1e300\n", r"hover\): duration_s must be a finite number"),
    ("[[mission]]\ntype = 'hover'\nduration_s = 90000.0\n", r"longer than 21600 s of simulated time"),
    ("[[mission]]\ntype = 'doublet'\naxis = 'roll'\namplitude = 1.0\nrepeats = 90000\npause_s = 1.0\n",
     r"longer than 21600 s"),
    ("[[mission]]\ntype = 'figure8'\nsize_m = 0.0\n", r"size_m must be > 0"),
    ("[physics]\nrate_hz = nan\n[[mission]]\ntype = 'land'\n", r"\[physics\] rate_hz must be a finite number"),
    ("seed = 1e308\n[[mission]]\ntype = 'land'\n", r"seed must be an integer"),
    ("[initial]\nnorth_east_m = [1.0]\n[[mission]]\ntype = 'land'\n", r"north_east_m must be \[n, e\]"),
    ("effects = 3\n[[mission]]\ntype = 'land'\n", r"effects must be an array"),
    ("[logging]\nsensor_combined = inf\n[[mission]]\ntype = 'land'\n", r"sensor_combined must be a rate"),
])
def test_scenario_values_are_validated_where_they_enter(tmp_path, body, match):
    """The campaign's scenario target: non-table segments, unhashable types, NaN physics, a waypoint at -2^63 m
    (a 2 GB setpoint array: a MemoryError) are each one ConfigError (exit 6) naming the file and key."""
    from px4mix.sim.scenario import compile_mission, load_scenario

    p = _scenario(tmp_path, body)
    with pytest.raises(ConfigError, match=match) as e:
        compile_mission(load_scenario(p), 0.004)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("body, match", [
    ("preset = ['sih_quadx']\n", r"'preset' must be a preset name, got list"),
    ("[params]\nSIH_MASS = 'heavy'\n", r"\[params\] SIH_MASS must be a finite number"),
    ("params = 3\n", r"'params' must be a table"),
    ("[extra]\nrotor_radius_m = [1, 2]\n", r"\[extra\] rotor_radius_m must be a finite number"),
])
def test_vehicle_toml_types_are_validated(tmp_path, body, match):
    from px4mix.vehicle import load_vehicle

    p = tmp_path / "v.toml"
    p.write_text(body)
    with pytest.raises(ConfigError, match=match):
        load_vehicle(p)


def test_error_quoting_file_content_stays_one_line(tmp_path):
    """The campaign's csv target (seed 15, #254): an unbalanced quote in the header swallowed the following lines
    into one column name, and the error quoting it spanned many lines (outcome bad_message)."""
    from px4mix.logs.csv.reader import read_csv_log

    p = tmp_path / "q.csv"
    p.write_text('t_s,angular_velocity_frd.x,"angular_velocity_frd.y,angular_velocity_frd.z\n0.0,1,2",3\n0.1,1,2,3\n')
    with pytest.raises(LogFormatError, match=r"signal 'angular_velocity_frd' needs columns") as e:
        read_csv_log(p)
    assert "\n" not in str(e.value) and len(str(e.value)) < 400
    p.write_text("t_s,battery_voltage.v\n0.0,12\n0.1,\"1\n2\"\n")
    with pytest.raises(LogFormatError, match=r"is not a number") as e:
        read_csv_log(p)
    assert "\n" not in str(e.value)


_ACSL_MAP = {"time": {"column": "t"}, "signals": {"battery_voltage": {"columns": ["v"]}}}


@pytest.mark.parametrize("patch, match", [
    ({"format": {"header_row": [[1, 2], [3]]}}, r"\[format\] header_row must be an integer >= 0"),
    ({"extra": 3}, r"\[extra\] must be a table"),
    ({"signals": {"battery_voltage": 1e-300}}, r"\[signals.battery_voltage\] must be a table"),
    ({"signals": []}, r"\[signals\] must hold one"),
    ({"signals": {"battery_voltage": {"columns": 1000000}}}, r"columns must be a list of column names"),
    ({"signals": {"battery_voltage": {"columns": ["v"], "scale": "x"}}}, r"scale must be a finite number"),
    ({"time": {"column": "t", "scale": float("nan")}}, r"\[time\] scale must be a finite non-zero number"),
    ({"format": {"line_prefix": "(["}}, r"line_prefix is not a regular expression"),
    ({"meta": {"rotor_count": 1e9}}, r"rotor_count must be an integer in 1..64"),
])
def test_csv_mapping_is_validated_where_it_enters(tmp_path, patch, match):
    from px4mix.logs.csv.reader import read_csv_log

    p = tmp_path / "x.csv"
    p.write_text("t,v\n0.0,12.0\n0.1,12.1\n")
    with pytest.raises(ConfigError, match=match):
        read_csv_log(p, mapping={**_ACSL_MAP, **patch})


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    from px4mix.export import export_model
    from px4mix.export.examples import paper_nn_artifact, sample_inputs
    from px4mix.models.artifact import save_artifact

    d = tmp_path_factory.mktemp("fz_export")
    save_artifact(d / "m", paper_nn_artifact())
    return export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1), onnx=False).directory


def _damaged_export(export_dir, tmp_path, name, fn, fix_hash=True):
    import hashlib

    d = tmp_path / "e"
    shutil.copytree(export_dir, d)
    meta = json.loads((d / "export.json").read_text())
    if name == "export.json":
        (d / name).write_text(json.dumps(fn(meta)))
        return d
    f = d / name
    f.write_bytes(fn(f.read_bytes()))
    if fix_hash and name in meta["files"]:
        meta["files"][name] = hashlib.sha256(f.read_bytes()).hexdigest()
        (d / "export.json").write_text(json.dumps(meta))
    return d


@pytest.mark.parametrize("name, fn, match", [
    ("heldout.npz", lambda b: b[:-59], r"heldout.npz: unreadable held-out inputs"),
    ("model/weights.npz", lambda b: b[:3744] + b[3756:], r"weights.npz: unreadable weights"),
    ("export.json", lambda m: {**m, "plan": {**m["plan"], "n_motors": 4_000_000}}, r"bad plan: n_motors 4000000"),
    ("export.json", lambda m: [m], r"not a px4mix export \(a JSON list"),
    ("export.json", lambda m: {**m, "plan": {**m["plan"], "out_frac": 10**30}}, r"bad plan"),
    ("export.json", lambda m: {**m, "files": [1]}, r"'files' must map file names"),
])
def test_damaged_export_directories_are_one_clean_error(export_dir, tmp_path, name, fn, match):
    """verify's input: a damaged .npz (BadZipFile, OSError), an absurd n_motors (MemoryError) or an int too big
    for int64 (OverflowError) are LogFormatError (exit 4), found where the directory is loaded."""
    from px4mix.export.verify import load_checked_export

    d = _damaged_export(export_dir, tmp_path, name, fn)
    with pytest.raises(LogFormatError, match=match):
        load_checked_export(d)


def test_kept_reproducers_are_clean(tmp_path):
    """Every reproducer kept under tests/data/fuzz/ (small, px4mix-made files) now ends ok or in a clean error."""
    manifest = json.loads((DATA / "manifest.json").read_text())
    assert manifest
    for entry in manifest:
        files = {k: (DATA / v).read_bytes() for k, v in entry["files"].items()}
        path = write_input(Input(files, entry["main"]), tmp_path / entry["id"])
        outcome, det = run_one(TARGETS[entry["target"]], path, 20.0)
        assert outcome not in FAILURES, (entry, det)
        assert outcome == entry["expect"], (entry, outcome, det)


# (target, index) of campaign inputs (seed 15) that failed, regenerated by the campaign's own generator
CAMPAIGN_FINDINGS = [
    ("ulog", 1766, "hang: CA_ROTOR_COUNT=2139081118 from a hostile 'P' value made motor mapping loop over 2^31 rotors"),
    ("dataflash", 677, "KeyError('CTUN'): a damaged FMT renamed another type; the decode used a by-name lookup"),
    ("dataflash", 1071, "KeyError('BAT'): the same"),
    ("export", 472, "OverflowError: an input offset of 1e20 gave an int16 code range beyond int64"),
    ("ulog", 3170, "OverflowError: a timestamp near 2^64 became the time base and overflowed int64 arithmetic"),
    ("export", 702, "ValueError (matmul): a weight deleted from layers[1] broke the layer chain's shapes"),
    ("scenario", 1159, "ValueError: an effect's start = 'aaaa...' reached float() in make_effect"),
    ("export", 875, "ValueError (matmul): the layer chain again"),
    ("scenario", 1297, "OSError: vehicle = 'aaa...' (2000 characters): File name too long from Path.exists"),
    ("ulog", 5135, "RecursionError: a format whose field has its own type (esc_status in esc_status)"),
    ("export", 1464, "AttributeError: export.json 'output' not a table"),
    ("ulog", 2473, "memory: float[65535] in an unmapped format made pyulog build a 70 MB field list (19x the file)"),
    # the 100,000-input run (session 3's list)
    ("csv_mapped", 3535, "TypeError at csv/reader.py:239: np.isfinite of a TOML integer beyond int64 (scale 1e20)"),
    ("csv_mapped", 3865, "OverflowError at csv/reader.py:196: a 170-digit integer cell kept as a Python int"),
    ("csv_mapped", 6204, "OverflowError at csv/reader.py:196: the same in a mapped signal column"),
    ("dataflash", 1781, "hang: an FMT record with Length 0 made pymavlink's parser step back to the same header"),
    ("dataflash", 11741, "hang: the same (FMT at byte 5251)"),
    ("export", 2355, "ValueError at export/intref.py:52: alloc.W with a row deleted (3 columns for 4 wrench inputs)"),
    ("export", 3921, "ValueError at export/intref.py:52: the same"),
    ("export", 4728, "ValueError at export/intref.py:52: the same"),
    ("export", 6974, "ValueError at export/intref.py:52: the same"),
    ("export", 3746, "ValueError at models/artifact.py:149: model.json output range of 5 values"),
    ("export", 6068, "KeyError at export/exporter.py:217: export.json without format_version"),
    ("export_build", 232, "UnicodeDecodeError at export/build.py:28: gcc quoting a damaged header"),
    ("export_build", 403, "UnicodeDecodeError at export/build.py:28: gcc quoting a damaged .c"),
    ("export_build", 243, "UnicodeDecodeError at export/build.py:28: the same (64 random bytes in the .c)"),
    ("export_build", 260, "UnicodeDecodeError at export/build.py:28: the same (7 random bytes in the .h)"),
    ("export_build", 321, "UnicodeDecodeError at export/build.py:28: the same (the _px4.h header)"),
    ("export_build", 333, "UnicodeDecodeError at export/build.py:28: the same (the _px4.h header)"),
    ("vehicle", 6389, "LinAlgError at vehicle.py:328: matrix_rank of a wrench matrix with a zero rotor axis (NaN)"),
]


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fz_corpus")  # generated seeds (canonical CSV, export) built once


# the fresh campaign (seed 16, session 3)
CAMPAIGN16_FINDINGS = [
    ("ulog", 284, "memory 138x (355 MB for 2.5 MB) and RecursionError for the whole file: vehicle_local_position "
                  "nesting its own type; pyulog flattened it to the recursion limit"),
    ("ulog", 3148, "7.8 s CPU and 99.8 % of the log lost: a subscription's msg_id damaged (ulog_subscription)"),
    ("dataflash", 700, "1.3 s CPU for 80 kB: PARM FMT format damaged, pymavlink's init_clock quadratic in PARMs"),
    ("dataflash", 1503, "1.3 s CPU for 20 kB: the same"),
    ("dataflash", 6139, "IndexError at dataflash/damage.py:98 (after the filler fix): the GPS FMT given filler kept "
                        "its 13 column names; pymavlink's init_clock read GPS.TimeUS past the 5 filler fields"),
]


# session 4: the campaign's silent-loss check (a damaged log reading far fewer samples than its undamaged copy,
# with no report), seed 17
CAMPAIGN17_FINDINGS = [
    ("ulog", 303, "silent loss of 48 %: sensor_combined's subscription renumbered to multi_id 9, so no instance 0; "
                  "specific force and the IMU gyro were dropped without a word"),
]


@needs_logs
@pytest.mark.parametrize("seed, target, index, what", [(15, *f) for f in CAMPAIGN_FINDINGS]
                         + [(16, *f) for f in CAMPAIGN16_FINDINGS] + [(17, *f) for f in CAMPAIGN17_FINDINGS])
def test_campaign_findings_are_clean_now(tmp_path, corpus_dir, seed, target, index, what):
    """Each input the campaigns (seeds 15, 16, 17) found failing, rebuilt from its (seed, target, index)."""
    t = TARGETS[target]
    inp = make_input(t, seed, index, t.corpus(corpus_dir))
    path = write_input(inp, tmp_path / "in")
    from tools.fuzz.worker import _digest, check_after_run, peak_rss, reset_peak

    digest = _digest(tmp_path / "in")
    rss0 = reset_peak()
    outcome, det = run_one(t, path, 20.0)
    outcome, det = check_after_run(t, inp, outcome, det, tmp_path / "in", digest, tmp_path / "clean", 20.0)
    assert outcome in ("ok", "clean"), (what, inp.recipe, det)
    if inp.size > 1 << 20:  # the memory target on the big inputs: peak <= 10x the input size
        assert peak_rss() - rss0 <= 10 * inp.size, what


# --- session 3: what the 100,000-input run (seed 15) left ---------------------------------------------------------

DF171 = LOGS / "ardupilot" / "log171.bin"


@needs_logs
def test_dataflash_fmt_shorter_than_its_header_costs_that_type_only(tmp_path):
    """dataflash #1781: log171.bin's first 20 kB with bytes [805, 836) zeroed leave the POWR FMT record at 801
    with Length 0; pymavlink's parser advanced by length - 3 = -3 bytes and looped for ever in init_clock. Now the
    record is taken out (of a private copy) before pymavlink sees the file, the POWR messages are skipped and
    every other message is read, including those after the first POWR (where pymavlink's indexer used to stop)."""
    src = DF171.read_bytes()[:20000]
    (tmp_path / "ok.bin").write_bytes(src)
    p = tmp_path / "d.bin"
    p.write_bytes(src[:805] + bytes(31) + src[836:])
    before = p.read_bytes()
    outcome, det = run_one(TARGETS["dataflash"], p, 20.0)
    assert outcome == "ok", det
    log, ref = _read(p), _read(tmp_path / "ok.bin")
    assert p.read_bytes() == before
    assert log.meta.corruption[0] == ("corrupt FMT record for '' at byte offset 801: length 0 is under the 3-byte "
                                      "message header; its messages not read")
    assert any("type no FMT record defines (137), first at byte offset 18143" in c for c in log.meta.corruption)
    assert len(log.meta.params) == len(ref.meta.params) == 491
    for name in ("specific_force_frd", "angular_velocity_frd", "attitude_q", "motor_output"):
        from px4mix.flightlog import SignalName

        s = SignalName(name)
        assert len(ref.signals[s]) > 1
        np.testing.assert_array_equal(log.signals[s].values, ref.signals[s].values)


@pytest.fixture(scope="module")
def df171_full():
    return _read(DF171)


@needs_logs
def test_dataflash_header_of_an_undefined_type_costs_that_message_only(tmp_path, df171_full):
    """One flipped type byte half-way through log171.bin (a type no FMT defines): pymavlink's C indexer stops at
    such a header, and the second half of the flight (121 of 243 s) was lost as 'trailing garbage'. Now only
    that message is lost."""
    data = bytearray(DF171.read_bytes())
    at = data.find(b"\xa3\x95", len(data) // 2)
    assert data[at + 2] == 134  # an IMU message
    data[at + 2] = 7  # undefined in this log
    p = tmp_path / "flip.bin"
    p.write_bytes(bytes(data))
    log = _read(p)
    assert log.duration_s == df171_full.duration_s
    assert log.meta.corruption[0].startswith(f"corrupt data: 1 message header(s) of a type no FMT record defines (7), "
                                             f"first at byte offset {at}")
    for s, ref in df171_full.signals.items():
        got = log.signals[s]
        lost = len(ref) - len(got)
        assert 0 <= lost <= 1, (s, lost)  # the damaged IMU message at most
        idx = np.searchsorted(ref.t_s, got.t_s)
        np.testing.assert_array_equal(ref.values[idx], got.values)


def test_csv_integer_beyond_float_range_is_one_clean_error(tmp_path):
    """csv_mapped #3865 / #6204: pandas keeps an integer cell beyond 64 bits as a Python int, and one beyond
    float range made pd.to_numeric raise OverflowError. csv_mapped #3535: a TOML integer scale beyond int64
    (1e20) made np.isfinite raise TypeError; it is a valid number, and one beyond float range is refused."""
    from px4mix.logs.csv.reader import read_csv_log

    p = tmp_path / "x.csv"
    p.write_text("t,v\n0.0,12\n0.1," + "9" * 400 + "\n0.2,12\n")  # integers: pandas keeps the big one as int
    with pytest.raises(LogFormatError, match=r"x.csv: column 'v' line 3: '9999.*' is beyond the float range") as e:
        read_csv_log(p, mapping=_ACSL_MAP)
    assert "\n" not in str(e.value) and len(str(e.value)) < 300
    p.write_text("t,v\n0.0,12.0\n0.1,12.5\n")
    m = {**_ACSL_MAP, "signals": {"battery_voltage": {"columns": ["v"], "scale": 10**20}}}
    log = read_csv_log(p, mapping=m)
    from px4mix.flightlog import SignalName

    np.testing.assert_allclose(log.signals[SignalName.BATTERY_VOLTAGE].values[:, 0], [12.0e20, 12.5e20])
    m["signals"]["battery_voltage"]["scale"] = 10**400
    with pytest.raises(ConfigError, match=r"scale must be a finite number"):
        read_csv_log(p, mapping=m)


@pytest.mark.parametrize("name, fn, match", [
    ("export.json", lambda m: {**m, "plan": {**m["plan"], "alloc": {**m["plan"]["alloc"], "W": m["plan"]["alloc"]["W"][:1] + m["plan"]["alloc"]["W"][2:]}}},
     r"bad plan: alloc: takes 3 inputs, the previous stage gives 4"),
    ("export.json", lambda m: {k: v for k, v in m.items() if k != "format_version"}, r"no format_version"),
    ("export.json", lambda m: {**m, "plan": {**m["plan"], "layers": []}}, r"bad plan: no layers"),
    ("export.json", lambda m: {**m, "plan": {**m["plan"], "inputs_u": m["plan"]["inputs_u"] * 2}},
     r"bad plan: 8 wrench inputs, the kernel takes 4"),
    ("model/model.json", lambda b: b.replace(b'"range": [', b'"range": [0.5, 0.7, '), r"model.json 'output' needs"),
    ("model/model.json", lambda b: b.replace(b'"scale": 0.', b'"scale": 1' + b"0" * 400 + b', "x": 0.'),
     r"model.json 'output' needs finite offset and scale"),
])
def test_damaged_plan_shapes_and_model_output_are_clean(export_dir, tmp_path, name, fn, match):
    """export #2355, #3921, #4728, #6974 (a row of alloc.W deleted: a 4x3 matrix met 4 wrench codes in intref's
    matmul), #6068 (no format_version: a KeyError building the 'newer' message) and #3746 (model.json's output
    range of 5 values unpacked into lo, hi in forward) are LogFormatError (exit 4) where the directory is loaded."""
    from px4mix.export.verify import load_checked_export

    d = _damaged_export(export_dir, tmp_path, name, fn)
    with pytest.raises(LogFormatError, match=match) as e:
        load_checked_export(d)
    assert e.value.exit_code == 4 and "\n" not in str(e.value)


def test_damaged_c_source_fails_verification_in_one_line(export_dir, tmp_path):
    """export_build #232 .. #403: random bytes in a C file (hash updated) made gcc quote invalid UTF-8, and
    reading its output as text raised UnicodeDecodeError (build.py:28). Now the failed compile is the report."""
    from px4mix.export.verify import VerifyOptions, verify

    d = _damaged_export(export_dir, tmp_path, "px4mix_mixer.c", lambda b: b[:16258] + b'"' + bytes(range(128, 256)) + b[16258:])
    rep = verify(d, VerifyOptions(n_vectors=200, sanitizer_vectors=20, targets=()))
    assert rep["ok"] is False and rep["host"]["bit_exact"] is False
    err = rep["host"]["error"]
    assert err.startswith("strict C99 compile failed: ") and "missing terminating" in err
    assert "\n" not in err and "\ufffd" in err  # gcc quoted the damaged line: its bytes are replaced, not decoded


@pytest.mark.parametrize("patch, match", [
    ({"CA_ROTOR2_AZ": 0.0, "CA_ROTOR2_AX": 0.0, "CA_ROTOR2_AY": 0.0}, r"rotor 2 \(CA_ROTOR2_\*\).*axis not zero"),
    ({"CA_ROTOR0_PX": 1e300}, r"rotor 0 \(CA_ROTOR0_\*\): position and axis components must be within \+-100"),
    ({"CA_ROTOR3_KM": 50.0}, r"rotor 3 .*\|KM\| <= 1"),
])
def test_hostile_rotor_geometry_is_a_config_error(patch, match):
    """vehicle #6389: a hostile CA_ROTOR6_AZ in a ULog's parameters left rotor 6 with a zero axis; normalising it
    gave NaN and np.linalg.matrix_rank raised LinAlgError (vehicle.py:328). PX4's own parameter bounds now apply."""
    from px4mix.vehicle import vehicle_from_params

    params = {"CA_ROTOR_COUNT": 4}
    for i, (x, y, km) in enumerate([(0.15, 0.25, 0.05), (-0.15, -0.25, 0.05), (0.15, -0.25, -0.05), (-0.15, 0.25, -0.05)]):
        params.update({f"CA_ROTOR{i}_PX": x, f"CA_ROTOR{i}_PY": y, f"CA_ROTOR{i}_KM": km})
    assert vehicle_from_params(params).rotor_count == 4
    with pytest.raises(ConfigError, match=match) as e:
        vehicle_from_params({**params, **patch})
    assert e.value.exit_code == 6


@needs_logs
def test_format_nesting_its_own_type_costs_the_topics_nesting_it(tmp_path, events_full):
    """seed 16 ulog #284 (and seed 15 #5135): a damaged field type naming its own format made pyulog flatten it
    until the recursion limit: hundreds of MB for a few MB of log, then RecursionError for the whole file. The
    format is renamed in an in-memory copy, so only the topic nesting it is lost."""
    from px4mix.flightlog import SignalName
    from tools.fuzz.worker import peak_rss, reset_peak

    data = EVENTS.read_bytes()
    off, size, t = _message(data, b"F", b"vehicle_local_position:")
    text = data[off + 3: off + 3 + size]
    field = next(f for f in text.split(b":", 1)[1].split(b";") if f.startswith(b"float "))
    text = text.replace(field, b"vehicle_local_position" + field[5:], 1)
    p = tmp_path / "n.ulg"
    p.write_bytes(M._replace_msg(data, off, size, t, text))
    rss0 = reset_peak()
    log = _read(p)
    assert peak_rss() - rss0 <= 10 * p.stat().st_size
    assert log.meta.corruption == [f"format definition of vehicle_local_position at byte {off} nests its own type: "
                                   "vehicle_local_position skipped"]
    lost = {s.value for s in set(events_full.signals) - set(log.signals)}
    assert lost == {"position_ned", "velocity_ned", "acceleration_ned", "distance_to_ground"}  # that topic's
    for s in map(SignalName, ("motor_output", "attitude_q", "angular_velocity_frd")):
        np.testing.assert_array_equal(log.signals[s].values, events_full.signals[s].values)


def test_format_cycles_through_other_formats():
    """A -> B -> A is a cycle as much as A -> A; C nests A and is lost with it; D is untouched."""
    from px4mix.logs.ulog.nesting import format_cycles, rename_formats

    msgs = [b"A:uint64_t timestamp;B b;", b"B:float x;A[2] a;", b"C:uint64_t timestamp;A a;", b"D:uint64_t timestamp;"]
    head, pos = bytearray(), []
    for m in msgs:
        pos.append(len(head))
        head += len(m).to_bytes(2, "little") + b"F" + m
    cyc = format_cycles(bytes(head), pos)
    assert cyc == {"A": (pos[0], ["A", "B", "C"]), "B": (pos[1], ["A", "B", "C"])}
    rename_formats(head, cyc)
    assert bytes(head[pos[0] + 3: pos[0] + 5]) == b"#:" and bytes(head[pos[1] + 3: pos[1] + 5]) == b"#:"
    assert format_cycles(bytes(head), pos) == {}


@needs_logs
def test_damaged_subscription_costs_that_topic_only(tmp_path, events_full):
    """seed 16 ulog #3148: a subscription ('A') with a damaged msg_id left its data messages without one; the
    framing scan took the first of them for damage and, as that topic's messages were in every resync chain,
    tried ~23,000 resync points (7.8 s of CPU) and then dropped everything after byte 7521 (99.8 % of the log).
    pyulog skips such messages itself: now they cost that topic only and are reported once."""
    import time

    from px4mix.flightlog import SignalName
    from px4mix.logs.ulog.reader import scan_frames

    data = bytearray(EVENTS.read_bytes())
    msgs = M.ulog_messages(bytes(data), 200000)
    off = next(o for o, s, t in msgs if t == ord("A") and data[o + 6: o + 3 + s] == b"vehicle_torque_setpoint")
    old_id = data[off + 4] | (data[off + 5] << 8)
    data[off + 4: off + 6] = (4000).to_bytes(2, "little")  # no topic has it
    p = tmp_path / "a.ulg"
    p.write_bytes(bytes(data))
    scan = scan_frames(p)
    assert scan.damage_offset is None and scan.orphans[0][0] == old_id and scan.orphans[0][1] > 100
    c0 = time.process_time()
    log = _read(p)
    assert time.process_time() - c0 < 5.0
    assert log.meta.corruption == [f"{scan.orphans[0][1]} data messages of msg_id {old_id} (first at byte "
                                   f"{scan.orphans[0][2]}) have no subscription (a damaged 'A' message): that topic "
                                   "skipped"]
    assert {s.value for s in set(events_full.signals) - set(log.signals)} == {"torque_setpoint"}
    for s in set(log.signals):
        np.testing.assert_array_equal(log.signals[s].values, events_full.signals[s].values)


@needs_logs
def test_dataflash_fmt_length_its_fields_do_not_take_costs_linear_time(tmp_path, monkeypatch):
    """seed 16 dataflash #700, #1503: the PARM FMT's Format damaged to 16 'c' (32 bytes for a 23-byte message):
    pymavlink failed to unpack every PARM and its recv_match in init_clock walked on from each one, 122,000
    parses (1.3 s of CPU for 20 kB; quadratic in the number of parameters). Its Format is now filler of the
    right length in the private copy: pymavlink parses each message once, the type is skipped as before."""
    from pymavlink import DFReader

    data = bytearray(DF171.read_bytes()[:20000])
    data[89 + 9: 89 + 25] = b"c" * 16
    p = tmp_path / "parm.bin"
    p.write_bytes(bytes(data))
    calls = 0
    orig = DFReader.DFReader_binary._parse_next

    def counted(self):
        nonlocal calls
        calls += 1
        return orig(self)

    monkeypatch.setattr(DFReader.DFReader_binary, "_parse_next", counted)
    log = _read(p)
    assert calls < 3000, calls  # ~660 messages in the file
    assert "corrupt FMT record for PARM at byte offset 89: 16 format chars for 2 columns; 491 PARM messages not read" \
        in log.meta.corruption
    assert log.meta.params == {} and len(log.signals) == 10
