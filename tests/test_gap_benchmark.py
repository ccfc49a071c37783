"""The gap benchmark's machinery (tools/gap_benchmark.py, tools/gap_scoring.py): parsing both JSON shapes, scoring,
calibration, and a one-flight run per generator. It checks the bookkeeping, not the diagnoser's score."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tools.gap_scoring import calibration, markdown, parse_result, score_flight, summarise  # noqa: E402

OLD = {"verdict": {"effect": "motor_weak", "motor": 2, "confidence": 0.9, "ambiguous_with": []},
       "effects": [{"name": "motor_weak", "heldout_reduction": 0.8}], "shrink": {"fraction": 0.7}}
NEW = {"verdict": {"effect": "motor_weak", "motor": 3, "rotor_index": 2, "confidence": 0.8, "onset_s": 19.2,
                   "also": [{"effect": "wind", "motor": None, "share": 0.3, "params": {}, "onset_s": None}]},
       "effects": [{"name": "motor_weak", "share": 0.7, "onset_s": 19.2}], "shrink": {"fraction": 0.65}}


def test_parse_both_json_shapes_to_px4_motor_numbers():
    old, new = parse_result(OLD), parse_result(NEW)
    assert old["motor"] == 3 and old["motor_numbering"].startswith("0-based")  # 0-based 2 = PX4 Motor 3
    assert new["motor"] == 3 and new["motor_numbering"] == "1-based"
    assert [x["effect"] for x in new["reported"]] == ["motor_weak", "wind"]
    assert new["reported"][0]["onset_s"] == 19.2 and new["reported"][1]["share"] == 0.3
    amb = parse_result({"verdict": {"effect": "ambiguous", "leading": "com_offset", "motor": None, "confidence": 0.4,
                                    "ambiguous_with": ["com_offset", "motor_weak"]}})
    assert amb["primary"] == "ambiguous" and amb["reported"][0]["effect"] == "com_offset"


def test_score_pairs_onsets_and_wrong_motor():
    truth = [{"name": "motor_weak", "motor": 3, "onset_s": 19.0}, {"name": "wind", "motor": None, "onset_s": None}]
    s = score_flight(truth, parse_result(NEW))
    assert s["top1"] and s["found"] == [True, True] and s["onset_err_s"] == [pytest.approx(0.2)]
    wrong = score_flight([{"name": "motor_weak", "motor": 1, "onset_s": None}], parse_result(NEW))
    assert not wrong["top1"] and wrong["found"] == [False] and "motor_weak" in wrong["false_effects"]
    assert score_flight([], parse_result({"verdict": {"effect": "none", "confidence": 0.0}}))["top1"]
    amb = parse_result({"verdict": {"effect": "ambiguous", "leading": "wind", "confidence": 0.5}})
    assert not score_flight([{"name": "wind", "motor": None, "onset_s": None}], amb)["top1"]


def test_calibration_table_and_ece_by_hand():
    rows, ece = calibration([0.95, 0.95, 0.95, 0.95, 0.15, 0.15], [True, True, True, False, False, False])
    assert [(r["bin"], r["n"]) for r in rows] == [("0.1-0.2", 2), ("0.9-1.0", 4)]
    assert ece == pytest.approx(4 / 6 * abs(0.75 - 0.95) + 2 / 6 * abs(0.0 - 0.15))
    assert calibration([], []) == ([], None)


def test_summary_counts_and_markdown():
    def row(kind, truth, result):
        p = parse_result(result)
        return {"kind": kind, "truth": truth, "parsed": p, "score": score_flight(truth, p), "diagnose_s": 6.0,
                "log_s": 60.0}
    weak3 = [{"name": "motor_weak", "motor": 3, "onset_s": None}]
    rows = [row("single", weak3, OLD), row("single", [{"name": "motor_weak", "motor": 1, "onset_s": None}], OLD),
            row("none", [], {"verdict": {"effect": "wind", "confidence": 1.0}}),
            row("none", [], {"verdict": {"effect": "none", "confidence": 0.0}})]
    s = summarise(rows, {"motor_weak", "wind"})
    assert s["top1"] == 0.5 and s["none_false_positive_rate"] == 0.5
    assert s["confusion"]["motor_weak"] == {"motor_weak": 1, "wrong_motor": 1}
    assert s["diagnose_s_per_3min_mean"] == pytest.approx(18.0)
    md = markdown(s, "test")
    assert "| top-1, one effect | 50 % | >= 90% |" in md and "wrong_motor" in md


@pytest.mark.parametrize("generator", ["px4mix", "rotorpy"])
def test_one_flight_end_to_end(generator, tmp_path, capsys):
    pytest.importorskip("rotorpy")
    from tools.gap_benchmark import main

    out = tmp_path / "b.json"
    rc = main(["--generator", generator, "--suites", "single", "--effects", "thrust_scale", "--per-effect", "1",
               "--none", "0", "--duration", "30", "--boot", "20", "--workers", "1", "--quiet",
               "--cache", str(tmp_path / "cache"), "--json", str(out), "--markdown", str(tmp_path / "b.md")])
    assert rc == 0
    s = json.loads(out.read_text())
    assert s["flights"] == 1 and s["single"] == 1 and s["generator"] == generator
    row = s["rows"][0]
    assert row["truth"] == [{"name": "thrust_scale", "motor": None, "onset_s": None}]
    assert row["parsed"]["primary"] and row["log_s"] > 20 and row["diagnose_s"] > 0
    assert 0 < row["diagnose_cpu_s"] and set(row["confidence_evidence"]) >= {"raw", "heldout_lo", "shrink"}
    assert (tmp_path / "b.md").read_text().startswith(f"### generator `{generator}`")


def test_payload_truth_is_scored_as_the_librarys_mass_change():
    from tools.gap_benchmark import truth_label

    drop = {"name": "payload_drop", "params": {"mass_kg": 0.2, "drop_s": 21.5}, "onset_s": 21.5}
    assert truth_label(drop) == {"name": "mass_change", "motor": None, "onset_s": 21.5}
    weak = {"name": "motor_weak", "params": {"motor": 3, "eta": 0.8, "rotor_index": 2}, "onset_s": None}
    assert truth_label(weak) == {"name": "motor_weak", "motor": 3, "onset_s": None}
    p = parse_result({"verdict": {"effect": "mass_change", "confidence": 0.9, "onset_s": 21.6, "also": []}})
    assert score_flight([truth_label(drop)], p)["onset_err_s"] == [pytest.approx(0.1)]


def test_calibration_fit_on_one_suite_and_check_on_another(tmp_path):
    from tools import gap_calibrate as gc

    rng = np.random.default_rng(3)

    def rows(n):
        out = []
        for _ in range(n):
            raw = float(rng.uniform(0.3, 1.0))
            lo = float(rng.uniform(0.0, 0.9))
            right = bool(rng.uniform() < 1 / (1 + np.exp(-(-2.0 + 6.0 * lo))))  # truth depends on the held-out bound
            none = bool(rng.uniform() < 0.2)
            ev = {"raw": raw, "replay_worse": False, "grid_edge": False, "rival_within_noise": False,
                  "heldout_lo": lo, "best_heldout": 0.02, "shrink": lo}
            out.append({"parsed": {"primary": "none" if none else "wind", "supported": True},
                        "score": {"top1": right if not none else True}, "confidence_evidence": ev})
        return out

    train, test = tmp_path / "a.json", tmp_path / "b.json"
    train.write_text(json.dumps({"rows": rows(400)}))
    test.write_text(json.dumps({"rows": rows(400)}))
    coef = gc.fit(gc.load_rows([str(train)]))
    assert coef["EFFECT"][5] > 2.0  # the held-out lower bound carries the evidence
    assert coef["NONE_n"][0] == coef["NONE_n"][1]  # every none right: intercept from the smoothed rate, no blow-up
    tr = gc.load_rows([str(test)])
    y = np.array([r["score"]["top1"] for r in tr])
    from px4mix.gap.calibration import expected_calibration_error

    fitted = expected_calibration_error(gc.confidences(tr, coef), y)
    raw = expected_calibration_error(np.array([r["confidence_evidence"]["raw"] for r in tr]), y)
    assert fitted < 0.08 < raw


def test_a_member_fitted_throughout_keeps_no_onset_and_secondaries_are_calibrated():
    from tools.gap_scoring import secondaries

    # the set's thrust scale is throughout (onset_s None); the effect's own single-effect entry has an onset
    res = {"verdict": {"effect": "motor_lag", "motor": None, "onset_s": None, "confidence": 0.98,
                       "also": [{"effect": "thrust_scale", "motor": None, "onset_s": None, "keep_freq": 1.0}]},
           "effects": [{"name": "thrust_scale", "onset_s": 30.1}]}
    p = parse_result(res)
    assert p["reported"][1]["onset_s"] is None and p["reported"][1]["keep_freq"] == 1.0
    lag_ts = [{"name": "motor_lag", "motor": None, "onset_s": None}, {"name": "thrust_scale", "motor": None,
                                                                        "onset_s": None}]
    assert score_flight(lag_ts, p)["found"] == [True, True]
    wrong = {"verdict": {"effect": "com_offset", "confidence": 0.98, "onset_s": None,
                         "also": [{"effect": "wind", "onset_s": None, "confidence": 0.6}]}}
    onset = {"verdict": {"effect": "motor_lag", "confidence": 0.9, "onset_s": None,
                         "also": [{"effect": "thrust_scale", "onset_s": 12.0}]}}  # right name, wrong form
    fd = [{"name": "com_offset", "motor": None, "onset_s": None}, {"name": "frame_drag", "motor": None,
                                                                    "onset_s": None}]
    rows = [{"name": n, "truth": t, "parsed": parse_result(r)} for n, t, r in
            (("a", lag_ts, res), ("b", fd, wrong), ("c", lag_ts, onset))]
    s = secondaries(rows)
    assert (s["n"], s["right"]) == (3, 1)
    # bins: 0.9-1.0 holds a (0.98, right) and c (0.9 from the verdict, wrong); 0.6-0.7 holds b (wrong)
    assert s["ece"] == pytest.approx(2 / 3 * abs(0.5 - 0.94) + 1 / 3 * 0.6)
    assert [(w["name"], w["effect"]) for w in s["confident_wrong"]] == [("c", "thrust_scale")]
