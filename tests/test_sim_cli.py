"""`px4mix sim` and `px4mix sim-batch` end to end (small), plus the batch runner's reproducibility."""

import json

import pytest

from px4mix.cli import main
from px4mix.logs import read_log
from px4mix.sim.batch import random_effects, run_batch


def test_sim_cli_writes_ulog_sidecar_and_tlog(tmp_path, capsys):
    out = tmp_path / "f.ulg"
    rc = main(["sim", "hover", "--out", str(out), "--duration", "6", "--seed", "4", "--tlog", str(tmp_path / "f.tlog"),
               "--effects", "ground_effect,motor_weak:motor=2:eta=0.8,wind:speed=5"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "ground_effect, motor_weak, wind" in text and "real time" in text
    assert out.exists() and (tmp_path / "f.truth.json").exists() and (tmp_path / "f.tlog").exists()
    truth = json.loads((tmp_path / "f.truth.json").read_text())["truth"]
    assert truth["seed"] == 4 and len(truth["effects"]) == 3
    assert read_log(out).duration_s == pytest.approx(6.0, abs=0.05)
    assert read_log(tmp_path / "f.tlog").has("attitude_q")


def test_sim_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["sim", "hover", "--out", str(tmp_path / "x.ulg"), "--effects", "motor_weak:eta=abc"]) == 6
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "eta='abc' is not a valid float" in err[0]
    assert main(["sim", str(tmp_path / "none.toml"), "--out", str(tmp_path / "x.ulg")]) == 3
    assert not (tmp_path / "x.ulg").exists()


def test_sim_batch_across_workers(tmp_path):
    index = run_batch("hover", 3, out_dir=tmp_path, seed0=10, workers=2, chunk=2, duration_s=4.0)
    assert [r["index"] for r in index["flights"]] == [0, 1, 2]
    assert all((tmp_path / r["ulog"]).exists() for r in index["flights"])
    assert json.loads((tmp_path / "index.json").read_text())["n_flights"] == 3
    for r in index["flights"]:
        truth = json.loads((tmp_path / r["ulog"].replace(".ulg", ".truth.json")).read_text())["truth"]
        assert [e["name"] for e in truth["effects"]] == r["effects"]
        assert truth["effects"] == [e.to_dict() for e in random_effects(r["seed"], 4.0, 4)]
    # reproducible: the same seed gives the same random effects, another seed others
    assert random_effects(10, 60, 4) == random_effects(10, 60, 4)
    assert any(random_effects(s, 60, 4) != random_effects(10, 60, 4) for s in range(11, 15))


def test_sim_batch_cli(tmp_path, capsys):
    rc = main(["sim-batch", "hover", "--n", "2", "--out-dir", str(tmp_path / "b"), "--duration", "3", "--workers", "1",
               "--no-randomize", "--effects", "wind:speed=2"])
    assert rc == 0
    assert "2 of hover" in capsys.readouterr().out
    index = json.loads((tmp_path / "b" / "index.json").read_text())
    assert [r["effects"] for r in index["flights"]] == [["wind"], ["wind"]]
