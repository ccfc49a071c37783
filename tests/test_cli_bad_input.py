"""Bad command-line input: each refusal is one line on stderr that names the flag or file and the problem, with its
documented exit code (README: 2 usage, 3 missing input, 4 corrupt input, 5 data cannot support it, 6 bad
parameters) and no traceback; nothing is written where an output was asked for."""

from __future__ import annotations

from pathlib import Path

import pytest

from px4mix.cli import main

HOVER_ULOG = Path(__file__).resolve().parents[1] / "logs" / "sim_hover.ulg"


def _refused(capsys, argv: list[str], code: int, *needles: str) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"px4mix {argv[0]}: error: "), err[0]
    assert "Traceback" not in err[0]
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    return err[0]


@pytest.mark.parametrize("argv, code, needles", [
    (["export", "MODEL", "--out", "OUT", "--margin", "11"], 6, ["--margin 11.0", "[0, 10]"]),
    (["verify", "EXPORT", "--vectors", "0"], 6, ["--vectors 0", ">= 1"]),
    (["verify", "EXPORT", "--rate-hz", "0"], 6, ["--rate-hz must be > 0"]),
    (["verify", "EXPORT", "--targets", "cortex-m0"], 6, ["--targets", "cortex-m0"]),
    (["fit", "LOG", "--out", "OUT", "--hidden", "8,x"], 6, ["--hidden", "'8,x'"]),
    (["fit", "LOG", "--out", "OUT", "--prior-sd", "0.02"], 6, ["--prior-sd", "'0.02'"]),
    (["fit", "LOG", "--out", "OUT", "--features", "z_m,bogus"], 6, ["--features: unknown ['bogus']", "sets: none, x1"]),
    (["fit", "LOG", "--out", "OUT", "--motor-inputs", "bogus"], 6,
     ["--motor-inputs: unknown ['bogus']", "names: rotor_v_axial_mps, rotor_yaw_rate_radps"]),
    (["gap", "LOG", "--boot", "5"], 6, ["--boot must be >= 10, got 5"]),
    (["ident", "LOG", "--rate", "5000"], 6, ["--rate 5000.0", "1..1000 Hz"]),
    (["sim", "--out", "OUT"], 6, ["needs a SCENARIO"]),
    (["sim", "hover", "--vehicle", "sih_quadx", "--out", "OUT"], 6, ["--vehicle goes with --replay"]),
    (["sim", "hover", "--mapping", "acsl", "--out", "OUT"], 6, ["--mapping goes with --replay"]),
    (["sim", "hover", "--duration", "-1", "--out", "OUT"], 6, ["--duration -1.0", "> 0 s"]),
    (["sim", "hover", "--mixer", "no_such_dir", "--out", "OUT"], 6, ["--mixer no_such_dir", "neither 'px4'"]),
])
def test_bad_argument_values(capsys, tmp_path, argv, code, needles):
    argv = [str(tmp_path / a) if a in ("MODEL", "OUT", "EXPORT") else str(HOVER_ULOG) if a == "LOG" else a
            for a in argv]
    _refused(capsys, argv, code, *needles)
    assert not (tmp_path / "OUT").exists()


def test_replay_with_a_scenario_too(capsys, tmp_path):
    _refused(capsys, ["sim", "hover", "--replay", str(HOVER_ULOG), "--out", str(tmp_path / "o")], 6,
             "either a SCENARIO or --replay LOG, not both")


def test_replay_of_a_missing_and_of_a_corrupt_log(capsys, tmp_path):
    _refused(capsys, ["sim", "--replay", str(tmp_path / "gone.ulg"), "--out", str(tmp_path / "o")], 3, "gone.ulg")
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"ULog\x01\x12\x35" + bytes(40))
    _refused(capsys, ["sim", "--replay", str(bad), "--out", str(tmp_path / "o")], 4, "bad.ulg")
    assert not (tmp_path / "o").exists()


def test_gap_with_several_logs_names_the_bad_one(capsys, tmp_path):
    """Every log is read before any analysis: a corrupt second log fails the run naming that file, and no JSON is
    written for the first."""
    bad = tmp_path / "second.ulg"
    bad.write_bytes(HOVER_ULOG.read_bytes()[:100])
    out = tmp_path / "gap.json"
    _refused(capsys, ["gap", str(HOVER_ULOG), str(bad), "--json", str(out)], 4, "second.ulg")
    assert not out.exists()
    _refused(capsys, ["gap", str(HOVER_ULOG), str(tmp_path / "missing.ulg"), "--json", str(out)], 3, "missing.ulg")


def test_gap_with_a_missing_or_corrupt_reference(capsys, tmp_path):
    """`--vehicle` names a reference flight or a vehicle description; either way a bad one is named."""
    out = tmp_path / "gap.json"
    _refused(capsys, ["gap", str(HOVER_ULOG), "--vehicle", str(tmp_path / "ref.ulg"), "--json", str(out)], 3,
             "ref.ulg")
    ref = tmp_path / "ref.ulg"
    ref.write_bytes(b"not a log at all")
    _refused(capsys, ["gap", str(HOVER_ULOG), "--vehicle", str(ref), "--json", str(out)], 4, "ref.ulg")
    assert not out.exists()
