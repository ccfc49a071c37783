"""A fixed-seed slice of the fuzz campaign (tools/fuzz_campaign.py, seed 15, the first inputs of each target),
run in this process: every damaged input ends in a read or a clean px4mix error, none in an internal error, a
hang, a memory blow-up, a multi-line message, a changed input file or a silent loss of data."""

from __future__ import annotations

import collections
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.fuzz.targets import SHARED, TARGETS  # noqa: E402
from tools.fuzz.worker import FAILURES, _digest, check_after_run, make_input, run_one, write_input  # noqa: E402

SEED = 15
SLICE = {"ulog": 300, "tlog": 150, "dataflash": 100, "csv_mapped": 120, "csv": 150, "vehicle": 600,
         "scenario": 900, "export": 150}  # 2470 inputs; the campaign's own indices 0..n-1


@pytest.mark.skipif(not (SHARED / "px4").is_dir(), reason=f"real logs not found at {SHARED}")
@pytest.mark.parametrize("name", sorted(SLICE))
def test_fixed_seed_slice_has_no_failures(name, tmp_path_factory):
    target = TARGETS[name]
    corpus = target.corpus(tmp_path_factory.getbasetemp() / "corpus")
    work = tmp_path_factory.mktemp(f"fz_{name}")
    counts = collections.Counter()
    failures = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(SLICE[name]):
            inp = make_input(target, SEED, i, corpus)
            path = write_input(inp, work / "in")
            before = _digest(work / "in")
            outcome, det = run_one(target, path, 20.0)
            outcome, det = check_after_run(target, inp, outcome, det, work / "in", before, work / "clean", 20.0)
            counts[outcome] += 1
            if outcome in FAILURES:
                failures.append((i, outcome, det.get("signature") or det.get("error"), inp.recipe))
    assert not failures, failures[:5]
    # the slice reaches the readers: not everything is refused at the door, not everything reads
    assert counts["ok"] > 0 and counts["clean"] > 0, counts


def _lossy_reader(path: Path):
    """A reader with the bug the silent-loss check exists for: on a damaged file it drops the second half of every
    signal and says nothing."""
    from px4mix.flightlog import FlightLog, Signal
    from px4mix.logs import read_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flog = read_log(path)
    if path.read_bytes() == (ROOT / "logs" / "sim_hover.ulg").read_bytes():
        return flog
    out = FlightLog({}, flog.meta)
    for s in flog.signals.values():
        n = len(s) // 2
        out.add(Signal.make(s.name, s.t_s[:n], s.values[:n], s.source))
    return out


def test_silent_loss_is_caught_and_explained_damage_is_not(tmp_path):
    from tools.fuzz.targets import Input, Target
    from tools.fuzz.worker import damaged_share, silent_loss

    clean = (ROOT / "logs" / "sim_hover.ulg").read_bytes()
    at = len(clean) // 2
    damaged = clean[:at] + bytes([clean[at] ^ 0xFF]) + clean[at + 1:]
    assert damaged_share(clean, damaged) == pytest.approx(1 / len(clean))
    assert damaged_share(clean, clean[:at]) == pytest.approx(0.5, abs=1e-6)  # a cut spans the rest of the file
    inp = Input({"in.ulg": damaged}, "in.ulg", clean={"in.ulg": clean})
    lossy = Target("lossy", None, _lossy_reader, 1.0, None)
    found = silent_loss(lossy, inp, _lossy_reader(write_input(inp, tmp_path / "in")), tmp_path / "clean", 20.0)
    assert found is not None and found["read_fraction"] == pytest.approx(0.5, abs=0.01), found
    # the real reader on the same one-byte damage: what it loses is within what the damage explains
    real = TARGETS["ulog"]
    assert silent_loss(real, inp, real.run(write_input(inp, tmp_path / "in")), tmp_path / "clean", 20.0) is None
