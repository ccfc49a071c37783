"""Each effect against its formula at known points (REFERENCE.md section 6), in isolation and inside the plant."""

import math

import numpy as np
import pytest

from px4mix.errors import ConfigError
from px4mix.frames import GRAVITY_MPS2
from px4mix.sim import EffectName, load_scenario, make_effect, parse_effects, simulate
from px4mix.sim import battery as bat
from px4mix.sim.effects import (com_offset_moment, frame_drag_force, ground_effect_cheeseman_bennett,
                                ground_effect_sanchez_cuevas, rotor_drag_force, rotor_geometry_for_ground_effect,
                                translational_lift)
from px4mix.sim.environment import gust_coefficients
from px4mix.sim.plant import Plant
from px4mix.sim.scenario import PhysicsConfig
from px4mix.vehicle import preset


def test_effect_names_are_exactly_the_diagnoser_vocabulary():
    assert {e.value for e in EffectName} == {
        "ground_effect", "rotor_drag", "frame_drag", "translational_lift", "wind", "battery_sag", "motor_lag",
        "motor_weak", "com_offset", "thrust_scale", "actuator_delay", "payload_drop", "blade_flapping"}


def test_cheeseman_bennett_known_points():
    R = 0.1
    assert ground_effect_cheeseman_bennett(R, R) == pytest.approx(16 / 15)  # +6.7 % at z = R
    assert ground_effect_cheeseman_bennett(2 * R, R) == pytest.approx(1 / (1 - 1 / 64))  # +1.6 % at 2R
    assert ground_effect_cheeseman_bennett(0.01, R) == ground_effect_cheeseman_bennett(0.05, R) == pytest.approx(4 / 3)


def test_sanchez_cuevas_known_points_on_the_sih_quad():
    v = preset("sih_quadx")
    d, b = rotor_geometry_for_ground_effect(v.rotor_positions_frd_m)
    assert d == pytest.approx(0.4) and b == pytest.approx(0.2 * math.sqrt(2))
    R = 0.1
    r = ground_effect_sanchez_cuevas(np.array([R, 2 * R, 5 * R]), R, d, b, 2.0)
    np.testing.assert_allclose(r, [1.2077, 1.1083, 1.0269], atol=5e-4)  # ~+20 %, +11 %, +3 % (REFERENCE.md)
    z = 0.07
    den = 1 - (R / (4 * z)) ** 2 - R**2 * z / (d**2 + 4 * z**2) ** 1.5 - 0.5 * R**2 * z / (2 * d**2 + 4 * z**2) ** 1.5 \
        - 2 * R**2 * z * 2.0 / (b**2 + 4 * z**2) ** 1.5
    assert ground_effect_sanchez_cuevas(z, R, d, b) == pytest.approx(1 / den)


def _plant(effects, height_m=10.0, vehicle="sih_quadx"):
    v = preset(vehicle)
    p = Plant(v, [list(effects)], PhysicsConfig(), np.random.default_rng(0), np.zeros(1), np.zeros((1, 2)))
    p.pos[:, 2] = -height_m
    p.contact[:] = False
    return p


def test_ground_effect_geometry_of_a_coaxial_octo():
    from px4mix.vehicle import standard_geometry

    pos = np.array([r.position_frd_m for r in standard_geometry("octo_x8", 0.25)])
    d, b = rotor_geometry_for_ground_effect(pos)  # coaxial pairs are skipped: nearest other rotor position
    assert d == pytest.approx(0.25 * math.sqrt(2)) and b == pytest.approx(0.25)


@pytest.mark.parametrize("model,expected", [("cheeseman_bennett", 16 / 15), ("sanchez_cuevas", 1.2077)])
def test_ground_effect_ratio_at_z_equal_R_inside_the_plant(model, expected):
    p = _plant([make_effect("ground_effect", {"model": model})], height_m=0.1)  # rotors (PZ = 0) at z = R
    p.step(np.full((1, 4), 0.5))
    np.testing.assert_allclose(p.thrust / p.thrust_avail, expected, atol=5e-4)
    p2 = _plant([make_effect("ground_effect", {"model": model})], height_m=0.1)
    p2.q[:] = [math.cos(0.1), math.sin(0.1), 0, 0]  # rolled 11.5 deg: right rotors lower, more ground effect
    p2.step(np.full((1, 4), 0.5))
    ratio = (p2.thrust / p2.thrust_avail)[0]
    assert ratio[0] > ratio[2] and ratio[3] > ratio[1]  # rotors 0, 3 on the right (+y), 1, 2 on the left


