"""Two effects at once on px4mix's own simulator (closed loop, Dryden gusts, the motor lag on the thrust): the three
failure modes of the px4mix-generator pairs benchmark (session 5) on flights drawn exactly as
tools/gap_benchmark.py draws them (seed 3, a tuning seed), and the moment/force plausibility band of the
thrust-scale test."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from px4mix.gap import diagnose_gap
from px4mix.gap.multi import SelectionRule, scale_authority

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _pair(tmp_path_factory, index: int):
    from argparse import Namespace

    from px4mix.logs import read_log
    from tools.gap_benchmark import _px4mix_fly, px4mix_suite

    args = Namespace(seed=3, effects="", per_effect=1, none=0, duration=40.0)
    f = px4mix_suite(["pairs"], args)[index]
    path = _px4mix_fly(f, str(tmp_path_factory.mktemp("pairs")))
    keep = {}
    r = diagnose_gap(read_log(path), n_boot=40, seed=3, keep=keep)
    return f, r, keep


def _names(r):
    v = r["verdict"]
    return [v["effect"]] + [a["effect"] for a in v["also"]]


def test_a_drag_beside_another_effect_is_the_drag_not_wind(tmp_path_factory):
    # battery sag + rotor drag (no wind): the wind candidate nests the drag and gained the same 747 noise powers;
    # it was named (0.97). It must now earn its world-frame force against the drag alone, and does not.
    f, r, _ = _pair(tmp_path_factory, 2)
    assert [t["name"] for t in f["truth"]] == ["battery_sag", "rotor_drag"]
    assert _names(r) == ["battery_sag", "rotor_drag"]
    nested = [h for h in r["selection"]["forward"] if h.get("against_nested") == "rotor_drag"]
    assert nested and not nested[0]["accepted"] and nested[0]["gain_over_noise_power"] < 1.0
    drag = next(h for h in r["selection"]["forward"] if h.get("candidate") == "rotor_drag")
    assert drag["accepted"] and drag["gain_of_rest"] > 0.9


def test_a_wind_beside_blade_flapping_is_found_in_the_force_channels(tmp_path_factory):
    # the flapping moment leaves its gust-driven part in roll/pitch (thousands of noise powers), which a thrust
    # scale trims most; the wind acts in the force channels no member serves and takes most of their rest there
    f, r, keep = _pair(tmp_path_factory, 4)
    assert [t["name"] for t in f["truth"]] == ["blade_flapping", "wind"]
    assert _names(r) == ["blade_flapping", "wind"]
    fwd = r["selection"]["forward"]
    first = fwd[1]
    assert first["candidate"] != "wind" and not first["accepted"]  # the largest gain is the flapping's misfit
    apart = next(h for h in fwd if h.get("in_channels_no_member_serves"))
    assert apart["candidate"] == "wind" and apart["accepted"]
    assert apart["judged_in_channels"] == [0, 1, 2] and apart["gain_of_rest_in_its_channels"] > 0.8
    wind = next(a for a in r["verdict"]["also"] if a["effect"] == "wind")
    assert wind["keep_freq"] > 0.9  # kept on the channels it was judged in (on all six: 0 %, session 5)
    truth = dict(f["effects"])["wind"]
    heading = wind["params"]["force_heading_deg"]  # the drag pushes the vehicle along the wind
    assert min(abs(heading - truth["heading_deg"]) % 360, 360 - abs(heading - truth["heading_deg"]) % 360) < 25


def test_a_thrust_scale_beside_a_motor_lag_reprofiles_the_lag(tmp_path_factory):
    # alone the 149 ms lag fits 124 ms (the 11 % thrust error pulls it), where a thrust scale's moments
    # contradict the data and a mass change won; with the lag's tau re-profiled jointly the thrust scale fits
    f, r, keep = _pair(tmp_path_factory, 6)
    truth = dict(f["effects"])
    assert list(truth) == ["motor_lag", "thrust_scale"]
    v = r["verdict"]
    assert _names(r) == ["motor_lag", "thrust_scale"]
    ts = next(a for a in v["also"] if a["effect"] == "thrust_scale")
    assert ts["onset_s"] is None  # the throughout form: an onset must pay its parameter
    assert ts["params"]["thrust_scale"] == pytest.approx(1.0 + truth["thrust_scale"]["eps"], abs=0.01)
    lag = next(m for m in keep["set"].members if m.name.value == "motor_lag")
    tau = keep["prep"].cands[lag.name][lag.cand].fixed["tau_s"]
    assert tau == pytest.approx(truth["motor_lag"]["tau_s"], rel=0.1)
    assert v["scale_test"]["moment_over_force"] > 0.5


def test_a_moment_force_ratio_outside_0_1_reads_nothing():
    # a thrust error gives 1, a payload 0; an interval clear of [0, 1] (by the margin) means a member's misfit
    # set it: not separable. The same flight is separable with the default margin and not with a negative one.
    from px4mix.gap.synthetic import synthetic_flight

    keep = {}
    flog = synthetic_flight([("motor_lag", {"tau_s": 0.08}), ("thrust_scale", {"eps": 0.08})], seed=2,
                            duration_s=64.0, rate_hz=100.0)
    diagnose_gap(flog, n_boot=20, keep=keep)
    prep, members = keep["prep"], keep["set"].members
    rng = np.random.default_rng(0)
    boots = [np.bincount(rng.integers(0, prep.n_blocks, prep.n_blocks), minlength=prep.n_blocks).astype(float)
             for _ in range(30)]
    nf = keep["data"].white_noise_floor()
    ok = scale_authority(prep, members, boots, nf, SelectionRule())
    assert ok["ratio_plausible"] and ok["separable"] and ok["says"] == "thrust_scale"
    lo, hi = ok["moment_over_force_ci95"]
    assert 0.75 < lo <= hi < 1.25
    tight = scale_authority(prep, members, boots, nf, SelectionRule(scale_ratio_margin=-(1.0 - lo) - 0.05))
    assert not tight["ratio_plausible"] and not tight["separable"] and tight["says"] is None
