"""convert_log: the canonical CSV/Parquet schema, lossless native tables, resampled grids, bad arguments."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.flightlog import FlightLog, LogMetadata
from px4mix.flightlog import SignalName as S
from px4mix.logs.convert import convert_log, log_to_frame

LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4"
pytestmark = pytest.mark.skipif(not LOGS.is_dir(), reason=f"real logs not found at {LOGS}")


@pytest.fixture(scope="module")
def esc_log():
    from px4mix.logs.ulog.reader import read_ulog

    return read_ulog(LOGS / "esc_status_log.ulg")


def test_native_csv_is_lossless(esc_log, tmp_path):
    res = convert_log(esc_log, tmp_path / "esc.csv", to="csv")
    df = pd.read_csv(res.path)
    assert list(df.columns) == ["t_s"] + [f"{s.name.value}.{c}" for s in esc_log.signals.values() for c in s.columns]
    assert res.rows == len(df) and res.columns == df.shape[1] and res.gaps == 0
    assert np.all(np.diff(df["t_s"].to_numpy()) > 0)
    for s in esc_log.signals.values():
        block = df[[f"{s.name.value}.{c}" for c in s.columns]].to_numpy()
        rows = np.any(np.isfinite(block), axis=1)
        np.testing.assert_array_equal(df["t_s"].to_numpy()[rows], s.t_s, err_msg=s.name.value)
        np.testing.assert_array_equal(block[rows], s.values, err_msg=s.name.value)
    # the canonical CSV reads back through read_log into the same signals
    from px4mix.logs import read_log

    back = read_log(res.path)
    np.testing.assert_array_equal(back[S.ESC_RPM].values, esc_log[S.ESC_RPM].values)
    np.testing.assert_array_equal(back[S.ATTITUDE_Q].t_s, esc_log[S.ATTITUDE_Q].t_s)


def test_parquet_matches_csv_and_carries_units(esc_log, tmp_path):
    import pyarrow.parquet as pq

    convert_log(esc_log, tmp_path / "esc.csv", to="csv")
    convert_log(esc_log, tmp_path / "esc.parquet", to="parquet")
    a = pd.read_csv(tmp_path / "esc.csv")
    b = pd.read_parquet(tmp_path / "esc.parquet")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    info = json.loads(pq.read_schema(tmp_path / "esc.parquet").metadata[b"px4mix"])
    assert info["units"]["battery_voltage.v"] == "V" and info["units"]["esc_rpm.m3"] == "rpm"
    assert info["source"] == "esc_status_log.ulg" and info["format"] == "ulog"


def test_resampled_grid(esc_log):
    df, gaps = log_to_frame(esc_log, rate_hz=50.0)
    t = df["t_s"].to_numpy()
    assert np.allclose(np.diff(t), 0.02, atol=1e-12)
    assert t[0] == min(s.t_s[0] for s in esc_log.signals.values())
    # exact at a source sample, linear in between
    v = esc_log[S.BATTERY_VOLTAGE]
    inside = (t > v.t_s[10]) & (t < v.t_s[11])
    w = (t[inside] - v.t_s[10]) / (v.t_s[11] - v.t_s[10])
    expect = v.values[10, 0] + w * (v.values[11, 0] - v.values[10, 0])
    np.testing.assert_allclose(df["battery_voltage.v"].to_numpy()[inside], expect, rtol=1e-12)
    # states hold their previous value, never interpolated
    assert set(np.unique(df["armed.armed"].dropna())) <= {0.0, 1.0}
    # no value outside a signal's own span
    rpm = esc_log[S.ESC_RPM]
    outside = (t < rpm.t_s[0]) | (t > rpm.t_s[-1])
    assert df.loc[outside, "esc_rpm.m0"].isna().all() and outside.any()
    assert gaps >= 0


def test_bad_arguments(esc_log, tmp_path):
    with pytest.raises(ConfigError, match="unknown output format 'xlsx'"):
        convert_log(esc_log, tmp_path / "x.xlsx", to="xlsx")
    with pytest.raises(ConfigError, match="--rate must be a positive number of Hz, got -5"):
        convert_log(esc_log, tmp_path / "x.csv", rate_hz=-5)
    with pytest.raises(ConfigError, match="refusing to overwrite the input log"):
        convert_log(esc_log, esc_log.meta.path)
    empty = FlightLog({}, LogMetadata(path="empty.csv", source_format="csv"))
    with pytest.raises(InsufficientDataError, match="empty.csv: no signal has samples"):
        convert_log(empty, tmp_path / "e.csv")
    assert not any(tmp_path.iterdir())  # nothing half-written
