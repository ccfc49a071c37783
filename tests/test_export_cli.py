"""`px4mix export` / `px4mix verify` end to end, JSON report shape, exit codes, and a trained model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from px4mix.cli import main
from px4mix.export.examples import paper_nn_artifact, sample_inputs
from px4mix.models.artifact import save_artifact


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    save_artifact(d / "m", paper_nn_artifact())
    u, x = sample_inputs(6000, 1)
    np.savez(d / "cal.npz", u=u, x=x)
    return d


@pytest.mark.slow
def test_export_then_verify_json(model, capsys):
    assert main(["export", str(model / "m"), "--out", str(model / "e"), "--target", "cortex-m4",
                 "--calibration", str(model / "cal.npz")]) == 0
    capsys.readouterr()
    rc = main(["verify", str(model / "e"), "--json", "--vectors", "20000", "--max-cpu", "5",
                 "--targets", "cortex-m4"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and rep["ok"]
    assert rep["host"]["bit_exact"] and rep["host"]["n_vectors"] == 20000 and rep["host"]["sanitizers_clean"]
    assert {"max_err", "rms_err", "budget", "units"} <= set(rep["accuracy"])
    m4 = rep["targets"]["cortex-m4"]
    if m4["available"]:
        assert {"bit_exact", "instructions_per_cycle", "cycles_est", "flash_bytes", "ram_bytes", "cpu_percent"} <= set(m4)
        assert len(m4["cycles_est"]) == 2 and m4["within_cpu_budget"]
        # over a CPU budget: the command fails with the verification exit code
        assert main(["verify", str(model / "e"), "--vectors", "2000", "--max-cpu", "0.001", "--targets",
                     "cortex-m4"]) == 7
        assert "FAIL" in capsys.readouterr().out


def test_bad_input_one_line_errors(model, capsys):
    assert main(["export", str(model / "m"), "--out", str(model / "x"), "--prefix", "3d"]) == 8
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a valid C identifier" in err[0]
    assert main(["verify", str(model / "nope")]) == 3
    assert main(["export", str(model / "m"), "--out", str(model / "x"), "--calibration", str(model / "m" / "model.json")]) == 6
    assert not (model / "x").exists()


@pytest.mark.slow
def test_trained_model_exports_and_verifies(tmp_path):
    """A model from the real trainer (px4mix.models) on synthetic flights: export + verify end to end."""
    from px4mix.export import export_model
    from px4mix.export.verify import VerifyOptions, verify
    from px4mix.models.artifact import load_artifact
    from px4mix.models.dataset import build_dataset
    from px4mix.models.pipeline import FitConfig, fit_logs
    from px4mix.models.synthetic import synthetic_flight
    from px4mix.vehicle import preset

    veh = preset("sih_quadx")
    logs = [synthetic_flight(veh, seed=s, duration_s=20).log for s in range(3)]
    fit_logs(logs, FitConfig(models=("baseline_subset", "nn"), split="flight", ensemble=2, epochs=10, progress=False),
             vehicle=veh, out_dir=tmp_path / "fit")
    art = load_artifact(tmp_path / "fit" / "models" / "nn")
    ds = build_dataset(logs, veh)
    export_model(tmp_path / "fit" / "models" / "nn", tmp_path / "e", calibration=(ds.u, ds.features(art.features)))
    r = verify(tmp_path / "e", VerifyOptions(n_vectors=20000, sanitizer_vectors=5000, targets=("cortex-m4",)))
    assert r["host"]["bit_exact"] and r["accuracy"]["ok"]
    assert r["accuracy"]["max_err_percent_of_range"] <= 0.05
    if r["targets"]["cortex-m4"]["available"]:
        assert r["targets"]["cortex-m4"]["bit_exact"] and r["targets"]["cortex-m4"]["instructions_per_cycle"] <= 1000
    # the trained quadratic-feature sqrt baseline (eq. 12) too
    sub = load_artifact(tmp_path / "fit" / "models" / "baseline_subset")
    assert sub.meta["feature_map"] == "quadratic"
    export_model(tmp_path / "fit" / "models" / "baseline_subset", tmp_path / "es",
                 calibration=(ds.u, ds.features(sub.features)), onnx=False)
    r = verify(tmp_path / "es", VerifyOptions(n_vectors=5000, sanitizer_vectors=2000, targets=()))
    assert r["host"]["bit_exact"] and r["accuracy"]["max_err_percent_of_range"] <= 0.05


def test_calibration_from_a_real_log(model, tmp_path, capsys):
    """Ranges calibrated on a real PX4 SITL flight (sample_px4_events.ulg): export + host verify via the CLI."""
    logs = Path(__file__).parents[1].parent / "shared" / "logs"
    log = logs / "px4" / "sample_px4_events.ulg"
    if not logs.is_dir():
        pytest.skip(f"real logs not found at {logs}")
    assert main(["export", str(model / "m"), "--out", str(tmp_path / "e"), "--calibration", str(log), "--no-onnx"]) == 0
    meta = json.loads((tmp_path / "e" / "export.json").read_text())
    assert meta["calibration"]["source"] == str(log) and meta["calibration"]["n_calibration"] > 50
    fz = meta["plan"]["inputs_u"][0]
    assert 2.0 < fz["lo"] < fz["hi"] < 60.0  # the SITL quad's collective thrust range in N, with margin
    capsys.readouterr()
    rc = main(["verify", str(tmp_path / "e"), "--json", "--vectors", "5000", "--targets", "none"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["host"]["bit_exact"] and rep["host"]["sanitizers_clean"], rep["host"]
    assert rc == (0 if rep["ok"] else 7)