def test_rotor_and_frame_drag_and_translational_lift_formulas():
    w = np.array([[500.0, 520.0, 480.0, 510.0]])
    v_perp = np.array([[2.0, -1.0, 0.0]])
    np.testing.assert_allclose(rotor_drag_force(w, v_perp, 1.5e-4), -1.5e-4 * 2010.0 * v_perp)
    v = np.array([[3.0, 4.0, 0.0]])
    np.testing.assert_allclose(frame_drag_force(v, 0.01), -0.01 * 5.0 * v)
    assert translational_lift(v, 3e-3)[0] == pytest.approx(3e-3 * 25.0)
    np.testing.assert_allclose(com_offset_moment([0.02, 0, 0], [0, 0, -10.0]), [0, -0.2, 0])


def test_frame_drag_and_wind_inside_the_plant():
    p = _plant([make_effect("frame_drag", {"c": 0.01})])
    p.vel[:] = [4.0, 0.0, 0.0]
    v0 = p.vel.copy()
    p.step(np.zeros((1, 4)))
    a_x = (p.vel[0, 0] - v0[0, 0]) / p.dt
    assert a_x == pytest.approx(-0.01 * 16.0 / 1.0, rel=1e-9)  # -C |v| v / m
    pw = _plant([make_effect("wind", {"speed": 5.0, "heading_deg": 90.0, "gust_sigma": 0.0, "drag_c": 0.01})])
    pw.step(np.zeros((1, 4)), np.zeros((1, 3)))
    a_e = pw.vel[0, 1] / pw.dt
    assert a_e == pytest.approx(0.01 * 25.0, rel=1e-9)  # air moving east at 5 m/s pushes the vehicle east


def test_dryden_gust_statistics():
    a, b = gust_coefficients(5.0, 20.0, 1.2, 0.002)
    assert float(a) == pytest.approx(math.exp(-5.0 * 0.002 / 20.0))
    rng = np.random.default_rng(0)
    g = np.zeros(20000)
    x = 0.0
    for i in range(g.size):  # sample every 100 steps: 0.2 s apart
        for _ in range(100):
            x = a * x + b * rng.standard_normal()
        g[i] = x
    assert g.std() == pytest.approx(1.2, rel=0.05)
    lag1 = np.corrcoef(g[:-1], g[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-5.0 * 0.2 / 20.0), abs=0.02)


def test_motor_lag_and_actuator_delay_inside_the_plant():
    tau = 0.08
    p = _plant([make_effect("motor_lag", {"tau_s": tau})])
    n = int(round(tau / p.dt))
    for _ in range(n):
        p.step(np.ones((1, 4)))
    np.testing.assert_allclose(p.thrust_avail / p.t_max, 1 - math.exp(-n * p.dt / tau), rtol=1e-12)
    pn = _plant([])  # nominal SIH_T_TAU = 0.05 s
    for _ in range(n):
        pn.step(np.ones((1, 4)))
    np.testing.assert_allclose(pn.thrust_avail / pn.t_max, 1 - math.exp(-n * pn.dt / 0.05), rtol=1e-12)
    d = 0.02
    pd = _plant([make_effect("actuator_delay", {"delay_s": d})])
    k = int(round(d / pd.dt))
    for _ in range(k):
        pd.step(np.ones((1, 4)))
    assert pd.thrust_avail.max() == 0.0  # the command has not arrived yet
    pd.step(np.ones((1, 4)))
    assert pd.thrust_avail.min() > 0.0


def test_battery_sag_matches_v_equals_voc_minus_r_i():
    sc = load_scenario("hover").with_duration(14)
    res = simulate(sc, effects=[make_effect("battery_sag", {"soc0": 0.8, "capacity_mah": 200.0})], record_log=False)
    tr = res.trace
    v = sc.vehicle
    voc = v.battery.n_cells * bat.ocv_cell_v(tr["soc"])
    R = v.battery.r_internal_ohm
    np.testing.assert_allclose(tr["voltage_v"], voc - R * tr["current_a"], atol=1e-9)
    t = tr["t_s"]
    air = (t > 8) & (t < 14)
    assert tr["current_a"][air].mean() > 5.0  # the hover draws current, so the sag is visible
    assert tr["soc"][-1] < 0.8 - 0.05  # a 200 mAh pack visibly discharges in 14 s
    # thrust at a fixed command ~ V / V_ref: hover command rises as the voltage falls
    x = tr["esc_cmd"][air].mean(axis=1)
    u_needed = v.mass_kg * GRAVITY_MPS2 / (4 * v.max_thrust_n) / (tr["voltage_v"][air] / v.battery.v_full_v)
    np.testing.assert_allclose(x, u_needed, atol=3e-3)


def test_com_offset_is_balanced_by_rotor_moments_in_hover():
    sc = load_scenario("hover").with_duration(14)
    off = (0.03, -0.02, 0.0)
    res = simulate(sc, effects=[make_effect("com_offset", dict(zip("xyz", off)))], record_log=False)
    tr = res.trace
    sel = (tr["t_s"] > 10) & (tr["t_s"] < 14)
    T = tr["thrust_n"][sel].mean(axis=0)
    M = sc.vehicle.wrench_matrix() @ T
    F = np.array([0.0, 0.0, -T.sum()])
    np.testing.assert_allclose(M[1:3], -com_offset_moment(off, F)[:2], atol=2e-3)


