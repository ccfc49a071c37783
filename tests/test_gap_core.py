"""px4mix.gap machinery on synthetic one-effect logs (known model, known magnitude): regressors recover the
injected parameter, selection names the effect, nothing is named on clean data."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.optimize import lsq_linear

from px4mix.frames import GRAVITY_MPS2
from px4mix.gap import diagnose_gap
from px4mix.filters import first_order_lag
from px4mix.gap.nominal import identify_missing, missing_parameters, nominal_from_vehicle
from px4mix.gap.residuals import prepare
from px4mix.gap.select import effective_sample_size, solve_signed
from px4mix.gap.synthetic import synthetic_flight
from px4mix.vehicle import preset, vehicle_from_params


def test_nominal_hover_specific_force_is_minus_g_and_no_moment():
    v = preset("sih_quadx")
    m = nominal_from_vehicle(v, "preset")
    T = np.full((1, 4), v.hover_thrust_per_rotor_n())
    out = m.predict(T, np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3)))
    assert out[0, 2] == pytest.approx(-GRAVITY_MPS2, rel=1e-12)
    assert np.allclose(out[0, [0, 1, 3, 4, 5]], 0.0, atol=1e-12)
    # motor 0 (front right, CCW): +1 N rolls left (-x), pitches up (+y), yaws +z by km
    J = m.thrust_jacobian
    assert J[3, 0] == pytest.approx(-0.2 / 0.025)
    assert J[4, 0] == pytest.approx(0.2 / 0.025)
    assert J[5, 0] == pytest.approx(0.02 / 0.030)


def test_first_order_lag_matches_the_exact_step_response():
    dt, tau = 0.004, 0.05
    x = np.r_[0.0, np.ones(200)][:, None]
    y = first_order_lag(x, dt, tau)[:, 0]
    k = np.arange(1, 201)
    assert np.allclose(y[1:], 1.0 - np.exp(-k * dt / tau), atol=1e-12)


def test_signed_least_squares_matches_bounded_solver():
    rng = np.random.default_rng(3)
    for _ in range(30):
        A = rng.standard_normal((60, 3))
        b = rng.standard_normal(60)
        sign = tuple(int(s) for s in rng.choice([-1, 0, 1], 3))
        lo = [0 if s > 0 else -np.inf for s in sign]
        hi = [0 if s < 0 else np.inf for s in sign]
        ref = lsq_linear(A, b, bounds=(lo, hi)).x
        th = solve_signed(A.T @ A, A.T @ b, sign)
        assert np.allclose(th, ref, atol=1e-6)


def test_effective_sample_size_of_ar1_noise():
    rng = np.random.default_rng(0)
    rho, n = 0.9, 200_000
    e = np.zeros(n)
    w = rng.standard_normal(n)
    for i in range(1, n):
        e[i] = rho * e[i - 1] + w[i]
    n_eff, tau = effective_sample_size(e[:, None], 400)
    assert tau == pytest.approx((1 + rho) / (1 - rho), rel=0.15)  # 19 for rho = 0.9
    assert n_eff == pytest.approx(n / tau)


CASES = [
    ("thrust_scale", {"eps": -0.08}, None, ("thrust_scale", 0.92, 0.01)),
    ("motor_weak", {"motor": 3, "eta": 0.8}, 3, ("efficiency", 0.80, 0.01)),  # PX4 Motor 3 = CA_ROTOR2
    ("com_offset", {"x": 0.02}, None, ("com_x_m", 0.02, 0.002)),
    ("ground_effect", {"model": "sanchez_cuevas"}, None, None),
    ("ground_effect", {"model": "cheeseman_bennett"}, None, None),
    ("rotor_drag", {"c": 1.5e-4}, None, ("c_h_n_per_mps_per_rotor_at_max_speed", 0.15, 0.01)),
    ("wind", {"speed": 4.0, "heading_deg": 60.0}, None, None),
    ("battery_sag", {}, None, ("voltage_exponent", 1.0, 0.1)),
    ("motor_lag", {"tau_s": 0.1}, None, ("tau_s", 0.1, 0.01)),
    ("actuator_delay", {"delay_s": 0.03}, None, ("delay_s", 0.03, 0.003)),
]


@pytest.mark.parametrize("effect,params,motor,check", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_synthetic_effect_is_named_and_its_parameter_recovered(effect, params, motor, check):
    r = diagnose_gap(synthetic_flight(effect, params, seed=1, duration_s=64.0, rate_hz=100.0), n_boot=30)
    v = r["verdict"]
    assert v["effect"] == effect, v
    assert v["motor"] == motor
    # the confidence map is calibrated on RotorPy flights (px4mix.gap.confidence): a right verdict whose bootstrap
    # frequency is ~0.8 (wind nests the drags and takes a fifth of the resamples) maps to ~0.87 there
    assert v["confidence"] >= 0.8
    best = r["effects"][0]
    # Cheeseman-Bennett is steep (+4.5 % at 1.2 R, +1 % at 2.5 R): the fold holding the lowest hover extrapolates
    floor = {"cheeseman_bennett": 0.3, "sanchez_cuevas": 0.6}.get(params.get("model"), 0.8)
    assert best["name"] == effect and best["heldout_reduction"] > floor
    assert r["shrink"]["fraction"] > floor / 2
    if check:
        key, value, tol = check
        assert best["params"][key] == pytest.approx(value, abs=tol)
    if effect == "wind":  # world-frame force points where the air goes (heading 60 deg)
        assert best["params"]["force_heading_deg"] == pytest.approx(60.0, abs=10.0)
    if effect == "ground_effect":
        g = best["params"]
        assert g["thrust_increase_at_1R"] > g["thrust_increase_at_2R"] > g["thrust_increase_at_5R"] >= 0


def test_clean_synthetic_log_gives_none():
    for seed in (2, 3):
        r = diagnose_gap(synthetic_flight(None, seed=seed, duration_s=64.0, rate_hz=100.0), n_boot=30)
        assert r["verdict"]["effect"] == "none", r["verdict"]
        assert r["verdict"]["supported"] is True
        assert all(e.get("heldout_reduction", 0) < 0.05 for e in r["effects"])


def test_ground_effect_gap_concentrates_low():
    r = diagnose_gap(synthetic_flight("ground_effect", {}, seed=4, duration_s=64.0, rate_hz=100.0), n_boot=30)
    low = next(w for w in r["where"] if w["regime"].startswith("height 0..2"))
    high = next(w for w in r["where"] if w["regime"].startswith("height 10..inf"))
    assert low["concentrated"] and low["ci"][0] > 3 * low["baseline_rms"]
    assert not high["concentrated"]
    assert low["regime"] in r["where_detail"]["concentrated"]


def test_missing_thrust_to_weight_is_identified_and_thrust_scale_withheld():
    true = preset("sih_quadx")
    flog = synthetic_flight(None, seed=5, duration_s=48.0, rate_hz=100.0)
    params = {k: v for k, v in true.params.items() if k not in ("SIH_MASS", "SIH_T_MAX")}
    vehicle = vehicle_from_params(params, name="no_mass")
    assert missing_parameters(vehicle) == ["thrust_to_weight"]
    r = diagnose_gap(flog, vehicle, n_boot=30)
    ident = {i["name"]: i for i in r["nominal"]["identified"]}
    ratio = ident["SIH_T_MAX/SIH_MASS"]
    assert ratio["value"] == pytest.approx(true.max_thrust_n / true.mass_kg, rel=0.01)
    ts = next(e for e in r["effects"] if e["name"] == "thrust_scale")
    assert ts.get("testable") is False and "identified" in ts["reason"]
    assert r["verdict"]["effect"] == "none"


def test_identify_missing_recovers_thrust_curve():
    true = preset("quad500")  # THR_MDL_FAC 0.3
    flog = synthetic_flight(None, vehicle=true, seed=6, duration_s=48.0, rate_hz=100.0)
    params = {k: v for k, v in true.params.items() if k != "THR_MDL_FAC"}
    vehicle = vehicle_from_params(params, name="no_curve", extra={"rotor_radius_m": 0.127})
    assert missing_parameters(vehicle) == ["thrust_curve"]
    m0 = nominal_from_vehicle(vehicle, "x")
    d = prepare(flog, m0)
    m = identify_missing(m0, d.u, d.dt_s, d.lowpass(d.meas), d.vel_ned_mps, d.R_frd2ned, d.w_frd_radps, d.ok,
                         ["thrust_curve"])
    assert m.thr_mdl_fac == pytest.approx(0.3, abs=0.05)


def _score(name, red, ci, bic, freq, params=None):
    from px4mix.gap.effects import EffectName
    from px4mix.gap.select import EffectScore

    return EffectScore(EffectName(name), red, ci, 1.0, bic, 1, 0, np.zeros(0), [], selection_freq=freq,
                       params=params or {})


def test_decide_names_ambiguity_with_the_separating_manoeuvre_and_none_below_noise():
    from px4mix.gap.select import decide

    info = {"bic_none": 0.0, "selection_freq_none": 0.0}
    split = [_score("motor_lag", 0.50, (0.45, 0.55), -900.0, 0.55), _score("actuator_delay", 0.49, (0.44, 0.54), -899.0, 0.45)]
    v = decide(split, info)
    assert v["effect"] == "ambiguous" and v["ambiguous_with"] == ["motor_lag", "actuator_delay"]
    assert "1/(2 pi tau)" in v["separating_manoeuvre"]
    clear = [_score("motor_weak", 0.9, (0.88, 0.92), -5000.0, 1.0, {"motor": 3}), _score("com_offset", 0.5, (0.4, 0.6), -900.0, 0.0)]
    v = decide(clear, info)
    assert v["effect"] == "motor_weak" and v["motor"] == 3 and v["confidence"] == 1.0
    # nested: wind generalises no better than rotor_drag, so the simpler (lower BIC) rotor_drag wins
    nested = [_score("wind", 0.801, (0.78, 0.82), -1990.0, 0.0), _score("rotor_drag", 0.800, (0.78, 0.82), -2000.0, 1.0)]
    assert decide(nested, info)["effect"] == "rotor_drag"
    weak = [_score("thrust_scale", 0.03, (0.01, 0.05), -10.0, 0.6)]
    v = decide(weak, info)
    assert v["effect"] == "none" and "below the 5 %" in v["reason"]


def test_vehicle_file_overrides_the_log_and_bad_vehicle_is_a_config_error(tmp_path):
    from px4mix.errors import ConfigError
    from px4mix.vehicle import write_qgc_params

    v = preset("sih_quadx")
    path = tmp_path / "quad.params"
    write_qgc_params(path, dict(v.params))
    flog = synthetic_flight("thrust_scale", {"eps": 0.06}, seed=8, duration_s=40.0, rate_hz=100.0)
    flog.meta.params.clear()  # the log itself carries no parameters
    r = diagnose_gap(flog, str(path), n_boot=20)
    assert r["nominal"]["source"].startswith("vehicle file")
    # the file's SIH_KDV is PX4's default, so it describes no drag: a linear drag is identified as a nuisance
    # term; the synthetic flight has none
    drag, ang = r["nominal"]["identified"]
    assert drag["name"].startswith("nuisance: linear body drag") and drag["value"] < 0.005
    assert ang["name"].startswith("nuisance: angular drag") and ang["value"] < 1e-3
    assert r["verdict"]["effect"] == "thrust_scale"
    assert r["effects"][0]["params"]["thrust_scale"] == pytest.approx(1.06, abs=0.005)
    with pytest.raises(ConfigError, match="neither a vehicle preset"):
        diagnose_gap(flog, str(tmp_path / "nope"), n_boot=20)
