"""The logs bundled in logs/ are what tools/make_bundled_logs.py produces with today's simulator and writers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from px4mix.flightlog import SignalName as S
from px4mix.logs import read_log

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import make_bundled_logs  # noqa: E402


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundled")
    make_bundled_logs.make(out)
    return out


@pytest.mark.parametrize("suffix", [".ulg", ".tlog"])
def test_bundled_hover_matches_a_fresh_simulation(regenerated, suffix):
    bundled, fresh = read_log(ROOT / "logs" / f"sim_hover{suffix}"), read_log(regenerated / f"sim_hover{suffix}")
    assert set(bundled.signals) == set(fresh.signals)
    for name in (S.POSITION_NED, S.ATTITUDE_Q, S.MOTOR_OUTPUT, S.BATTERY_VOLTAGE):
        a, b = bundled[name], fresh[name]
        assert a.t_s.shape == b.t_s.shape, f"{name}: rerun python tools/make_bundled_logs.py"
        np.testing.assert_allclose(a.values, b.values, atol=1e-3, err_msg=f"{name}: rerun tools/make_bundled_logs.py")
    # the flight itself: 20 s hover at 2 m between take-off and landing
    pos = bundled[S.POSITION_NED]
    assert (-pos.values[:, 2]).max() == pytest.approx(2.0, abs=0.1)
    assert 26.0 < bundled.segments.in_air_s < 28.5


def test_bundled_truth_sidecar_says_no_effects():
    truth = json.loads((ROOT / "logs" / "sim_hover.truth.json").read_text())["truth"]
    assert truth["effects"] == [] and truth["seed"] == 0
