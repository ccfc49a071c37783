"""Known-physics checks of the simulator: hover command, free fall, torque step, weak motor, determinism."""

import math

import numpy as np
import pytest

from px4mix.frames import GRAVITY_MPS2
from px4mix.sim import all_effects, load_scenario, make_effect, simulate, simulate_batch
from px4mix.sim.motors import hover_command, linearize_thrust
from px4mix.sim.plant import Plant
from px4mix.sim.rigid_body import RigidBody
from px4mix.sim.scenario import PhysicsConfig
from px4mix.vehicle import preset


def _steady(res, t0, t1, key="esc_cmd"):
    t = res.trace["t_s"]
    sel = (t >= t0) & (t <= t1)
    return res.trace[key][sel].mean(axis=0)


@pytest.mark.parametrize("vehicle", ["sih_quadx", "quad500"])
def test_hover_command_equals_analytic(vehicle):
    sc = load_scenario("hover").with_duration(14)
    sc = sc.with_vehicle(preset(vehicle))
    res = simulate(sc, record_log=False)
    v = sc.vehicle
    x_hover = hover_command(v.mass_kg, v.rotor_count, v.max_thrust_n, v.thr_mdl_fac, GRAVITY_MPS2)
    # solves f x^2 + (1 - f) x = m g / (n T_max)
    f = v.thr_mdl_fac
    assert f * x_hover**2 + (1 - f) * x_hover == pytest.approx(v.mass_kg * GRAVITY_MPS2 / (4 * v.max_thrust_n), rel=1e-12)
    np.testing.assert_allclose(_steady(res, 10, 14), x_hover, atol=5e-4)
    if vehicle == "quad500":  # THR_MDL_FAC = 0.3: the ESC command is well above the thrust-linear demand
        assert x_hover - v.mass_kg * GRAVITY_MPS2 / (4 * v.max_thrust_n) > 0.05


def _air_plant(effects=(), vehicle="sih_quadx", height_m=100.0):
    v = preset(vehicle)
    p = Plant(v, [list(effects)], PhysicsConfig(), np.random.default_rng(0), np.zeros(1), np.zeros((1, 2)))
    p.pos[:, 2] = -height_m
    return p


def test_free_fall_matches_half_g_t_squared():
    p = _air_plant()
    for _ in range(500):  # 1 s at 500 Hz, motors off
        p.step(np.zeros((1, 4)))
    assert p.vel[0, 2] == pytest.approx(GRAVITY_MPS2 * 1.0, rel=1e-12)
    assert p.pos[0, 2] == pytest.approx(-100.0 + 0.5 * GRAVITY_MPS2 * 1.0**2, rel=1e-12)
    np.testing.assert_allclose(p.q[0], [1, 0, 0, 0], atol=1e-15)


def test_torque_step_gives_inverse_inertia_times_moment():
    I = np.array([[0.03, -0.002, 0.001], [-0.002, 0.04, 0.0], [0.001, 0.0, 0.05]])
    rb = RigidBody(I)
    M = np.array([[0.02, -0.01, 0.005]])
    z = np.zeros((1, 3))
    q = np.array([[1.0, 0, 0, 0]])
    w = z.copy()
    dt = 0.002
    for _ in range(5):
        _, _, q, w = rb.step(z, z, q, w, z, z, M, np.ones((1, 1)), dt)
    # omega = I^-1 M t up to the gyroscopic term, which is O(t^2) from rest
    expected = np.linalg.solve(I, M[0]) * 0.01
    np.testing.assert_allclose(w[0], expected, rtol=1e-3)
    # a single principal axis is exact
    Id = np.diag([0.02, 0.03, 0.04])
    w = z.copy()
    q = np.array([[1.0, 0, 0, 0]])
    for _ in range(10):
        _, _, q, w = RigidBody(Id).step(z, z, q, w, z, z, np.array([[0.0, 0.06, 0.0]]), np.ones((1, 1)), dt)
    assert w[0, 1] == pytest.approx(0.06 / 0.03 * 0.02, rel=1e-12)
    assert 2 * math.atan2(q[0, 2], q[0, 0]) == pytest.approx(0.5 * 2.0 * 0.02**2, rel=1e-9)  # theta = a t^2 / 2