def test_effect_parsing_and_errors():
    effs = parse_effects("ground_effect,motor_weak:motor=2:eta=0.8,wind:speed=5:start=10:end=20")
    assert [e.name.value for e in effs] == ["ground_effect", "motor_weak", "wind"]
    assert effs[1].params.motor == 2 and effs[1].params.eta == 0.8
    assert effs[2].schedule.start_s == 10 and effs[2].schedule.end_s == 20
    assert effs[2].to_dict()["params"]["speed"] == 5.0
    with pytest.raises(ConfigError, match="unknown effect 'icing'"):
        parse_effects("icing")
    with pytest.raises(ConfigError, match="motor_weak: unknown parameter 'efficiency'"):
        parse_effects("motor_weak:efficiency=0.5")
    with pytest.raises(ConfigError, match="motor='1.5' is not a valid int"):
        parse_effects("motor_weak:motor=1.5")
    with pytest.raises(ConfigError, match="given twice"):
        parse_effects("wind,wind:speed=2")
    with pytest.raises(ConfigError, match="end 5.0 must be after start 10.0"):
        parse_effects("wind:start=10:end=5")
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_effects("wind:speed")
    assert len(parse_effects("motor_weak:motor=1,motor_weak:motor=2")) == 2  # several weak motors are allowed
    with pytest.raises(ConfigError, match="motor >= 1 \\(PX4's 1-based Motor N\\)"):
        parse_effects("motor_weak:motor=0")  # 1-based like QGroundControl's Motor 1..N; CA_ROTOR0 is motor=1


def test_step_wise_use_without_end_period_keeps_derived_state_current():
    """A step-wise caller (the MAVLink vehicle) may call step() with refresh every physics step and never
    end_period(): the plant closes each period itself, and the gust process stays exact in time."""
    p = _plant([make_effect("battery_sag", {"capacity_mah": 100.0}),
                make_effect("wind", {"speed": 5.0, "gust_sigma": 1.0, "gust_length": 10.0})], height_m=50.0)
    rng = np.random.default_rng(1)
    soc0 = p.soc.copy()
    g = []
    for _ in range(3000):
        p.step(np.full((1, 4), 0.6), rng.standard_normal((1, 3)))
        g.append(p.gust[0].copy())
    assert p.soc[0] < soc0[0] and p.current[0] > 1.0  # battery advanced without end_period
    assert np.abs(p.specific_force_frd[0] - [0, 0, -9.80665]).max() > 1.0  # updated from the motion (climbing)
    # the OU coefficient matches the real elapsed time (here one 2 ms step per refresh)
    assert set(p._gust_cache) == {1}
    a, _ = p._gust_cache[1]
    assert float(a[0, 0]) == pytest.approx(math.exp(-5.0 * p.dt / 10.0), rel=1e-12)
    g = np.array(g)
    assert 0.5 < g[500:].std() < 1.5  # stationary spread ~ gust_sigma


def test_motor_weak_takes_px4s_1_based_motor_number():
    p = _plant([make_effect("motor_weak", {"motor": 1, "eta": 0.5})])
    np.testing.assert_allclose(p.eta_total[0], [0.5, 1.0, 1.0, 1.0])  # Motor 1 is rotor index 0 (CA_ROTOR0)
    with pytest.raises(ConfigError, match="motors 1..4"):
        simulate(load_scenario("hover").with_duration(1), effects=[make_effect("motor_weak", {"motor": 5})],
                 record_log=False)


def test_blade_flapping_moment_known_point_and_inside_the_plant():
    from px4mix.sim.effects import blade_flapping_moment

    # RotorPy's M = -k omega hat(v) e3 in FLU; in FRD with the thrust axis a = -z: M = -k sum(omega) v x a
    m = blade_flapping_moment(np.array([500.0, 500.0, 600.0, 400.0]), np.array([2.0, 0.0, 0.0]), 1e-5)
    np.testing.assert_allclose(m, [0.0, -2e-5 * 2000.0, 0.0], atol=1e-15)  # forward airspeed -> moment about y
    p = _plant([make_effect("blade_flapping", {"k_flap": 2e-5})])
    p.vel[:] = [0.0, 3.0, 0.0]  # level, yaw 0: body y = east
    for _ in range(3):
        p.step(np.full((1, 4), 0.5))
    expect = -2e-5 * p.rotor_speed.sum() * np.cross(p.vel[0] @ p.R_flat.reshape(3, 3), [0.0, 0.0, -1.0])
    np.testing.assert_allclose(p._m_extra[0], expect, rtol=1e-3, atol=1e-9)
    assert abs(p._m_extra[0, 0]) > 1e-3 and abs(p._m_extra[0, 1]) < 1e-6  # sideways airspeed rolls
