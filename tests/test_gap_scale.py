"""Thrust scale vs mass change by the rotors' moment authority (px4mix.gap.multi.scale_authority), a thrust scale
on the timed thrust next to a motor lag, a secondary judged in the channels it acts on, and the nominal's
inertia detail kept out of the INFO log. Synthetic logs of known truth (px4mix.gap.synthetic) and one real log."""

from __future__ import annotations

import logging
import warnings

import numpy as np
import pytest

from px4mix.gap import diagnose_gap
from px4mix.gap.diagnose import compose_verdict
from px4mix.gap.effects import EffectName
from px4mix.gap.multi import Member, SelectionRule, channel_fraction, forward_select, joint_stats, own_channels
from px4mix.gap.synthetic import synthetic_flight


def _diag(effects, seed=2, keep=None):
    flog = synthetic_flight(effects, seed=seed, duration_s=64.0, rate_hz=100.0)
    return diagnose_gap(flog, n_boot=30, keep=keep)


@pytest.fixture(scope="module")
def lag_and_thrust():
    keep = {}
    return _diag([("motor_lag", {"tau_s": 0.08}), ("thrust_scale", {"eps": 0.08})], keep=keep), keep


def test_a_thrust_scale_next_to_a_motor_lag_is_named_by_its_moments(lag_and_thrust):
    # alone, a mass change explains more than a thrust scale here (the unlagged moments contradict the scale),
    # so the primary starts as mass_change; the moments, fitted on the lagged thrust, scale with the force
    r, _ = lag_and_thrust
    v = r["verdict"]
    assert {v["effect"]} | {a["effect"] for a in v["also"]} == {"thrust_scale", "motor_lag"}
    st = v["scale_test"]
    assert st["separable"] and st["says"] == "thrust_scale"
    assert st["moment_over_force"] == pytest.approx(1.0, abs=0.05)
    assert st["moment_over_force_ci95"][0] > 0.9 and st["moment_rest_over_noise_power"] < 3.0
    ts = next(e for e in r["effects"] if e["name"] == "thrust_scale" and e["in_set"])
    assert ts["in_set"]
    assert "replaces mass_change" in v["reason"]
    lag = next(a for a in v["also"] if a["effect"] == "motor_lag")
    assert lag["params"]["tau_s"] == pytest.approx(0.08, rel=0.15)
    assert r["shrink"]["params"]["thrust_scale"] == pytest.approx(1.08, abs=0.003)  # the primary's joint fit


def test_the_thrust_scale_column_acts_on_the_lagged_thrust(lag_and_thrust):
    _, keep = lag_and_thrust
    prep = keep["prep"]
    lag = next(m for m in keep["set"].members if m.name == EffectName.MOTOR_LAG)
    ts = Member(EffectName.THRUST_SCALE, 0)
    js = joint_stats(prep, [lag, ts])
    theta = js.fit(np.ones(prep.n_blocks))
    eps = theta[js.cols[1]][0]
    assert eps == pytest.approx(0.08, abs=0.003)  # truth 0.08: (1 + eps) T_lagged
    # the column is the nominal thrust's plus the lag's offset (eps * T_lagged), on every channel
    Xf, _ = prep.filtered[EffectName.THRUST_SCALE][0]
    of = prep.filtered[EffectName.MOTOR_LAG][lag.cand][1]
    col = js.cols[1][0]
    assert js.G[:, col, col].sum() == pytest.approx(float(np.sum((Xf[:, :, 0] + of) ** 2)), rel=1e-9)
    assert abs(js.G[:, col, col].sum() - float(np.sum(Xf[:, :, 0] ** 2))) > 1e-4 * js.G[:, col, col].sum()


def test_a_mass_change_next_to_a_motor_lag_leaves_the_moments_alone():
    r = _diag([("motor_lag", {"tau_s": 0.08}), ("mass_change", {"mass_kg": 0.15})])
    v = r["verdict"]
    assert {v["effect"]} | {a["effect"] for a in v["also"]} == {"mass_change", "motor_lag"}
    st = v["scale_test"]
    assert st["separable"] and st["says"] == "mass_change" and abs(st["moment_over_force"]) < 0.05
    assert v["effect"] == "mass_change" and not v.get("ambiguous_with")
    assert r["shrink"]["params"]["mass_change_kg"] == pytest.approx(0.15, rel=0.1)


