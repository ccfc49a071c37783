"""px4mix fleet: a generated fleet with known degradations is scanned, trended and reported; the report must flag
exactly the degrading vehicles and motors at their onset flights. Ray (a local cluster started here) must give
the process pool's results bit for bit; the report is opened in headless Chromium."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from px4mix.errors import ConfigError
from px4mix.fleet.execute import ExecConfig, TaskFailure, run_tasks
from px4mix.fleet.identity import read_manifest, ulog_info
from px4mix.fleet.scan import scan_fleet
from px4mix.fleet.store import read_rows
from px4mix.fleet.synthetic import SHORT_MISSION, FleetSpec, VehicleSpec, expected_alerts, generate_fleet
from px4mix.fleet.trends import change_test, fleet_trends

SPEC = FleetSpec((VehicleSpec("a-healthy"), VehicleSpec("b-motor", "motor_wear", 2, 6, 0.02),
                  VehicleSpec("c-battery", "battery_aging", None, 5, 0.04),
                  VehicleSpec("d-frame", "frame_rebuild", None, 8, 0.12)), n_flights=14, seed=3, mission=SHORT_MISSION)
POOL = ExecConfig(workers=2)
TIMING = {"scan_s", "run_s"}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    generate_fleet(SPEC, root / "logs", exec_cfg=POOL, chunk=32)
    summary = scan_fleet(root / "logs" / "manifest.csv", root / "db", exec_cfg=POOL)
    return root, summary


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_scan_rows(fleet):
    root, summary = fleet
    assert summary["scanned"] == 56 and summary["errors"] == 0
    rows = read_rows(root / "db" / "logs.parquet")
    assert len(rows) == 56 and {r["vehicle_id"] for r in rows} == {v.vehicle_id for v in SPEC.vehicles}
    r = rows[0]
    assert r["sys_uuid"] == r["vehicle_id"] and r["format"] == "ulog" and r["rotor_count"] == 4
    assert r["supports_fit"] and r["in_air_s"] > 10 and r["motor_rate_hz"] == pytest.approx(250, rel=0.01)
    # battery resistance of a new pack: truth 4 cells x 0.012 ohm
    healthy = [x["r_int_ohm"] for x in rows if x["vehicle_id"] == "a-healthy"]
    assert np.median(healthy) == pytest.approx(0.048, rel=0.05)


def test_alerts_exactly_the_degradations(fleet):
    root, _ = fleet
    trends = fleet_trends(read_rows(root / "db" / "logs.parquet"))
    got = {(a["vehicle_id"], a["kind"], a["motor"]): a for a in trends["alerts"]}
    want = {(e["vehicle_id"], e["kind"], e["motor"]): e for e in expected_alerts(SPEC)}
    assert set(got) == set(want)
    for key, e in want.items():
        ev = got[key]["evidence"]
        assert abs(ev["onset_flight"] - e["onset_flight"]) <= 1, (key, ev)
        assert ev["onset_interval"][0] - 1 <= e["onset_flight"] <= ev["onset_interval"][1] + 1
    motor = got[("b-motor", "motor_efficiency", 2)]["evidence"]
    assert motor["shape"] == "drift" and motor["slope_per_10_flights"] == pytest.approx(-0.02, rel=0.15)
    frame = got[("d-frame", "thrust_to_weight", None)]["evidence"]
    assert frame["shape"] == "step" and frame["relative_change"] == pytest.approx(1 / 1.12 - 1, abs=0.01)


def test_report_cli_and_fail_on_alert(fleet):
    root, _ = fleet
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.run([sys.executable, "-m", "px4mix", "fleet", "report", "--db", str(root / "db"), "--fail-on-alert"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 7, p.stderr
    alerts = json.loads((root / "db" / "alerts.json").read_text())
    assert sorted((a["vehicle_id"], a["kind"]) for a in alerts) == [
        ("b-motor", "motor_efficiency"), ("c-battery", "battery_resistance"), ("d-frame", "thrust_to_weight")]
    assert all(set(a) == {"vehicle_id", "kind", "motor", "onset", "evidence"} for a in alerts)
    assert p.stdout.count("ALERT") == 3
    q = subprocess.run([sys.executable, "-m", "px4mix", "fleet", "scan", str(root / "nope"), "--db", str(root / "x")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert q.returncode == 3 and q.stderr.count("\n") == 1 and "no such file" in q.stderr


def test_report_in_chromium(fleet):
    from playwright.sync_api import sync_playwright

    root, _ = fleet
    report = root / "db" / "report.html"
    if not report.exists():
        from px4mix.fleet.report import write_report

        rows = read_rows(root / "db" / "logs.parquet")
        write_report(root / "db", rows, fleet_trends(rows))
    alerts = json.loads((root / "db" / "alerts.json").read_text())
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=args)
        page = browser.new_page()
        errors, requests = [], []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url))
        page.goto(report.as_uri())
        rows = page.eval_on_selector_all(
            "tr.alert", "els => els.map(e => [e.dataset.vehicle, e.dataset.kind, e.dataset.motor, +e.dataset.onsetFlight])")
        assert rows == [[a["vehicle_id"], a["kind"], "" if a["motor"] is None else str(a["motor"]),
                         a["evidence"]["onset_flight"]] for a in alerts]
        for vid in ("b-motor", "a-healthy"):
            page.select_option("#vehicle", vid)
            plots = page.eval_on_selector_all(
                "#plots .plot", "els => els.map(e => [e.dataset.series, e.querySelectorAll('circle.pt').length, "
                "e.querySelectorAll('polyline.fit').length, e.querySelectorAll('line.onset').length, "
                "e.querySelector('svg').getBoundingClientRect().width])")
            names = [p[0] for p in plots]
            assert names[:5] == [f"motor_efficiency[{n}]" for n in range(1, 5)] + ["thrust_to_weight"]
            assert all(p[1] == 14 and p[2] == 1 and p[4] > 300 for p in plots)  # every flight drawn, fit drawn
            onsets = {p[0] for p in plots if p[3]}
            assert onsets == ({"motor_efficiency[2]"} if vid == "b-motor" else set())
        page.select_option("#xaxis", "hours")
        page.hover("#plots .plot circle.pt >> nth=3")
        assert "flight 3" in page.inner_text("#tip")
        browser.close()
    assert errors == []
    assert all(u.startswith("file://") for u in requests)  # self-contained: nothing fetched


def test_ray_same_results_as_pool(fleet, tmp_path):
    import ray

    from px4mix.fleet.analyses import GapParams, fleet_gap
    from px4mix.sim.batch import run_batch

    root, _ = fleet
    sub = tmp_path / "b.csv"
    lines = (root / "logs" / "manifest.csv").read_text().splitlines()
    sub.write_text("\n".join([lines[0]] + [ln.replace("b-motor/", str(root / "logs" / "b-motor") + "/")
                                            for ln in lines[1:] if ln.startswith("b-motor/")][:4]) + "\n")
    # one flight of the full fleet mission: the gap diagnosis needs >= 20 s in the air away from take-off/landing
    generate_fleet(FleetSpec((VehicleSpec("e-gap"),), n_flights=1, seed=4), tmp_path / "gaplog", exec_cfg=POOL)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = scan_fleet(sub, tmp_path / "db_ray", exec_cfg=ExecConfig(workers=2, ray="auto"))
        assert s["scanned"] == 4 and s["backend"] == "ray"
        ray_rows = _strip(read_rows(tmp_path / "db_ray" / "logs.parquet"))
        pool_rows = {r["sha256"]: r for r in _strip(read_rows(root / "db" / "logs.parquet"))}
        assert ray_rows == [pool_rows[r["sha256"]] for r in ray_rows]  # every column, exact floats
        g = GapParams(n_boot=10)
        scan_fleet(tmp_path / "gaplog" / "manifest.csv", tmp_path / "db_gr", exec_cfg=POOL)
        shutil.copytree(tmp_path / "db_gr", tmp_path / "db_gp")
        fleet_gap(tmp_path / "db_gr", params=g, exec_cfg=ExecConfig(workers=2, ray="auto"))
        fleet_gap(tmp_path / "db_gp", params=g, exec_cfg=POOL)
        gr, gp = (_strip(read_rows(tmp_path / d / "gap.parquet")) for d in ("db_gr", "db_gp"))
        assert len(gr) == 1 and gr == gp and gr[0]["error"] is None and gr[0]["supported"] and gr[0]["gap_size"] > 0
        kw = dict(n_flights=2, duration_s=2.0, write_logs=True, chunk=1, workers=2)
        a = run_batch("hover", ray="auto", **kw)
        b = run_batch("hover", **kw)
        keep = ("index", "seed", "effects", "max_tracking_error_m", "landed_disarmed")
        assert a["backend"] == "ray" and [{k: r[k] for k in keep} for r in a["flights"]] == \
            [{k: r[k] for k in keep} for r in b["flights"]]
    finally:
        ray.shutdown()


def test_incremental_corrupt_and_resume(fleet, tmp_path):
    root, _ = fleet
    src = tmp_path / "logs"
    src.mkdir()
    for k in range(4):
        shutil.copy(root / "logs" / "a-healthy" / f"flight_{k:03d}.ulg", src / f"f{k}.ulg")
    good = (src / "f0.ulg").read_bytes()
    (src / "truncated.ulg").write_bytes(good[:3000])
    (src / "junk.ulg").write_bytes(b"not a log at all" * 100)
    s1 = scan_fleet(src, tmp_path / "db", exec_cfg=POOL)
    rows = {Path(r["path"]).name: r for r in read_rows(tmp_path / "db" / "logs.parquet")}
    assert s1["scanned"] == 6 and s1["errors"] == 2 and len(rows) == 6
    assert rows["junk.ulg"]["error_kind"] == "LogFormatError" and "junk.ulg" in rows["junk.ulg"]["error"]
    assert rows["truncated.ulg"]["error"] and rows["f1.ulg"]["error"] is None and rows["f1.ulg"]["t2w"] > 1
    assert rows["f0.ulg"]["vehicle_id"] == "a-healthy" and rows["f0.ulg"]["id_source"] == "sys_uuid"
    s2 = scan_fleet(src, tmp_path / "db", exec_cfg=POOL)
    assert s2["scanned"] == 0 and s2["skipped_unchanged"] == 6
    (src / "f3.ulg").write_bytes((src / "f3.ulg").read_bytes() + b"\x00" * 16)  # changed content
    s3 = scan_fleet(src, tmp_path / "db", exec_cfg=POOL)
    assert s3["scanned"] == 1 and s3["rows"] == 7  # the old f3 content keeps its row (it is another log)
    # interrupted scan: stopped while the 2nd result came in (1 row checkpointed); the next run resumes
    calls = []

    def stop(done, total):
        calls.append(done)
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        scan_fleet(src, tmp_path / "db2", exec_cfg=POOL, checkpoint_every=1, progress=stop)
    assert len(list((tmp_path / "db2" / ".parts" / "logs").glob("part-*.parquet"))) == 1
    s4 = scan_fleet(src, tmp_path / "db2", exec_cfg=POOL)
    assert s4["scanned"] == 5 and s4["skipped_unchanged"] == 1
    a = {r["sha256"]: r for r in _strip(read_rows(tmp_path / "db2" / "logs.parquet"))}
    b = {r["sha256"]: r for r in _strip(read_rows(tmp_path / "db" / "logs.parquet"))}
    assert a == {k: b[k] for k in a} and len(a) == 6


def _crash_on_three(x):
    if x == 3:
        os._exit(13)  # the worker process dies, as on a segfault or the OOM killer
    return x * x


def _allocate_mb(mb):
    return len(bytearray(mb << 20))


def test_worker_loss_retried_and_memory_bounded():
    res = dict(run_tasks(_crash_on_three, range(8), ExecConfig(workers=2, retries=1)))
    assert all(res[i] == i * i for i in range(8) if i != 3)
    assert isinstance(res[3], TaskFailure) and res[3].kind == "WorkerLost"
    res = dict(run_tasks(_allocate_mb, [16, 2048], ExecConfig(workers=2, task_memory_mb=512)))
    assert res[0] == 16 << 20 and isinstance(res[1], TaskFailure) and res[1].kind == "MemoryError"


def test_change_test_false_alarm_rate_and_power():
    rng = np.random.default_rng(5)
    n, alpha, m = 30, 0.02, 2000
    false = sum(change_test(rng.normal(0, 1, n), alpha)["significant"] for _ in range(m))
    sd = np.sqrt(m * alpha * (1 - alpha))
    assert abs(false - m * alpha) < 3.5 * sd, false  # calibrated: ~40 of 2000
    # 1 % per 10 flights from flight 12 in noise of 0.2 %: found, onset within 2 flights
    hits, onsets = 0, []
    for _ in range(50):
        k = np.arange(n)
        y = 1 - 0.001 * np.maximum(0, k - 12) + rng.normal(0, 0.002, n)
        r = change_test(y, 1e-3)
        hits += r["significant"]
        onsets.append(r["onset_index"])
    assert hits >= 45 and np.median(np.abs(np.array(onsets) - 12)) <= 2


def test_identity_and_manifest(fleet, tmp_path):
    root, _ = fleet
    info = ulog_info(root / "logs" / "b-motor" / "flight_000.ulg")
    assert info["sys_uuid"] == "b-motor" and info["sys_name"] == "px4mix.sim"
    assert ulog_info(Path(__file__)) == {}
    rows = read_manifest(root / "logs" / "manifest.csv")
    assert len(rows) == 56 and rows[0]["start_utc_s"] > 1.7e9 and Path(rows[0]["path"]).is_absolute()
    bad = tmp_path / "m.csv"
    bad.write_text("file,vehicle\nx.ulg,a\n")
    with pytest.raises(ConfigError, match="m.csv: manifest needs a 'path' column"):
        read_manifest(bad)
    bad.write_text("path,start_utc\nx.ulg,yesterday\n")
    with pytest.raises(ConfigError, match="line 2: start_utc 'yesterday' is not an ISO 8601 time"):
        read_manifest(bad)


def test_worker_loss_with_more_tasks_queued():
    # the crash can come while other tasks are in flight or queued: none of them may be lost
    for workers in (1, 2):
        res = dict(run_tasks(_crash_on_three, list(range(3)) + [3, 3] + list(range(4, 12)),
                             ExecConfig(workers=workers, retries=0)))
        assert sorted(res) == list(range(13))
        assert [i for i, r in res.items() if isinstance(r, TaskFailure)] == [3, 4]