def test_small_and_large_batch_paths_agree():
    rng = np.random.default_rng(3)
    I = np.array([[0.025, 0.001, 0.0], [0.001, 0.03, 0.0], [0.0, 0.0, 0.04]])
    rb = RigidBody(I)
    B = 12
    q = rng.normal(size=(B, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    args = (rng.normal(size=(B, 3)), rng.normal(size=(B, 3)), q, rng.normal(size=(B, 3)), rng.normal(size=(B, 3)),
            rng.normal(size=(B, 3)), rng.normal(size=(B, 3)), 1 / rng.uniform(0.5, 2, (B, 1)), 0.002)
    big = rb.step(*args)
    small = [rb.step(*[a[b:b + 1] if isinstance(a, np.ndarray) else a for a in args]) for b in range(B)]
    for i in range(4):
        np.testing.assert_allclose(big[i], np.concatenate([s[i] for s in small]), rtol=1e-12, atol=1e-14)


def test_weak_motor_raises_its_hover_command_by_the_expected_amount():
    sc = load_scenario("hover").with_duration(16)
    eta = 0.8
    res = simulate(sc, effects=[make_effect("motor_weak", {"motor": 3, "eta": eta})], record_log=False)
    v = sc.vehicle
    u = v.mass_kg * GRAVITY_MPS2 / (4 * v.max_thrust_n)
    x = _steady(res, 12, 16)
    # quad: 4 equations, 4 rotors -> every rotor still gives m g / 4; Motor 3 (rotor index 2) needs 1/eta more
    assert x[2] == pytest.approx(float(linearize_thrust(u / eta, v.thr_mdl_fac)), abs=2e-3)
    for i in (0, 1, 3):
        assert x[i] == pytest.approx(float(linearize_thrust(u, v.thr_mdl_fac)), abs=2e-3)


def test_thrust_scale_and_payload_drop_hover_commands():
    sc = load_scenario("hover").with_duration(24)
    v = sc.vehicle
    eps, payload = -0.1, 0.3
    res = simulate(sc, effects=[make_effect("thrust_scale", {"eps": eps}),
                                make_effect("payload_drop", {"mass_kg": payload, "drop_s": 14.0})], record_log=False)
    before = _steady(res, 11, 14).mean()
    after = _steady(res, 20, 24).mean()
    T = v.max_thrust_n * (1 + eps) * 4
    assert before == pytest.approx((v.mass_kg + payload) * GRAVITY_MPS2 / T, abs=2e-3)
    assert after == pytest.approx(v.mass_kg * GRAVITY_MPS2 / T, abs=2e-3)


def test_determinism_per_seed_and_batch_equals_single():
    sc = load_scenario("hover").with_duration(8)
    effs = [make_effect("wind", {"speed": 4.0, "gust_sigma": 1.0})]
    a = simulate(sc, effects=effs, seed=11, record_log=False)
    b = simulate(sc, effects=effs, seed=11, record_log=False)
    c = simulate(sc, effects=effs, seed=12, record_log=False)
    for k in ("pos_ned_m", "esc_cmd", "wind_ned_mps"):
        np.testing.assert_array_equal(a.trace[k], b.trace[k])
    assert np.abs(a.trace["wind_ned_mps"] - c.trace["wind_ned_mps"]).max() > 0.1
    batch = simulate_batch(sc, [effs, [], effs], [11, 5, 12])
    np.testing.assert_allclose(batch.trace["pos_ned_m"][:, 0], a.trace["pos_ned_m"], atol=1e-12)
    np.testing.assert_allclose(batch.trace["pos_ned_m"][:, 2], c.trace["pos_ned_m"], atol=1e-12)
    assert np.abs(batch.trace["wind_ned_mps"][:, 1]).max() == 0.0


def test_ground_contact_takeoff_and_landing_without_tunnelling():
    sc = load_scenario("hover")
    res = simulate(sc, effects=all_effects(), record_log=False)
    tr = res.trace
    down = tr["pos_ned_m"][:, 2]
    assert down.max() <= -sc.physics.gear_height_m + 1e-9  # never below the resting height
    assert down.min() < -1.5  # took off
    assert tr["armed"][-1] == 0 and tr["contact"][-1] == 1  # landed and disarmed at the end
    assert tr["esc_cmd"][-1].max() == 0.0


def _vehicle_from_geometry(kind):
    from px4mix.vehicle import standard_geometry, vehicle_from_params

    rotors = standard_geometry(kind, 0.25, ct=6.0, km=0.02)
    p = {"CA_ROTOR_COUNT": len(rotors), "SIH_MASS": 1.6, "SIH_T_MAX": 6.0, "SIH_Q_MAX": 0.12, "THR_MDL_FAC": 0.2,
         "SIH_IXX": 0.03, "SIH_IYY": 0.03, "SIH_IZZ": 0.05}
    for i, r in enumerate(rotors):
        p.update({f"CA_ROTOR{i}_PX": r.position_frd_m[0], f"CA_ROTOR{i}_PY": r.position_frd_m[1],
                  f"CA_ROTOR{i}_PZ": r.position_frd_m[2], f"CA_ROTOR{i}_CT": r.ct, f"CA_ROTOR{i}_KM": r.km})
    return vehicle_from_params(p, name=kind, extra={"rotor_radius_m": 0.1})


@pytest.mark.parametrize("kind", ["quad_plus", "hexa_x", "octo_x8"])
def test_other_geometries_hover_at_the_analytic_command(kind):
    v = _vehicle_from_geometry(kind)
    sc = load_scenario("hover").with_duration(12).with_vehicle(v)
    res = simulate(sc, effects=[], record_log=False)
    x = _steady(res, 9, 12)
    assert x.shape == (v.rotor_count,)
    np.testing.assert_allclose(x, hover_command(v.mass_kg, v.rotor_count, v.max_thrust_n, 0.2, GRAVITY_MPS2), atol=1e-3)


def test_foreign_mixer_through_the_protocol_flies_like_px4():
    from px4mix.sim import Px4Mixer

    class Wrapped:  # not a Px4Mixer: the simulator must use the Mixer protocol with a MixerState per step
        def __init__(self, v):
            self.inner, self.n_motors, self.name, self.states = Px4Mixer(v), v.rotor_count, "wrapped", []

        def reset(self):
            self.states.clear()

        def mix(self, wrench_sp, state):
            self.states.append(state)
            return self.inner.mix(wrench_sp, state)

    sc = load_scenario("hover").with_duration(6)
    m = Wrapped(sc.vehicle)
    a = simulate(sc, mixer=m, record_log=False)
    b = simulate(sc, record_log=False)
    np.testing.assert_allclose(a.trace["pos_ned_m"], b.trace["pos_ned_m"], atol=1e-12)
    s = m.states[1400]  # t = 5.6 s into the flight: hovering near 2 m
    assert s.t_s == pytest.approx(5.6) and s.height_agl_m == pytest.approx(-a.trace["pos_ned_m"][1399, 2], abs=0.01)
    assert s.battery_voltage_v == pytest.approx(sc.vehicle.battery.v_full_v)
    assert a.truth["mixer"] == "wrapped"
