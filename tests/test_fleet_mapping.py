"""`fleet --mapping` on a real foreign CSV log (ACSL X8, ../shared/logs/acsl): the manifest's mapping column and
`fleet scan --mapping`, stored per log so that fleet gap reads the log the same way; a changed mapping rescans."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from px4mix.errors import ConfigError, InputFileError
from px4mix.fleet.analyses import GapParams, fleet_gap
from px4mix.fleet.execute import ExecConfig
from px4mix.fleet.scan import scan_fleet
from px4mix.fleet.store import read_rows

ACSL = Path(__file__).resolve().parents[1] / ".." / "shared" / "logs" / "acsl" / "log_20240613_115633.log"
if not ACSL.exists():
    ACSL = Path("/work/shared/logs/acsl/log_20240613_115633.log")
ONE = ExecConfig(workers=1)


@pytest.fixture()
def logdir(tmp_path):
    if not ACSL.exists():
        pytest.skip(f"real log not found at {ACSL}")
    d = tmp_path / "logs"
    d.mkdir()
    shutil.copyfile(ACSL, d / "flight.log")
    return d


def _rows(db):
    return read_rows(Path(db) / "logs.parquet")


def test_manifest_mapping_column_is_stored_and_used_by_gap(logdir, tmp_path):
    from px4mix.gap.diagnose import diagnose_gap
    from px4mix.logs import read_log

    bundled = Path(__file__).resolve().parents[1] / "px4mix" / "data" / "mappings" / "acsl.toml"
    shutil.copyfile(bundled, logdir / "x8.toml")
    (logdir / "manifest.csv").write_text("path,vehicle_id,mapping\nflight.log,x8,x8.toml\n")
    db = tmp_path / "db"
    res = scan_fleet(logdir / "manifest.csv", db, exec_cfg=ONE)
    assert (res["scanned"], res["errors"]) == (1, 0)
    (row,) = _rows(db)
    assert row["error"] is None and row["supports_gap"] and row["rotor_count"] == 8
    assert row["mapping"] == str((logdir / "x8.toml").resolve()) and len(row["mapping_sha256"]) == 64
    assert row["in_air_s"] == pytest.approx(17.0, abs=0.1)
    # fleet gap reads the log with the stored mapping: the same result as reading it by hand
    g = fleet_gap(db, params=GapParams(n_boot=10), exec_cfg=ONE)
    assert (g["run"], g["errors"]) == (1, 0)
    (grow,) = read_rows(db / "gap.parquet")
    want = diagnose_gap(read_log(logdir / "flight.log", mapping="acsl"), n_boot=10, seed=0)
    assert grow["error"] is None
    assert grow["gap_size"] == pytest.approx(want["shrink"]["before"], rel=1e-9)
    assert grow["verdict_effect"] == want["verdict"]["effect"]
    # unchanged: nothing to do; the mapping file edited: the log is rescanned and its gap row recomputed
    assert scan_fleet(logdir / "manifest.csv", db, exec_cfg=ONE)["skipped_unchanged"] == 1
    (logdir / "x8.toml").write_text((logdir / "x8.toml").read_text() + "\n# edited\n")
    assert scan_fleet(logdir / "manifest.csv", db, exec_cfg=ONE)["scanned"] == 1
    assert fleet_gap(db, params=GapParams(n_boot=10), exec_cfg=ONE)["run"] == 1


def test_scan_option_mapping_for_a_folder_and_rescan(logdir, tmp_path):
    db = tmp_path / "db"
    res = scan_fleet(logdir, db, exec_cfg=ONE)  # no mapping: the foreign CSV is an error row naming the fix
    (row,) = _rows(db)
    assert res["errors"] == 1 and row["error_kind"] == "LogFormatError" and "mapping='acsl'" in row["error"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    cmd = [sys.executable, "-m", "px4mix", "fleet", "scan", str(logdir), "--db", str(db), "--workers", "1",
           "--mapping", "acsl"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "scanned       1 logs (0 unchanged skipped" in out.stdout  # a new mapping: rescanned
    (row,) = _rows(db)
    assert row["error"] is None and row["mapping"] == "acsl" and row["rotor_count"] == 8
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert "scanned       0 logs (1 unchanged skipped" in out.stdout


def test_bad_mapping_is_refused_before_scanning(logdir, tmp_path):
    (logdir / "manifest.csv").write_text("path,mapping\nflight.log,nosuch\n")
    with pytest.raises(ConfigError, match=r"manifest\.csv line 2: mapping nosuch: no such mapping file \(bundled mappings: acsl"):
        scan_fleet(logdir / "manifest.csv", tmp_path / "db", exec_cfg=ONE)
    with pytest.raises(InputFileError, match=r"nosuch\.toml: no such mapping file"):
        scan_fleet(logdir, tmp_path / "db", exec_cfg=ONE, mapping="nosuch.toml")
    assert not (tmp_path / "db" / "logs.parquet").exists()