def test_a_scale_the_moments_cannot_judge_is_flagged_ambiguous_with_the_manoeuvre(lag_and_thrust):
    # the same flight, with the moment-rest gate at 0: nothing is separable; the scale member names the other
    # scale and the roll/pitch doublets, and as a primary it is at most 0.5 confident
    r, keep = lag_and_thrust
    prep, scores = keep["prep"], keep["scores"]
    primary = next(s for s in scores if s.name == EffectName.MASS_CHANGE)
    rule = SelectionRule(max_moment_rest_for_scale=0.0)
    fit = forward_select(prep, scores, primary, r["selection"]["n_eff"], rule=rule, n_boot=30,
                         noise_floor=keep["data"].white_noise_floor())
    assert fit.scale_test is not None and not fit.scale_test["separable"]
    names = [m.name for m in fit.members]
    assert sum(n in (EffectName.THRUST_SCALE, EffectName.MASS_CHANGE) for n in names) == 1
    verdict = {"kind": "effect", "effect": "mass_change", "reason": "x"}
    compose_verdict(verdict, prep, fit, scores)
    scale = next(m for m in verdict["members"] if m["effect"] in ("thrust_scale", "mass_change"))
    other = {"thrust_scale": "mass_change", "mass_change": "thrust_scale"}[scale["effect"]]
    assert scale["ambiguous_with"] == [other] and "roll/pitch doublets" in scale["separating_manoeuvre"]
    assert "not separable on this log" in verdict["reason"]
    for a in verdict["also"]:
        if a["effect"] == scale["effect"]:
            assert a["ambiguous_with"] == [other]


def test_a_secondary_is_judged_in_the_channels_it_acts_on():
    keep = {}
    r = _diag([("com_offset", {"x": 0.03, "y": 0.01}), ("frame_drag", {"c": 0.03})], seed=5, keep=keep)
    prep, fit = keep["prep"], keep["set"]
    assert [m.name.value for m in fit.members] == ["com_offset", "frame_drag"]
    fd = fit.members[1]
    assert own_channels(prep, fd).tolist() == [True, True, True, False, False, False]
    assert own_channels(prep, fit.members[0]).tolist()[3:] == [True, True, False]  # roll, pitch: r x F_z
    step = next(h for h in r["selection"]["forward"] if h.get("candidate") == "frame_drag")
    assert step["judged_in_channels"] == [0, 1, 2] and step["accepted"]
    # a newcomer acting where a member already acts (after the frame drag, anything on the force channels or,
    # like the CoM offset, on roll/pitch) may only refine that member's law: judged on the whole rest
    later = [h for h in r["selection"]["forward"][2:] if "judged_in_channels" in h]
    assert later and all(h["judged_in_channels"] == [0, 1, 2, 3, 4, 5] for h in later)
    # the rest in the force channels is a part of the whole rest: its gain share there is the larger one
    assert step["gain_of_rest_in_its_channels"] >= step["gain_of_rest"]
    js = joint_stats(prep, fit.members[:1])
    th = js.fit(np.ones(prep.n_blocks))
    frac = channel_fraction(prep, fit.members[:1], th, own_channels(prep, fd))
    of = prep.filtered[fit.members[0].name][fit.members[0].cand]
    res = prep.y - np.einsum("nck,k->nc", of[0], th)
    assert frac == pytest.approx(float(np.sum(res[:, :3] ** 2) / np.sum(res ** 2)), rel=1e-9)
    assert step["gain_of_rest_in_its_channels"] == pytest.approx(step["gain_of_rest"] / frac, rel=0.05)


def test_inertia_not_identifiable_is_a_note_not_an_info_line(shared_logs, caplog):
    from px4mix.logs import read_log
    from px4mix.logs.inspect import inspect_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flog = read_log(shared_logs / "ardupilot" / "log171.bin")
        with caplog.at_level(logging.DEBUG, logger="px4mix"):
            inspect_log(flog)
    inertia = [r for r in caplog.records if "inertia axis" in r.getMessage()]
    assert len(inertia) == 3 and all(r.levelno == logging.DEBUG for r in inertia)


def test_the_text_output_names_the_alternative_of_an_ambiguous_secondary(capsys):
    from px4mix.commands.gap import _print_result

    also = {"effect": "mass_change", "summary": "mass 1.054 kg", "share": 0.069, "share_ci": [0.055, 0.075],
            "ambiguous_with": ["thrust_scale"]}
    _print_result({"verdict": {"effect": "motor_lag", "confidence": 0.98, "motor": None, "share": 0.92,
                               "also": [also, {**also, "effect": "wind", "ambiguous_with": []}], "reason": "r"},
                   "effects": [], "shrink": {}})
    out = capsys.readouterr().out
    assert "also mass_change (or thrust_scale: not separable on this log): mass 1.054 kg" in out
    assert "also wind: mass" in out
