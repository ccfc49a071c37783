"""Fleet, session 3: start times from GPS on the real ULogs, per-flight intervals that contain the simulated truth,
the change test weighted by them (calibrated), and `fleet ident` stored beside the scan and trended."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from px4mix.fleet.execute import ExecConfig
from px4mix.fleet.identity import start_time, ulog_gps_start_utc
from px4mix.fleet.scan import ScanTask, scan_fleet, scan_one
from px4mix.fleet.store import read_rows
from px4mix.fleet.synthetic import FLEET_MISSION, FleetSpec, VehicleSpec, generate_fleet
from px4mix.fleet.trends import change_test, fleet_trends

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "logs" / "px4"
if not REAL.exists():
    REAL = Path("/work/shared/logs/px4")
G = 9.80665


def _pyulog_gps_start(path: Path) -> float | None:
    """The same quantity computed independently with pyulog (whole-file parse)."""
    from pyulog import ULog

    u = ULog(str(path), ["vehicle_gps_position"])
    for d in u.data_list:
        t = d.data["time_utc_usec"]
        ok = np.flatnonzero(t > 946684800 * 10**6)
        if ok.size:
            k = ok[0]
            return t[k] * 1e-6 - (int(d.data["timestamp"][k]) - u.start_timestamp) * 1e-6
    return None


@pytest.mark.parametrize("name", ["esc_status_log.ulg", "sample_log_small.ulg", "sample_px4_events.ulg",
                                  "octo_log_61.ulg", "sample.ulg", "quadrotor_local.ulg"])
def test_gps_start_time_on_real_logs(name):
    p = REAL / name
    want = _pyulog_gps_start(p)
    got = ulog_gps_start_utc(p)
    if want is None:  # sample.ulg: no GPS sample; quadrotor_local.ulg: GPS without a fix (time_utc_usec 0)
        assert got is None
    else:
        assert got == pytest.approx(want, abs=1e-6)


def test_scan_row_says_where_the_start_time_came_from(tmp_path):
    row = scan_one(ScanTask(str(REAL / "sample_log_small.ulg"), "x", 1, 0))
    assert row["start_source"] == "gps"
    assert row["start_utc"] == datetime(2021, 4, 21, 6, 30, 58, 437779, tzinfo=timezone.utc)
    from px4mix.logs import read_log

    flog = read_log(REAL / "sample.ulg")
    t, src = start_time(flog, REAL / "sample.ulg", {})
    assert src == "file_mtime" and t == (REAL / "sample.ulg").stat().st_mtime
    assert start_time(flog, REAL / "sample.ulg", {"start_utc_s": 5.0}) == (5.0, "manifest")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """3 px4mix.sim flights (the fleet's 31 s mission: ident's train/validation/test blocks need > 20 s in the air)
    of one healthy vehicle (sih_quadx: THR_MDL_FAC 0 in the plant), scanned."""
    root = tmp_path_factory.mktemp("tiny")
    spec = FleetSpec((VehicleSpec("v-one"),), n_flights=3, seed=9, mission=FLEET_MISSION)
    generate_fleet(spec, root / "logs", exec_cfg=ExecConfig(workers=2), chunk=3)
    scan_fleet(root / "logs" / "manifest.csv", root / "db", exec_cfg=ExecConfig(workers=2))
    return root


def _truth(path: str) -> dict:
    t = json.loads(Path(path).with_suffix(".truth.json").read_text())["truth"]
    eta, eps = np.ones(4), 0.0
    for e in t["effects"]:
        if e["name"] == "motor_weak":
            m = e["params"]["motor"]
            eta[m - 1 if m >= 1 else m] *= e["params"]["eta"]
        if e["name"] == "thrust_scale":
            eps = e["params"]["eps"]
    v = t["vehicle"]
    return {"t2w": 4 * v["max_thrust_n"] * (1 + eps) * eta.mean() / (v["mass_kg"] * G), "thr_mdl_fac": 0.0}


def test_intervals_contain_the_truth_and_are_narrow(tiny):
    rows = read_rows(tiny / "db" / "logs.parquet")
    assert len(rows) == 3
    for r in rows:
        t = _truth(r["path"])
        # t2w at the motors' mean efficiency: within its interval (x1.5 slack for 3 draws), and narrow enough to
        # see a 1 % change in one flight (was a 5 % wide interval before the lag/delay and the robust blocks)
        assert abs(r["t2w"] - t["t2w"]) < 3 * r["t2w_se"], (r["t2w"], t["t2w"], r["t2w_se"])
        assert 2 * 1.96 * r["t2w_se"] / t["t2w"] < 0.005
        # THR_MDL_FAC with the motor lag and actuator delay profiled out: 0 (the plant's), not -0.15 as before
        assert abs(r["thr_mdl_fac"]) < 3 * r["thr_mdl_fac_se"] + 0.01 and r["thr_mdl_fac_se"] < 0.02
        assert r["motor_tau_s"] == pytest.approx(0.05, abs=0.011)  # SIH_T_TAU
        assert 0.0 < r["motor_delay_s"] <= 0.03


def test_weighted_change_test_is_calibrated_and_uses_the_weights():
    rng = np.random.default_rng(11)
    n, m = 30, 500
    se = np.where(np.arange(n) % 4 == 0, 4.0, 1.0)  # every 4th flight 4x noisier (few hover blocks)
    # SEs off by a common factor (0.3): the noise scale absorbs it; false alarms at alpha = 0.05
    fa = sum(change_test(rng.normal(0, 1, n) * se * 0.3, 0.05, se)["significant"] for _ in range(m))
    assert abs(fa - 0.05 * m) < 3.5 * np.sqrt(m * 0.05 * 0.95), fa
    # a drift of 0.6 sigma per flight over the last 12 flights: weighting by the SEs finds it more often
    k = np.arange(n)
    hits_w = hits_u = 0
    for _ in range(150):
        y = 0.08 * np.maximum(0, k - 18) + rng.normal(0, 1, n) * se * 0.3
        r = change_test(y, 0.01, se)
        assert r["weighted"]
        hits_w += r["significant"]
        hits_u += change_test(y, 0.01)["significant"]
    assert hits_w > hits_u + 15, (hits_w, hits_u)
    # SEs far below the scatter: not trusted as weights, unweighted
    assert not change_test(rng.normal(0, 1, n), 0.01, np.full(n, 0.01))["weighted"]


def test_fleet_ident_rows_rerun_and_trends(tiny, tmp_path):
    import shutil

    from px4mix.fleet.ident import IdentParams, fleet_ident, ident_by_sha
    from px4mix.fleet.store import read_rows as rr

    db = tmp_path / "db"
    shutil.copytree(tiny / "db", db)
    s = fleet_ident(db, params=IdentParams(axes=("roll", "pitch")), exec_cfg=ExecConfig(workers=2))
    assert s["run"] == 3 and s["errors"] == 0
    rows = rr(db / "ident.parquet")
    assert len(rows) == 3
    for r in rows:
        assert r["px4mix_version"] and json.loads(r["params"])["axes"] == ["roll", "pitch"]
        # the plant: SIH_T_TAU 0.05 s motor lag + a few ms of delay; SIH_IXX = SIH_IYY = 0.025 kg m^2
        for ax in ("roll", "pitch"):
            assert 0.035 < r[f"{ax}_effective_lag_s"] < 0.075, r
            assert r[f"{ax}_inertia_kgm2"] == pytest.approx(0.025, rel=0.2)
        assert r["roll_bandwidth_hz"] > 1.0  # ARX's -3 dB point (pitch's jumps 0.05..10 Hz between flights: ident's)
        assert r["yaw_effective_lag_s"] is None  # not asked for
        assert json.loads(r["result_json"])["axes"]["roll"]["physical"]["K"] > 0
    again = fleet_ident(db, params=IdentParams(axes=("roll", "pitch")), exec_cfg=ExecConfig(workers=1))
    assert again["run"] == 0 and again["skipped_unchanged"] == 3
    # the CLI: other parameters are another row (key), the old rows stay; --vehicle that is not there: exit 6 (ConfigError)
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.run([sys.executable, "-m", "px4mix", "fleet", "ident", "--db", str(db), "--axis", "roll",
                        "--no-intervals", "--limit", "1", "--workers", "1"], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 0 and "1 logs identified" in p.stdout, p.stderr
    assert len(rr(db / "ident.parquet")) == 4
    q = subprocess.run([sys.executable, "-m", "px4mix", "fleet", "ident", "--db", str(db), "--vehicle", "nope"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert q.returncode == 6 and "--vehicle nope" in q.stderr and q.stderr.count("\n") == 1, q.stderr
    tr = fleet_trends(read_rows(db / "logs.parquet"), ident_by_sha=ident_by_sha(db))
    ser = tr["vehicles"]["v-one"]["series"]
    assert {"ident_lag[roll]", "ident_inertia[pitch]", "ident_bandwidth[roll]", "ident_delay[roll]"} <= set(ser)
    assert ser["ident_lag[roll]"]["y"].size == 3 and tr["alerts"] == []
