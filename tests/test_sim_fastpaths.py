"""The simulator's performance paths compute what the general paths compute: the B = 1 float RK4 and ground
contact, the symmetric-product GEMM RK4, the all-vehicles battery branch; and the batch runner's chunking."""

import numpy as np
import pytest

from px4mix.sim import all_effects, load_scenario, simulate_batch
from px4mix.sim.batch import split_chunks
from px4mix.sim.rigid_body import RigidBody, ground_contact

I_KGM2 = np.array([[0.03, -0.002, 0.001], [-0.002, 0.04, 0.0], [0.001, 0.0, 0.05]])


def _random_states(rng, B):
    q = rng.normal(size=(B, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return (rng.normal(size=(B, 3)) * 5, rng.normal(size=(B, 3)) * 3, q, rng.normal(size=(B, 3)) * 4,
            rng.normal(size=(B, 3)) * 10, rng.normal(size=(B, 3)), rng.normal(size=(B, 3)) * 0.2,
            1.0 / rng.uniform(0.5, 3.0, size=(B, 1)))


def test_rk4_paths_agree_to_rounding():
    rb = RigidBody(I_KGM2)
    rng = np.random.default_rng(5)
    B = 40
    pos, vel, q, w, fb, fw, M, im = _random_states(rng, B)
    gemm = rb._step_gemm(pos, vel, q, w, fb, fw, M, im, 0.002)
    small = rb._step_small(pos, vel, q, w, fb, fw, M, im, 0.002)
    for b in range(B):
        one = rb._step_one(*(a[b:b + 1] for a in (pos, vel, q, w, fb, fw, M, im)), 0.002)
        via_step = rb.step(*(a[b:b + 1] for a in (pos, vel, q, w, fb, fw, M, im)), 0.002)
        for x, y, z, s in zip(one, gemm, small, via_step):
            scale = np.abs(y[b]).max()
            np.testing.assert_allclose(x[0], y[b], rtol=0, atol=1e-14 * scale)
            np.testing.assert_allclose(x[0], z[b], rtol=0, atol=1e-14 * scale)
            np.testing.assert_array_equal(s, x)  # step() takes the float path for B = 1
    # and it is RK4, not something close to it: a pure spin about a principal axis of a diagonal inertia is exact
    rb_d = RigidBody(np.diag([0.03, 0.04, 0.05]))
    z = np.zeros((1, 3))
    q1 = np.array([[1.0, 0.0, 0.0, 0.0]])
    _, _, qn, wn = rb_d._step_one(z, z, q1, np.array([[0.0, 0.0, 2.0]]), z, z, z, np.ones((1, 1)), 0.01)
    np.testing.assert_allclose(wn[0], [0, 0, 2.0], atol=1e-15)
    np.testing.assert_allclose(qn[0], [np.cos(0.01), 0, 0, np.sin(0.01)], atol=1e-11)  # RK4 error ~(h w)^5 / 120


def test_ground_contact_single_vehicle_equals_batch_path():
    rng = np.random.default_rng(2)
    pos, vel, q, w = _random_states(rng, 3)[:4]
    pos[:, 2] = [0.3, -5.0, 0.1]  # vehicles 0 and 2 below the ground at -0.2, vehicle 1 in the air
    ground = np.full(3, -0.2)
    batch = [a.copy() for a in (pos, vel, q, w)]
    contact = ground_contact(*batch, ground)
    assert contact.tolist() == [True, False, True]
    for b in range(3):
        one = [a[b:b + 1].copy() for a in (pos, vel, q, w)]
        c1 = ground_contact(*one, ground[b:b + 1])
        assert c1[0] == contact[b]
        for x, y in zip(one, batch):
            np.testing.assert_allclose(x[0], y[b], rtol=0, atol=1e-15)
    assert batch[0][0, 2] == -0.2 and batch[1][0, 2] <= 0.0 and batch[2][0, 1] == 0.0


def test_battery_branch_for_all_vehicles_equals_masked_branch():
    sc = load_scenario("hover").with_duration(5)
    both = simulate_batch(sc, [all_effects(), all_effects()], [3, 4])  # every vehicle has battery_sag
    no_bat = [e for e in all_effects() if e.name.value != "battery_sag"]  # every other effect identical
    mixed = simulate_batch(sc, [all_effects(), no_bat], [3, 4])  # masks needed
    for k in ("voltage_v", "soc", "current_a", "pos_ned_m", "esc_cmd"):
        np.testing.assert_allclose(both.trace[k][:, 0], mixed.trace[k][:, 0], rtol=1e-12, atol=1e-12)
    assert both.trace["voltage_v"][-1, 0] < 0.995 * both.trace["voltage_v"][0, 0]  # the sag is really on
    assert np.all(mixed.trace["voltage_v"][:, 1] == sc.vehicle.battery.v_full_v)
    one = simulate_batch(sc, [all_effects()], [3])  # B = 1: the float paths (RK4, controller, battery)
    for k in ("voltage_v", "soc", "current_a", "pos_ned_m", "q_wxyz", "esc_cmd", "specific_force_frd_mps2"):
        np.testing.assert_allclose(one.trace[k][:, 0], both.trace[k][:, 0], rtol=1e-10, atol=1e-11)


@pytest.mark.parametrize("n,chunk,workers,sizes", [
    (8, 8, 2, [4, 4]), (10, 8, 2, [5, 5]), (512, 128, 2, [128] * 4), (3, 2, 2, [2, 1]), (1, 8, 2, [1]),
    (7, 100, 1, [7]), (9, 4, 3, [3, 3, 3]), (17, 4, 2, [3, 3, 3, 3, 3, 2])])
def test_split_chunks_keeps_every_worker_busy(n, chunk, workers, sizes):
    chunks = split_chunks(list(range(n)), chunk, workers)
    assert [len(c) for c in chunks] == sizes
    assert sum(chunks, []) == list(range(n))


def test_controller_single_vehicle_float_path_equals_array_path():
    from px4mix.sim.controller import CascadeController
    from px4mix.sim.rigid_body import rotation_flat
    from px4mix.vehicle import preset

    v = preset("quad500")
    rng = np.random.default_rng(9)
    one, two = CascadeController(v, 1, 0.004), CascadeController(v, 2, 0.004)  # B = 2: the array path
    for k in range(60):  # crosses several outer-loop updates; saturation and landing freeze the integrator
        q = rng.normal(size=(1, 4))
        q /= np.linalg.norm(q)
        R = rotation_flat(q)
        args = [rng.normal(size=(1, 3)) for _ in range(2)] + [R, rng.normal(size=(1, 3))]
        pos_sp, vel_ff, acc_ff = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        yaw, rate_exc, thr_exc = rng.normal(size=1), rng.normal(size=3) * 0.1, rng.normal() * 0.05
        landed = np.array([k % 7 == 0])
        sat = k % 5 == 0
        one.saturated, two.saturated = np.array([sat]), np.array([sat, sat])
        w1 = one.update(*args, pos_sp, vel_ff, acc_ff, yaw, rate_exc, thr_exc, landed)
        w2 = two.update(*(np.repeat(a, 2, axis=0) for a in args), pos_sp, vel_ff, acc_ff, np.repeat(yaw, 2),
                        rate_exc, thr_exc, np.repeat(landed, 2))
        np.testing.assert_allclose(w1[0], w2[0], rtol=1e-13, atol=1e-13 * np.abs(w2[0]).max())
        np.testing.assert_allclose(one.rate_int[0], two.rate_int[0], rtol=0, atol=1e-13)
    assert np.abs(two.rate_int).max() > 0.01  # the integrator did integrate
