"""ULog writer, format level: every PX4 topic written with random values and read back by pyulog field by field,
plus params, info, logged strings, dropouts, multi-instance topics, byte-exact layout, atomicity and bad input."""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
import sys

import numpy as np
import pytest
from pyulog import ULog

from px4mix.errors import ConfigError
from px4mix.logs.px4.formats import PX4_FORMATS, PX4_TOPIC_FORMATS
from px4mix.logs.ulog.writer import LogLevel, ULogFormat, ULogWriter

START_US = 5_000_000


def flatten(arr: np.ndarray, prefix: str = "") -> dict[str, np.ndarray]:
    """Structured array -> columns named the way pyulog names them (``q[0]``, ``esc[3].esc_rpm``)."""
    out = {}
    for name in arr.dtype.names:
        col = arr[name]
        sub_shape = arr.dtype.fields[name][0].shape
        base = arr.dtype.fields[name][0].base
        if sub_shape:
            for i in range(sub_shape[0]):
                item = col[:, i]
                if base.names:
                    out.update(flatten(item, f"{prefix}{name}[{i}]."))
                else:
                    out[f"{prefix}{name}[{i}]"] = item
        elif base.names:
            out.update(flatten(col, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = col
    return out


def random_records(dtype: np.dtype, t_us: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random values for every leaf field (padding stays zero); timestamps as given."""
    arr = np.zeros(t_us.size, dtype=dtype)
    raw = arr.view(np.uint8).reshape(t_us.size, dtype.itemsize)
    raw[:] = rng.integers(0, 256, size=raw.shape, dtype=np.uint8)

    def fix(view):
        for name in view.dtype.names:
            sub = view[name]
            if name.startswith("_padding"):
                sub[...] = 0
            elif sub.dtype.names:
                fix(sub)
            elif sub.dtype.kind == "b":
                sub[...] = rng.integers(0, 2, size=sub.shape).astype(bool)
            elif sub.dtype.kind == "f":
                sub[...] = rng.normal(scale=100.0, size=sub.shape)
    fix(arr)
    arr["timestamp"] = t_us
    return arr


def raw_messages(path) -> list[tuple[str, bytes]]:
    data = open(path, "rb").read()
    i, out = 16, []
    while i < len(data):
        size, typ = struct.unpack_from("<HB", data, i)
        out.append((chr(typ), data[i + 3:i + 3 + size]))
        i += 3 + size
    assert i == len(data)
    return out


@pytest.fixture(scope="module")
def every_topic(tmp_path_factory):
    """A file with every PX4 topic (two battery_status instances), params, info, strings, dropouts."""
    path = tmp_path_factory.mktemp("ulog") / "every_topic.ulg"
    rng = np.random.default_rng(42)
    written: dict[tuple[str, int], np.ndarray] = {}
    with ULogWriter(path, start_timestamp_us=START_US, formats=PX4_FORMATS.values()) as w:
        w.add_info("sys_name", "PX4")
        w.add_info("ver_hw", "PX4MIX_TEST")
        w.add_info("sys_uuid", "0123456789abcdef")
        w.add_info("ver_sw_release", 0x010F00FF, "uint32_t")
        w.add_info("time_ref_utc", -3600)
        w.add_info("test_double", 0.1)
        w.add_info_multiple("perf_counter_preflight", ["part one, ", "part two"])
        w.add_parameter("CA_ROTOR_COUNT", 4)
        w.add_parameter("MC_AIRMODE", np.int64(2))
        w.add_parameter("THR_MDL_FAC", 0.3)
        w.add_parameter("SIH_MASS", np.float64(1.25))
        ids = {}
        for k, topic in enumerate(PX4_TOPIC_FORMATS):
            ids[(topic, 0)] = w.add_subscription(topic)
        ids[("battery_status", 1)] = w.add_subscription("battery_status", 1)
        for (topic, inst), msg_id in ids.items():
            period_us = 4000 + 1000 * (msg_id % 5)  # 250 .. 125 Hz, different per topic
            t = START_US + 1000 * inst + period_us * np.arange(200, dtype=np.uint64)
            arr = random_records(w.dtype_of(topic), t, rng)
            # two batches: the stream must continue seamlessly
            w.write_data(msg_id, arr[:120])
            w.write_data(msg_id, arr[120:])
            written[(topic, inst)] = arr
        w.add_logged_string(LogLevel.INFO, "info text", START_US + 100_000)
        w.add_logged_string("WARNING", "warning text", START_US + 200_000)
        w.add_logged_string(3, "error text", START_US + 300_000)
        w.add_dropout(123, START_US + 250_000)
        w.change_parameter("THR_MDL_FAC", 0.5, START_US + 400_000)
        w.add_sync(START_US + 500_000)
    return path, written


def test_every_field_of_every_px4_topic_reads_back_exactly(every_topic):
    path, written = every_topic
    u = ULog(str(path))
    assert not u.file_corruption
    got = {(d.name, d.multi_id): d.data for d in u.data_list}
    assert set(got) == set(written)
    n_fields = 0
    for key, arr in written.items():
        fields = PX4_FORMATS[key[0]].fields
        n_real = max(i for i, f in enumerate(fields) if not f.name.startswith("_padding")) + 1
        trailing = {f.name for f in fields[n_real:]}  # PX4 does not send trailing padding; pyulog drops it
        expected = {k: v for k, v in flatten(arr).items() if k.split("[")[0] not in trailing}
        data = got[key]
        assert set(data) == set(expected), key
        for name, col in data.items():
            want = expected[name]
            if want.dtype.kind == "b":
                np.testing.assert_array_equal(col.astype(bool), want, err_msg=f"{key}.{name}")
            else:
                assert col.dtype.itemsize == want.dtype.itemsize, f"{key}.{name}"
                np.testing.assert_array_equal(col, want, err_msg=f"{key}.{name}")
            n_fields += 1
    assert n_fields == 450  # every leaf of the 15 topic instances, esc_status with 8 nested esc_report


def test_formats_and_nested_types_are_written_verbatim(every_topic):
    path, _ = every_topic
    u = ULog(str(path))
    for name, fmt in PX4_FORMATS.items():
        assert [tuple(f) for f in u.message_formats[name].fields] == [tuple(f) for f in fmt.fields], name


def test_header_flags_params_info_strings_dropouts(every_topic):
    path, _ = every_topic
    raw = open(path, "rb").read()
    assert raw[:7] == b"ULog\x01\x12\x35" and raw[7] == 1
    assert struct.unpack_from("<Q", raw, 8)[0] == START_US
    size, typ = struct.unpack_from("<HB", raw, 16)
    assert chr(typ) == "B" and size == 40 and raw[19:59] == bytes(40)  # flags and appended offsets all zero

    u = ULog(str(path))
    assert u.start_timestamp == START_US
    assert u.msg_info_dict["sys_name"] == "PX4" and u.msg_info_dict["ver_hw"] == "PX4MIX_TEST"
    assert u.msg_info_dict["sys_uuid"] == "0123456789abcdef"
    assert u.msg_info_dict["ver_sw_release"] == 0x010F00FF and u._msg_info_dict_types["ver_sw_release"] == "uint32_t"
    assert u.msg_info_dict["time_ref_utc"] == -3600 and u._msg_info_dict_types["time_ref_utc"] == "int32_t"
    assert u.msg_info_dict["test_double"] == 0.1
    assert u.msg_info_multiple_dict["perf_counter_preflight"] == [["part one, ", "part two"]]

    p = u.initial_parameters
    assert p["CA_ROTOR_COUNT"] == 4 and isinstance(p["CA_ROTOR_COUNT"], int)
    assert p["MC_AIRMODE"] == 2 and isinstance(p["MC_AIRMODE"], int)
    assert p["THR_MDL_FAC"] == np.float32(0.3) and isinstance(p["THR_MDL_FAC"], float)
    assert p["SIH_MASS"] == 1.25
    assert [(n, v) for _, n, v in u.changed_parameters] == [("THR_MDL_FAC", np.float32(0.5))]

    msgs = [(m.log_level_str(), m.timestamp, m.message) for m in u.logged_messages]
    assert msgs == [("INFO", START_US + 100_000, "info text"), ("WARNING", START_US + 200_000, "warning text"),
                    ("ERROR", START_US + 300_000, "error text")]
    assert len(u.dropouts) == 1 and u.dropouts[0].duration == 123
    # readers date a dropout by the data message before it: the latest data timestamp <= its time
    all_t = np.concatenate([d.data["timestamp"] for d in u.data_list])
    assert u.dropouts[0].timestamp == all_t[all_t <= START_US + 250_000].max()


def test_data_section_is_time_ordered_and_padding_is_stripped_like_px4(every_topic):
    path, written = every_topic
    msgs = raw_messages(path)
    names = {}
    t_prev = 0
    sizes = {}
    for typ, payload in msgs:
        if typ == "A":
            names[struct.unpack_from("<H", payload, 1)[0]] = payload[3:].decode()
        elif typ == "D":
            msg_id, t = struct.unpack_from("<HQ", payload, 0)
            assert t >= t_prev
            t_prev = t
            sizes.setdefault(names[msg_id], set()).add(len(payload) - 2)
    # PX4 v1.15 writes these sizes (sample_px4_events.ulg): trailing _padding is defined but not sent
    assert sizes["vehicle_attitude"] == {49}
    assert sizes["esc_status"] == {336}
    assert sizes["battery_status"] == {167}
    assert sizes["actuator_motors"] == {66}
    assert sizes["vehicle_angular_velocity"] == {40}


def test_vectorised_bytes_match_a_struct_pack_reference(tmp_path):
    """One vehicle_attitude record packed field by field with struct equals the vectorised message bytes."""
    path = tmp_path / "att.ulg"
    q, dq = (0.5, -0.5, 0.25, 0.125), (1.0, 0.0, 0.0, 0.0)
    with ULogWriter(path, formats=PX4_FORMATS.values()) as w:
        mid = w.add_subscription("vehicle_attitude")
        w.write_data(mid, {"timestamp": 123456, "timestamp_sample": 123400, "q": q, "delta_q_reset": dq,
                           "quat_reset_counter": 7})
    payload = struct.pack("<HQQ4f4fB", mid, 123456, 123400, *q, *dq, 7)
    ref = struct.pack("<HB", len(payload), ord("D")) + payload
    assert [p for t, p in raw_messages(path) if t == "D"] == [payload]
    assert ref in open(path, "rb").read()


def test_columns_by_field_path_and_broadcast(tmp_path):
    path = tmp_path / "esc.ulg"
    with ULogWriter(path, formats=PX4_FORMATS.values()) as w:
        mid = w.add_subscription("esc_status")
        rpm = np.arange(24).reshape(3, 8) * 100
        w.write_data(mid, {"timestamp": [10, 20, 30], "esc.esc_rpm": rpm, "esc[2].esc_voltage": [15.0, 15.5, 16.0],
                           "esc_count": 8, "esc.actuator_function": np.arange(101, 109)})
    d = ULog(str(path)).data_list[0].data
    for i in range(8):
        np.testing.assert_array_equal(d[f"esc[{i}].esc_rpm"], rpm[:, i])
        assert np.all(d[f"esc[{i}].actuator_function"] == 101 + i)
    np.testing.assert_array_equal(d["esc[2].esc_voltage"], np.float32([15.0, 15.5, 16.0]))
    assert np.all(d["esc[1].esc_voltage"] == 0) and np.all(d["esc_count"] == 8)


@pytest.mark.parametrize("cols, match", [
    ({"timestamp": [1.0, np.nan], "q": np.zeros((2, 4))}, r"vehicle_attitude\.timestamp: non-finite time at record 1"),
    ({"timestamp": [10, 30, 20]}, r"vehicle_attitude\.timestamp: time goes backwards at record 2"),
    ({"timestamp": [1], "q_bad": [0.0]}, r"vehicle_attitude: unknown field 'q_bad'"),
    ({"timestamp": [1, 2], "q": np.zeros((2, 3))}, r"vehicle_attitude\.q: expected arrays of length \(4,\), got \(3,\)"),
    ({"timestamp": [1], "q[4]": [1.0]}, r"vehicle_attitude\.q\[4\]: index 4 out of range"),
    ({"timestamp": [1], "quat_reset_counter": [np.nan]}, r"vehicle_attitude\.quat_reset_counter: NaN"),
    ({"timestamp": [1], "quat_reset_counter": [300]}, r"vehicle_attitude\.quat_reset_counter: value outside"),
    ({"timestamp": [-5]}, r"vehicle_attitude\.timestamp: outside the uint64"),
    ({"q": np.zeros((1, 4))}, r"vehicle_attitude: missing field 'timestamp'"),
])
def test_bad_records_raise_config_error_naming_topic_and_field(tmp_path, cols, match):
    path = tmp_path / "bad.ulg"
    with pytest.raises(ConfigError, match=match):
        with ULogWriter(path, formats=PX4_FORMATS.values()) as w:
            w.write_data(w.add_subscription("vehicle_attitude"), cols)
    assert not path.exists() and os.listdir(tmp_path) == []


def test_time_going_backwards_across_batches_and_other_misuse(tmp_path):
    path = tmp_path / "x.ulg"
    w = ULogWriter(path, formats=PX4_FORMATS.values())
    mid = w.add_subscription("vehicle_attitude")
    w.write_data(mid, {"timestamp": [100, 200]})
    with pytest.raises(ConfigError, match=r"vehicle_attitude\.timestamp: 150 us is before the previous batch"):
        w.write_data(mid, {"timestamp": [150]})
    with pytest.raises(ConfigError, match="after the data section started"):
        w.add_parameter("LATE", 1)
    with pytest.raises(ConfigError, match="msg_id 99 has no subscription"):
        w.write_data(99, {"timestamp": [1]})
    with pytest.raises(ConfigError, match="subscribed twice"):
        w.add_subscription("vehicle_attitude")
    with pytest.raises(ConfigError, match="unknown log level 'LOUD'"):
        w.add_logged_string("LOUD", "x", 1)
    with pytest.raises(ConfigError, match="dropout of 70000 ms"):
        w.add_dropout(70000, 1)
    w.abort()
    assert os.listdir(tmp_path) == []


def test_format_errors(tmp_path):
    with pytest.raises(ConfigError, match="'esc_report' is not defined"):
        with ULogWriter(tmp_path / "a.ulg") as w:
            w.add_format(PX4_FORMATS["esc_status"])
            w.add_subscription("esc_status")
    a = ULogFormat.parse("a", "uint64_t timestamp;b[2] inner;")
    b = ULogFormat.parse("b", "a x;")
    with pytest.raises(ConfigError, match="nested recursively"):
        with ULogWriter(tmp_path / "b.ulg", formats=[a, b]) as w:
            w.add_subscription("a")
    with pytest.raises(ConfigError, match="must start with 'uint64_t timestamp'"):
        with ULogWriter(tmp_path / "c.ulg", formats=[ULogFormat.parse("c", "float x;uint64_t timestamp;")]) as w:
            w.add_subscription("c")
    with pytest.raises(ConfigError, match="bad field"):
        ULogFormat.parse("d", "float x-y;")
    with pytest.raises(ConfigError, match="'x' defined twice"):
        ULogFormat.parse("e", "uint64_t timestamp;float x;float x;")
    with pytest.raises(ConfigError, match="format 'f' defined twice with different fields"):
        ULogWriter(tmp_path / "f.ulg", formats=[ULogFormat.parse("f", "uint64_t timestamp;"),
                                                 ULogFormat.parse("f", "uint64_t timestamp;float y;")])
    assert os.listdir(tmp_path) == []


def test_no_partial_file_and_existing_file_untouched_after_an_error(tmp_path):
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"previous content")
    with pytest.raises(RuntimeError, match="simulated crash"):
        with ULogWriter(path, formats=PX4_FORMATS.values()) as w:
            mid = w.add_subscription("vehicle_attitude")
            w.write_data(mid, {"timestamp": np.arange(1, 1000)})
            w.flush()  # bytes already on disk in the temporary file
            raise RuntimeError("simulated crash")
    assert path.read_bytes() == b"previous content"
    assert sorted(os.listdir(tmp_path)) == ["flight.ulg"]


def test_auto_flush_keeps_per_topic_order_and_all_records(tmp_path):
    path = tmp_path / "big.ulg"
    with ULogWriter(path, formats=PX4_FORMATS.values(), buffer_limit_bytes=10_000) as w:
        a, b = w.add_subscription("vehicle_attitude"), w.add_subscription("vehicle_acceleration")
        for k in range(20):
            t = 1 + np.arange(k * 50, (k + 1) * 50) * 1000
            w.write_data(a, {"timestamp": t, "q[0]": t * 1e-6})
            w.write_data(b, {"timestamp": t + 500, "xyz[2]": -9.81})
    u = ULog(str(path))
    att = u.get_dataset("vehicle_attitude").data
    assert att["timestamp"].size == 1000 and np.all(np.diff(att["timestamp"].astype(np.int64)) == 1000)
    np.testing.assert_array_equal(att["q[0]"], np.float32(att["timestamp"] * 1e-6))
    assert np.all(u.get_dataset("vehicle_acceleration").data["xyz[2]"] == np.float32(-9.81))


def _pyulog_cli(name: str, module: str, *args: str) -> subprocess.CompletedProcess:
    exe = shutil.which(name)
    cmd = [exe] if exe else [sys.executable, "-c", f"from pyulog.{module} import main; main()"]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=60)


def test_pyulog_command_line_tools_read_the_file(every_topic):
    path, _ = every_topic
    info = _pyulog_cli("ulog_info", "info", str(path))
    assert info.returncode == 0, info.stderr
    assert "sys_name: PX4" in info.stdout and "SW Version: v1.15.0" in info.stdout
    assert "Dropouts: count: 1" in info.stdout and "max: 123 ms" in info.stdout
    assert re.search(r"battery_status \(0, 167\)\s+200", info.stdout)
    assert re.search(r"battery_status \(1, 167\)\s+200", info.stdout)
    assert re.search(r"esc_status \(0, 336\)\s+200", info.stdout)
    params = _pyulog_cli("ulog_params", "params", str(path))
    assert params.returncode == 0, params.stderr
    lines = dict(line.split(",", 1) for line in params.stdout.strip().splitlines())
    assert lines["CA_ROTOR_COUNT"] == "4" and lines["MC_AIRMODE"] == "2"
    initial, changed = lines["THR_MDL_FAC"].split(",")
    assert float(initial) == np.float32(0.3) and float(changed) == 0.5


def test_record_merge_fast_path_equals_plain_concatenation():
    from px4mix.logs.ulog.writer import _permute_records

    rng = np.random.default_rng(3)
    lengths = rng.choice([5, 28, 49, 336], size=5000).astype(np.int64)
    blob = rng.integers(0, 256, size=int(lengths.sum()), dtype=np.uint8)
    starts = np.cumsum(lengths) - lengths
    order = rng.permutation(lengths.size)
    reference = b"".join(blob[starts[i]:starts[i] + lengths[i]].tobytes() for i in order)
    assert _permute_records(blob, lengths, order).tobytes() == reference


_TYPES = ["int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t", "float",
          "double", "bool"]


def test_random_formats_with_nesting_round_trip_through_pyulog(tmp_path):
    """Property test: random formats (every basic type, arrays, a nested struct, trailing padding) with random
    records read back by pyulog bit for bit."""
    from hypothesis import given, settings, strategies as st, HealthCheck

    field = st.tuples(st.sampled_from(_TYPES), st.integers(0, 3))

    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(inner=st.lists(field, min_size=1, max_size=4), outer=st.lists(field, min_size=0, max_size=6),
           nested_len=st.integers(0, 3), pad=st.integers(0, 7), n=st.integers(1, 40), seed=st.integers(0, 2**31))
    def check(inner, outer, nested_len, pad, n, seed):
        fields_in = "".join(f"{t}{f'[{a}]' if a else ''} i{k};" for k, (t, a) in enumerate(inner))
        spec = "uint64_t timestamp;" + "".join(f"{t}{f'[{a}]' if a else ''} f{k};" for k, (t, a) in enumerate(outer))
        spec += f"inner_t{f'[{nested_len}]' if nested_len else ''} nested;" + (f"uint8_t[{pad}] _padding0;" if pad else "")
        fmts = [ULogFormat.parse("inner_t", fields_in), ULogFormat.parse("outer_t", spec)]
        path = tmp_path / f"p{seed}.ulg"
        with ULogWriter(path, formats=fmts) as w:
            mid = w.add_subscription("outer_t")
            t = np.cumsum(np.random.default_rng(seed).integers(0, 1000, n)).astype(np.uint64) + 1
            arr = random_records(w.dtype_of("outer_t"), t, np.random.default_rng(seed))
            w.write_data(mid, arr)
        data = ULog(str(path)).data_list[0].data
        expected = {k: v for k, v in flatten(arr).items() if not k.startswith("_padding")}
        assert set(data) == set(expected)
        for k, v in expected.items():
            got = data[k]
            if v.dtype.kind == "b":
                np.testing.assert_array_equal(got.astype(bool), v)
            else:
                np.testing.assert_array_equal(got.view(f"u{got.dtype.itemsize}"), v.view(f"u{v.dtype.itemsize}"))
        path.unlink()

    check()
