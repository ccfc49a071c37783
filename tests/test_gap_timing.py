"""The nominal's timing alignment (the log's stamping of commands against states), the motor lag on rotor speed,
and the noise-power test secondaries must pass (px4mix.gap; issue 11, session 4)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from px4mix.flightlog import SignalName
from px4mix.gap import diagnose_gap
from px4mix.gap.nominal import nominal_from_vehicle
from px4mix.gap.residuals import MAX_ALIGN_S, prepare, shift_later
from px4mix.gap.synthetic import synthetic_flight
from px4mix.vehicle import preset


def _stamped_early(flog, shift_s: float):
    """The same flight with the motor commands stamped ``shift_s`` before they act (as RotorPy's are, ~6 ms)."""
    sig = flog[SignalName.MOTOR_OUTPUT]
    signals = dict(flog.signals)
    signals[SignalName.MOTOR_OUTPUT] = dataclasses.replace(sig, t_s=sig.t_s - shift_s)
    return dataclasses.replace(flog, signals=signals)


def test_shift_later_is_a_delay():
    u = np.arange(10.0)[:, None]
    assert shift_later(u, 2.0)[5, 0] == pytest.approx(3.0)
    assert shift_later(u, 0.5)[5, 0] == pytest.approx(4.5)


def test_stamping_offset_is_aligned_in_the_nominal_and_is_no_actuator_delay():
    """Commands stamped 6 ms early: without the alignment a 6 ms shift held most of a clean flight's residual
    and a spurious delay took it; with it the clean flight is at the noise and the verdict is none."""
    flog = _stamped_early(synthetic_flight(None, seed=2, duration_s=40.0, rate_hz=250.0), 0.006)
    model = nominal_from_vehicle(preset("sih_quadx"), "test")
    data = prepare(flog, model)
    assert data.alignment_s == pytest.approx(0.006, abs=0.0012)
    assert any(n.startswith("timing: motor commands aligned") for n in data.notes)
    assert data.u_unaligned is not None and not np.allclose(data.u_unaligned, data.u)
    raw = model.predict(model.rotor_thrust_n(data.u_unaligned, data.dt_s), data.vel_ned_mps, data.R_frd2ned,
                        data.w_frd_radps)
    sse = lambda pred: float(np.sum((data.lowpass(data.meas - pred)[data.ok] / data.noise_sigma) ** 2))  # noqa: E731
    assert sse(data.pred) < 0.5 * sse(raw)  # the stamping held more than half of the clean flight's residual
    r = diagnose_gap(flog, n_boot=20)
    assert r["verdict"]["effect"] == "none", r["verdict"]
    assert all((e.get("heldout_reduction") or 0) < 0.02 for e in r["effects"])
    clean = prepare(synthetic_flight(None, seed=2, duration_s=40.0, rate_hz=250.0), model)
    assert clean.alignment_s < 0.0012  # nothing to align on a log stamped right


def test_alignment_never_takes_a_real_delay():
    """A 30 ms actuator delay on a log stamped right: the alignment stops at MAX_ALIGN_S, the delay is still
    named, and its reported value is the whole delay (alignment included)."""
    r = diagnose_gap(synthetic_flight("actuator_delay", {"delay_s": 0.03}, seed=1, duration_s=48.0, rate_hz=250.0),
                     n_boot=20)
    notes = [n for n in r["nominal"]["notes"] if n.startswith("timing")]
    assert not notes or float(notes[0].split("aligned ")[1].split(" ms")[0]) <= 1000 * MAX_ALIGN_S + 1e-6
    assert r["verdict"]["effect"] == "actuator_delay"
    assert r["effects"][0]["params"]["delay_s"] == pytest.approx(0.03, abs=0.003)


def test_speed_lag_loses_mean_thrust_when_commands_swing():
    """A first-order lag on rotor speed (thrust ~ w^2) equals the thrust lag for small steps but, with the
    commands swinging, the smaller lagged swing of w^2 has a lower mean: the loss a delay flight's limit cycle
    shows on RotorPy, which a thrust-lag nominal leaves to a false mass change."""
    model = nominal_from_vehicle(preset("sih_quadx"), "test")
    dt, n = 0.004, 5000
    t = np.arange(n) * dt
    u_small = np.full((n, 4), 0.5) + 0.005 * (np.sin(2 * math.pi * 2 * t) > 0)[:, None]
    a = model.rotor_thrust_n(u_small, dt)
    b = model.rotor_thrust_n(u_small, dt, lag_on_speed=True)
    assert np.max(np.abs(a - b)) < 2e-3 * model.t_max_n
    u_big = np.clip(0.5 + 0.4 * np.sign(np.sin(2 * math.pi * 4 * t)), 0, 1)[:, None] * np.ones((1, 4))
    a = model.rotor_thrust_n(u_big, dt)[1000:].mean()
    b = model.rotor_thrust_n(u_big, dt, lag_on_speed=True)[1000:].mean()
    assert a == pytest.approx(model.t_max_n * model.rel_thrust(u_big)[1000:].mean(), rel=0.01)
    assert 0.02 < (a - b) / a < 0.3


def test_forward_selection_reports_gain_against_the_noise_power_and_can_stop_on_it():
    from px4mix.gap.multi import SelectionRule, forward_select
    from px4mix.gap.diagnose import fitted_nominal
    from px4mix.gap.effects import build_candidates
    from px4mix.gap.select import prepare_stats, score_effects

    flog = synthetic_flight([("thrust_scale", {"eps": -0.08}), ("com_offset", {"x": 0.02})], seed=3,
                            duration_s=40.0, rate_hz=100.0)
    _, model, data, _, _ = fitted_nominal(flog)
    cands, _ = build_candidates(data, model, {})
    prep = prepare_stats(data, cands)
    scores, info = score_effects(prep, n_boot=20)
    floor = data.white_noise_floor()
    fit = forward_select(prep, scores, scores[0], info["n_eff"], n_boot=20, noise_floor=floor)
    assert {m.name.value for m in fit.members} == {"thrust_scale", "com_offset"}
    step = fit.history[1]
    assert step["accepted"] and step["gain_over_noise_power"] > 10
    assert step["rest_over_noise_power"] >= step["gain_over_noise_power"]
    strict = forward_select(prep, scores, scores[0], info["n_eff"], n_boot=20, noise_floor=floor,
                            rule=SelectionRule(min_gain_over_noise=10 * step["gain_over_noise_power"],
                                               min_share_of_excess=2.0))
    assert len(strict.members) == 1 and not strict.history[1]["accepted"]
    # either test suffices: a gain of many noise powers, or most of what is left above the noise
    assert step["share_of_excess_over_noise"] > 0.5
    either = forward_select(prep, scores, scores[0], info["n_eff"], n_boot=20, noise_floor=floor,
                            rule=SelectionRule(min_gain_over_noise=10 * step["gain_over_noise_power"]))
    assert len(either.members) == 2


def test_none_with_a_significant_small_effect_is_not_a_confident_none():
    """A none verdict while an effect's held-out reduction is significant (CI above 0.5 %) but under the
    threshold: confidence capped at 0.5 and the effect listed as possible; a plain none stays confident."""
    from px4mix.gap.confidence import apply_confidence
    from px4mix.gap.effects import EffectName
    from px4mix.gap.select import EffectScore, decide

    def score(name, red, ci):
        s = EffectScore(EffectName(name), red, ci, 1.0, -10.0, 1, 0, np.zeros(1), [])
        s.boot_heldout = np.clip(np.random.default_rng(0).normal(red, (ci[1] - ci[0]) / 4, 100), -1, 1)
        return s

    info = {"bic_none": 0.0, "selection_freq_none": 1.0}
    small = [score("ground_effect", 0.02, (0.008, 0.035))]
    v = decide(small, info)
    v["supported"] = True
    apply_confidence(v, None, small, info)
    assert v["effect"] == "none" and v["confidence"] <= 0.5 and v["possible"] == ["ground_effect"]
    assert "significant but too small to name" in v["reason"]
    plain = [score("ground_effect", 0.002, (-0.004, 0.01))]
    v = decide(plain, info)
    v["supported"] = True
    apply_confidence(v, None, plain, info)
    assert v["effect"] == "none" and v["confidence"] > 0.9 and "possible" not in v
