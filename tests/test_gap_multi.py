"""Several effects at once, faults with an onset, the new effects and PX4 motor numbering, on synthetic logs of
known truth (px4mix.gap.synthetic); and the calibration arithmetic (reliability table, ECE)."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.gap import diagnose_gap
from px4mix.gap.calibration import expected_calibration_error, fit_logistic, reliability_table
from px4mix.gap.onset import scan
from px4mix.gap.residuals import prepare
from px4mix.gap.nominal import nominal_from_vehicle
from px4mix.gap.synthetic import synthetic_flight
from px4mix.vehicle import preset


def _diag(effects, seed=1, duration_s=64.0):
    return diagnose_gap(synthetic_flight(effects, seed=seed, duration_s=duration_s, rate_hz=100.0), n_boot=30)


def test_two_effects_are_both_named_with_shares_and_px4_motor_numbers():
    r = _diag([("wind", {"speed": 4.0, "heading_deg": 60.0}), ("motor_weak", {"motor": 2, "eta": 0.85})])
    v = r["verdict"]
    assert v["effect"] == "wind" and v["motor"] is None
    assert [a["effect"] for a in v["also"]] == ["motor_weak"]
    weak = v["also"][0]
    assert weak["motor"] == 2 and weak["rotor_index"] == 1  # Motor 2 is CA_ROTOR1
    assert weak["params"]["efficiency"] == pytest.approx(0.85, abs=0.01)
    assert weak["onset_s"] is None and v["onset_s"] is None
    assert set(weak) >= {"effect", "motor", "share", "params", "onset_s"}
    # shares are Shapley values of the held-out reduction: they add up to the set's reduction, each in its CI
    total = v["share"] + weak["share"]
    assert total == pytest.approx(1.0 - r["shrink"]["after"] ** 2 / r["shrink"]["before"] ** 2, abs=0.01)
    assert v["share"] > weak["share"] > 0.1
    for s, ci in ((v["share"], v["share_ci"]), (weak["share"], weak["share_ci"])):
        assert ci[0] <= s <= ci[1]
    e = {x["name"]: x for x in r["effects"] if "share" in x}
    assert e["wind"]["in_set"] and e["motor_weak"]["in_set"] and not e["com_offset"]["in_set"]
    assert e["com_offset"]["share"] == 0.0
    # the set shrinks the gap further than the primary alone
    assert r["shrink"]["fraction"] > 0.8 and r["shrink"]["effects"] == ["wind", "motor_weak"]


def test_one_effect_stops_at_one():
    r = _diag([("com_offset", {"x": 0.02})], seed=3)
    assert r["verdict"]["effect"] == "com_offset" and r["verdict"]["also"] == []
    fwd = r["selection"]["forward"]
    assert fwd[0]["added"] == "com_offset" and fwd[1]["accepted"] is False


def test_motor_fault_mid_flight_has_its_onset():
    r = _diag([("motor_weak", {"motor": 1, "eta": 0.7, "start": 30.0})])
    v = r["verdict"]
    assert v["effect"] == "motor_weak" and v["motor"] == 1 and v["rotor_index"] == 0
    assert v["onset_s"] == pytest.approx(30.0, abs=0.5)
    assert r["shrink"]["fraction"] > 0.8
    assert "motor 1 (CA_ROTOR0) efficiency 0.70" in v["summary"] and "from t = 30.0" in v["summary"]
    e = next(x for x in r["effects"] if x["name"] == "motor_weak")
    assert e["onset_s"] == pytest.approx(30.0, abs=0.5)
    lo, hi = e["onset_ci"]["ci95"]
    assert lo <= 30.0 <= hi + 0.05


def test_payload_drop_is_a_mass_change_with_an_onset_and_a_steady_one_is_not():
    r = _diag([("mass_change", {"mass_kg": 0.15, "drop_s": 25.0})])
    v = r["verdict"]
    assert v["effect"] == "mass_change" and v["onset_s"] == pytest.approx(25.0, abs=0.5)
    p = next(x for x in r["effects"] if x["name"] == "mass_change")["params"]
    assert p["mass_before_onset_kg"] == pytest.approx(1.15, abs=0.01)
    r = _diag([("mass_change", {"mass_kg": 0.12})], seed=2)
    assert r["verdict"]["effect"] == "mass_change" and r["verdict"]["onset_s"] is None
    p = next(x for x in r["effects"] if x["name"] == "mass_change")["params"]
    assert p["mass_kg"] == pytest.approx(1.12, abs=0.01)


@pytest.mark.parametrize("effect,params,key,value", [
    ("blade_flapping", {"k_flap": 2e-5}, "k_flap_nm_per_mps_per_rotor_at_max_speed", 2e-5 * 1000.0),
    ("frame_drag", {"c": 0.03}, "c_quad_n_per_mps2", 0.03),
])
def test_new_aerodynamic_effects_are_named_and_recovered(effect, params, key, value):
    r = _diag([(effect, params)], seed=4)
    assert r["verdict"]["effect"] == effect
    best = next(x for x in r["effects"] if x["name"] == effect)
    assert best["params"][key] == pytest.approx(value, rel=0.05)  # synthetic omega_max = 1000 rad/s


def test_onset_scan_finds_a_step_in_noise():
    v = preset("sih_quadx")
    flog = synthetic_flight([("motor_weak", {"motor": 4, "eta": 0.8, "start": 41.3})], seed=5, duration_s=60.0,
                            rate_hz=100.0)
    model = nominal_from_vehicle(v, "preset")
    d = prepare(flog, model)
    x = d.thrust_nom_n[:, 3:4] * model.thrust_jacobian[:, 3][None, :]
    s = scan(d, x, "after")
    assert s["onset_s"] == pytest.approx(41.3, abs=0.1)
    assert s["theta"] == pytest.approx(-0.2, abs=0.01)
    before = scan(d, x, "before")  # "weak until t" explains the weak stretch only with the wrong sign structure
    assert before is None or before["reduction"] < 0.5 * s["reduction"]


def test_reliability_table_and_ece():
    conf = np.array([0.95] * 20 + [0.55] * 20)
    right = np.array([1] * 19 + [0] + [1] * 11 + [0] * 9, dtype=bool)
    tab = reliability_table(conf, right, bins=(0.0, 0.5, 0.9, 1.0))
    assert [b["n"] for b in tab] == [0, 20, 20]
    assert tab[2]["accuracy"] == pytest.approx(0.95) and tab[1]["accuracy"] == pytest.approx(0.55)
    assert expected_calibration_error(conf, right, bins=(0.0, 0.5, 0.9, 1.0)) == pytest.approx(0.0, abs=1e-12)
    assert expected_calibration_error(np.full(40, 0.99), right) == pytest.approx(0.99 - 30 / 40)
    # logistic recalibration of an over-confident score recovers the true rate
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, 4000)
    y = rng.uniform(size=x.size) < 1 / (1 + np.exp(-(0.5 + 0.4 * x)))
    b = fit_logistic(x[:, None], y)
    assert b == pytest.approx([0.5, 0.4], abs=0.12)


def test_translational_lift_is_named_and_its_coefficient_recovered():
    r = _diag([("translational_lift", {"k_h": 3e-3})], seed=4)
    assert r["verdict"]["effect"] == "translational_lift" and r["verdict"]["also"] == []
    best = next(x for x in r["effects"] if x["name"] == "translational_lift")
    assert best["params"]["k_h_n_per_mps2_per_rotor"] == pytest.approx(3e-3, rel=0.05)
    # a thrust error is not mistaken for it (the lift grows with speed squared, not with the commanded thrust)
    r = _diag([("thrust_scale", {"eps": -0.06})], seed=4)
    assert r["verdict"]["effect"] == "thrust_scale"
    lift = next(x for x in r["effects"] if x["name"] == "translational_lift")
    assert lift["heldout_reduction"] < 0.5 * r["effects"][0]["heldout_reduction"]


@pytest.mark.parametrize("eps", [-0.07, 0.06])
def test_thrust_change_mid_flight_has_its_onset_and_sign(eps):
    r = _diag([("thrust_scale", {"eps": eps, "start": 37.0})], seed=6)
    v = r["verdict"]
    assert v["effect"] == "thrust_scale" and v["onset_s"] == pytest.approx(37.0, abs=0.5)
    e = next(x for x in r["effects"] if x["name"] == "thrust_scale")
    assert e["params"]["thrust_scale"] == pytest.approx(1.0 + eps, abs=0.01)
    # the same flight without the change is "throughout" (the onset candidate pays its extra parameter)
    r = _diag([("thrust_scale", {"eps": eps})], seed=6)
    assert r["verdict"]["effect"] == "thrust_scale" and r["verdict"]["onset_s"] is None


def test_rotor_drag_at_the_hubs_with_its_moments_is_found_and_the_centre_of_mass_form_still_is():
    # RotorPy's rotor drag acts at each hub on the hub's own airspeed: yaw-rate and roll/pitch-rate damping on
    # top of the force; a force-only regressor leaves those moments and loses to wind or blade flapping
    r = _diag([("rotor_drag", {"c": 1.5e-4, "c_z": 1.0e-4, "hub": True})], seed=7)
    assert r["verdict"]["effect"] == "rotor_drag"
    e = next(x for x in r["effects"] if x["name"] == "rotor_drag")
    assert e["params"]["c_h_n_per_mps_per_rotor_at_max_speed"] == pytest.approx(0.15, rel=0.05)
    assert e["params"]["c_axial_n_per_mps_per_rotor_at_max_speed"] == pytest.approx(0.10, rel=0.1)
    assert r["shrink"]["fraction"] > 0.8
    r = _diag([("rotor_drag", {"c": 1.5e-4})], seed=7)  # px4mix.sim's form: the force at the centre of mass
    e = next(x for x in r["effects"] if x["name"] == "rotor_drag")
    assert r["verdict"]["effect"] == "rotor_drag" and "c_axial_n_per_mps_per_rotor_at_max_speed" not in e["params"]
    assert e["params"]["c_h_n_per_mps_per_rotor_at_max_speed"] == pytest.approx(0.15, rel=0.05)


def test_a_secondary_next_to_a_dominant_primary_is_kept():
    # a 54 mm CoM offset seen through a quiet gyro holds > 99.99 % of the noise-weighted residual power; the
    # quadratic frame drag it leaves is plain in what remains and must not be cut by a fraction-of-the-gap floor
    flog = synthetic_flight([("com_offset", {"x": 0.05, "y": 0.02}), ("frame_drag", {"c": 0.004})], seed=8,
                            duration_s=64.0, rate_hz=100.0, gyro_noise=5e-6)
    r = diagnose_gap(flog, n_boot=30)
    v = r["verdict"]
    assert v["effect"] == "com_offset" and [a["effect"] for a in v["also"]] == ["frame_drag"]
    step = next(h for h in r["selection"]["forward"] if h.get("candidate") == "frame_drag")
    assert step["accepted"] and step["gain_of_gap"] < 1e-4 < 0.15 < step["gain_of_rest"]
    assert v["also"][0]["params"]["c_quad_n_per_mps2"] == pytest.approx(0.004, rel=0.1)


@pytest.mark.parametrize("drain_v, flagged", [((15.0, 14.8), True), ((16.0, 14.4), False)])
def test_a_thrust_scale_the_voltage_cannot_tell_from_battery_sag_is_flagged(drain_v, flagged):
    # a constant 8 % thrust error while the logged voltage drains (PX4 compensating it): over 1.3 % of the pack a
    # one-parameter battery sag in its place fits within a noise power (px4mix pairs seed 8: 1.3, named thrust
    # scale at 0.76); over 10 % it fits worse by far
    r = diagnose_gap(synthetic_flight([("thrust_scale", {"eps": -0.08})], seed=2, duration_s=64.0, rate_hz=100.0,
                                      logged_voltage_v=drain_v), n_boot=20, seed=3)
    v = r["verdict"]
    assert v["effect"] == "thrust_scale" and "battery_sag" not in r["verdict"]["not_testable"]
    if flagged:
        assert v["ambiguous_with"] == ["battery_sag"] and v["confidence"] <= 0.5
        assert "voltage" in v["separating_manoeuvre"] and "thrust_scale or battery_sag" in v["reason"]
    else:
        assert v["ambiguous_with"] == [] and v["confidence"] > 0.9


def test_a_battery_sag_over_a_draining_pack_is_not_flagged_and_secondaries_carry_a_confidence():
    r = _diag([("battery_sag", {}), ("com_offset", {"x": 0.02})], seed=2)
    v = r["verdict"]
    assert [v["effect"]] + [a["effect"] for a in v["also"]] == ["com_offset", "battery_sag"]
    sag = v["also"][0]
    assert "ambiguous_with" not in sag and v["confidence"] > 0.9
    assert sag["confidence"] == v["confidence"]


def test_the_drags_are_refused_below_1_mps_at_the_95th_percentile_and_the_wind_then_has_no_drag_columns():
    # px4mix pairs seed 7: a flight at 0.99 m/s (90th percentile) measured a frame drag to 3 %, but the 90th-
    # percentile gate refused the drags and the wind's drag columns took it, named wind at 0.98
    from dataclasses import replace

    from px4mix.gap import effects as fx

    flog = synthetic_flight("frame_drag", {"c": 0.03}, seed=1, duration_s=40.0, rate_hz=100.0)
    data = prepare(flog, nominal_from_vehicle(preset("sih_quadx"), "synthetic"))
    model = nominal_from_vehicle(preset("sih_quadx"), "synthetic")
    n = data.n
    fast = np.zeros(n, dtype=bool)
    fast[::12] = True  # 8.3 % of the samples at 3 m/s, the rest at 0.5 m/s: 90th percentile 0.5, 95th 3
    speed = np.where(fast, 3.0, 0.5)
    v = data.vel_ned_mps / np.maximum(np.linalg.norm(data.vel_ned_mps, axis=1, keepdims=True), 1e-9)
    some_fast = replace(data, vel_ned_mps=v * speed[:, None])
    assert fx.frame_drag(some_fast, model)[0] and fx.wind(some_fast, model)[0][0].X.shape[2] == 4
    slow = replace(data, vel_ned_mps=v * 0.5)
    assert fx.frame_drag(slow, model) == ([], "speed below 1 m/s: drag not observable")
    w = fx.wind(slow, model)[0][0]
    assert w.X.shape[2] == 2 and w.n_params == 2 and set(w.physical(np.array([0.1, 0.0]))) >= {"force_north_mps2"}


def test_a_secondary_another_effect_fits_as_well_is_at_most_a_coin():
    from px4mix.gap.confidence import apply_secondary_confidence

    v = {"confidence": 0.98, "also": [{"effect": "rotor_drag", "keep_freq": 0.0},
                                      {"effect": "thrust_scale", "keep_freq": 1.0, "ambiguous_with": ["battery_sag"]}]}
    apply_secondary_confidence(v)
    assert [a["confidence"] for a in v["also"]] == [0.98, 0.5]


def test_a_nested_newcomer_must_gain_the_noise_powers_the_share_of_excess_arm_cannot_stand_in():
    # the stopping rule's "takes most of the excess over the noise" arm lets a small true secondary through near
    # the noise floor; against the effect it nests (wind against a drag) the drag already took that excess, so
    # only the noise-power arm counts. With that arm out of reach, the same gain passes un-nested, fails nested.
    from px4mix.gap.effects import EffectName
    from px4mix.gap.select import score_effects
    from px4mix.gap.setfit import Member, cv_sse, joint_stats
    from px4mix.gap.stopping import Judge, SelectionRule

    keep = {}
    flog = synthetic_flight([("com_offset", {"x": 0.02}), ("frame_drag", {"c": 0.03})], seed=1, duration_s=64.0,
                            rate_hz=100.0)
    diagnose_gap(flog, n_boot=10, keep=keep)
    prep, nf = keep["prep"], keep["data"].white_noise_floor()
    n_eff = score_effects(prep, n_boot=10, seed=0)[1]["n_eff"]
    base = [Member(EffectName.COM_OFFSET, 0)]
    trial = base + [Member(EffectName.FRAME_DRAG, 0)]
    jb, jt = joint_stats(prep, base), joint_stats(prep, trial)
    cb, ct = cv_sse(prep, jb)[0], cv_sse(prep, jt)[0]
    rng = np.random.default_rng(0)
    boots = [np.bincount(rng.integers(0, prep.n_blocks, prep.n_blocks), minlength=prep.n_blocks).astype(float)
             for _ in range(30)]
    history = []
    judge = Judge(prep, boots, n_eff, nf, SelectionRule(min_gain_over_noise=1e12), history)
    ok, h = judge(trial, jt, ct, base, jb, cb)
    assert ok and h["share_of_excess_over_noise"] >= 0.5  # passed by the share arm alone
    assert not judge(trial, jt, ct, base, jb, cb, nested=True)[0]
    ok_rule, h_rule = Judge(prep, boots, n_eff, nf, SelectionRule(), [])(trial, jt, ct, base, jb, cb, nested=True)
    assert ok_rule and h_rule["gain_over_noise_power"] > SelectionRule().min_gain_over_noise
