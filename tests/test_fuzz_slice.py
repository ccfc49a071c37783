"""A fixed-seed slice of the fuzz campaign (tools/fuzz_campaign.py, seed 15, the first inputs of each target),
run in this process: every damaged input ends in a read or a clean px4mix error, none in an internal error, a
hang, a memory blow-up, a multi-line message or a changed input file."""

from __future__ import annotations

import collections
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.fuzz.targets import SHARED, TARGETS  # noqa: E402
from tools.fuzz.worker import FAILURES, _digest, make_input, run_one, write_input  # noqa: E402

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
            if outcome in ("ok", "clean") and _digest(work / "in") != before:
                outcome = "modified_input"
            counts[outcome] += 1
            if outcome in FAILURES:
                failures.append((i, outcome, det.get("signature") or det.get("error"), inp.recipe))
    assert not failures, failures[:5]
    # the slice reaches the readers: not everything is refused at the door, not everything reads
    assert counts["ok"] > 0 and counts["clean"] > 0, counts
