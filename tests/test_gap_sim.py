"""Withheld-effect check on px4mix.sim (a small version of tools/gap_sim_flights.py): flights written as ULog with
the nominal parameters only, read back, diagnosed; plus the CLI and the real logs."""

from __future__ import annotations

import importlib.util
import json
import sys
import warnings
from pathlib import Path

import pytest

from px4mix.cli import main as cli_main
from px4mix.gap import diagnose_gap
from px4mix.logs import read_log

REPO = Path(__file__).resolve().parents[1]
SHARED_LOGS = Path(__file__).parents[1].parent / "shared" / "logs"


def _bench():
    spec = importlib.util.spec_from_file_location("gap_sim_flights", REPO / "tools" / "gap_sim_flights.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gap_sim_flights"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench_rows(tmp_path_factory):
    """One random rich mission flown (one vectorised batch) with five withheld effects and one clean flight."""
    bench = _bench()
    out = tmp_path_factory.mktemp("gap_bench")
    args = bench.argparse.Namespace(perturbed=False, seed=7, boot=40, duration=90.0, compact=True)
    names = ["thrust_scale", "motor_weak", "ground_effect", "actuator_delay", "wind", "none"]
    rows = bench.fly_mission(0, names, args, out)
    return bench, rows, out


@pytest.mark.slow
def test_withheld_effects_are_named_and_the_gap_shrinks(bench_rows):
    bench, rows, _ = bench_rows
    s = bench.summarise(rows)
    wrong = [(r["truth"], r["predicted"], r["predicted_motor"]) for r in rows if not r["correct"]]
    assert s["top1_accuracy"] == 1.0, wrong
    assert s["none_false_positive_rate"] == 0.0
    assert s["mean_heldout_shrink_correct"] >= 0.6
    # time per log is a benchmark (tools/gap_benchmark.py, BENCHMARKS.md), not asserted here: it measures the load
    weak = next(r for r in rows if r["truth"] == "motor_weak")
    assert weak["predicted_motor"] == weak["truth_motor"]


@pytest.mark.slow
def test_fitted_parameters_match_the_withheld_truth(bench_rows):
    _, rows, _ = bench_rows
    for r in rows:
        truth = r["truth_effects"][0]["params"] if r["truth_effects"] else None
        fit = r["fit_params"]
        if r["truth"] == "motor_weak":
            assert fit["motor"] == truth["motor"]
            assert fit["efficiency"] == pytest.approx(truth["eta"], abs=0.01)
        elif r["truth"] == "actuator_delay":
            assert fit["delay_s"] == pytest.approx(truth["delay_s"], abs=0.003)
        elif r["truth"] == "thrust_scale":
            assert fit["thrust_scale"] == pytest.approx(1 + truth["eps"], abs=0.005)
        elif r["truth"] == "ground_effect":  # Sanchez-Cuevas: about +20 % at z = R, +11 % at 2R, +3 % at 5R
            assert fit["thrust_increase_at_2R"] == pytest.approx(0.11, abs=0.03)
            assert fit["thrust_increase_at_5R"] == pytest.approx(0.03, abs=0.015)


@pytest.mark.slow
def test_cli_writes_json_and_report(bench_rows, tmp_path, capsys):
    _, _, out = bench_rows
    ulog = next(out.glob("*_motor_weak.ulg"))
    rc = cli_main(["gap", str(ulog), "--json", str(tmp_path / "gap.json"), "--report", str(tmp_path / "rep"),
                   "--boot", "20"])
    assert rc == 0
    res = json.loads((tmp_path / "gap.json").read_text())
    assert set(res) >= {"verdict", "effects", "where", "shrink", "nominal"}
    assert set(res["verdict"]) >= {"effect", "motor", "confidence", "ambiguous_with"}
    e0 = res["effects"][0]
    assert set(e0) >= {"name", "heldout_reduction", "ci", "bic_weight", "selection_freq", "params"}
    assert set(res["shrink"]) >= {"metric", "before", "after", "fraction"}
    assert res["where"] and set(res["where"][0]) >= {"regime", "rms", "baseline_rms", "ci"}
    assert res["verdict"]["effect"] == "motor_weak"
    for f in ("report.html", "effect_scores.png", "residual_by_regime.png", "before_after.png"):
        assert (tmp_path / "rep" / f).stat().st_size > 1000
    assert "verdict: motor_weak" in capsys.readouterr().out


def test_cli_bad_input_is_one_line_with_exit_code(tmp_path, capsys):
    assert cli_main(["gap", str(tmp_path / "missing.ulg")]) == 3
    bad = tmp_path / "x.ulg"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    assert cli_main(["gap", str(bad)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "not a flight log" in err[1]


def _real(name: str) -> Path:
    p = SHARED_LOGS / name
    if not SHARED_LOGS.is_dir():
        pytest.skip(f"real logs not found at {SHARED_LOGS}")
    return p


@pytest.mark.parametrize("name,why", [
    ("px4/esc_status_log.ulg", "0.59 g RMS"),      # UAVCAN ESC commands at ~9 Hz: the identified thrust model misses
    ("px4/robologs_short_hops.ulg", "need >= 8 s"),  # 9 s of hops, 2.7 s in the air
    ("px4/sample.ulg", "in the air"),               # never armed
    ("ardupilot/log171.bin", "R^2"),                # 49 Hz outputs, but no mass/thrust/geometry: model unidentifiable
])
def test_real_logs_that_cannot_support_a_verdict_say_so(name, why):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = diagnose_gap(read_log(_real(name)), n_boot=20)
    v = r["verdict"]
    assert v["effect"] == "none" and v["supported"] is False and v["confidence"] == 0.0
    assert why in v["reason"] and "cannot support a verdict" in v["reason"]


def test_cli_exit_code_5_when_the_log_cannot_support_a_verdict(tmp_path, capsys):
    rc = cli_main(["gap", str(_real("px4/robologs_short_hops.ulg")), "--json", str(tmp_path / "g.json")])
    assert rc == 5
    assert json.loads((tmp_path / "g.json").read_text())["verdict"]["supported"] is False
    assert "cannot support a verdict" in capsys.readouterr().out
