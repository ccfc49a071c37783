"""Sanity of the RotorPy flight generator (tools/rotorpy_gen): frames, PX4 numbering, thrust curve, logs read back."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
pytest.importorskip("rotorpy")

from tools.rotorpy_gen.fly import FlightConfig, fly  # noqa: E402
from tools.rotorpy_gen.record import write_flight  # noqa: E402
from tools.rotorpy_gen.suites import generate_flight  # noqa: E402
from tools.rotorpy_gen.vehicle import (  # noqa: E402
    F_FLU2FRD, NominalVehicle, inverse_thrust_curve, normalised_setpoint_scale, px4_rotor_order, thrust_curve,
)

G = 9.81
# takeoff, hover, a leg 5 m north and 3 m east, a circle, back: enough motion to test frames
MISSION = ({"type": "takeoff", "height_m": 2.0, "speed_mps": 1.0}, {"type": "hover", "duration_s": 3.0},
           {"type": "waypoints", "points": [[5.0, 3.0, 3.0]], "speed_mps": 3.0, "pause_s": 1.0},
           {"type": "circle", "radius_m": 3.0, "speed_mps": 3.0})
HOVER = ({"type": "takeoff", "height_m": 2.0, "speed_mps": 1.0}, {"type": "hover", "duration_s": 4.0})


@pytest.fixture(scope="module")
def clean():
    return fly(FlightConfig("clean", seed=1, mission=MISSION))


@pytest.fixture(scope="module")
def weak():
    return fly(FlightConfig("weak", seed=2, mission=HOVER,
                            effects=({"name": "motor_weak", "params": {"motor": 3, "eta": 0.8}},)))


def test_thrust_curve_round_trip_and_px4_inverse():
    from px4mix.sim.motors import linearize_thrust

    u = np.linspace(0, 1, 101)
    for a in (0.0, 0.3, 0.7, 1.0):
        x = inverse_thrust_curve(u, a)
        np.testing.assert_allclose(thrust_curve(x, a), u, atol=1e-12)
        np.testing.assert_allclose(x, linearize_thrust(u, a), atol=1e-9)  # PX4's output-driver formula
    assert inverse_thrust_curve(0.49, 0.3) == pytest.approx(0.56378, abs=1e-4)  # 0.3 x^2 + 0.7 x = 0.49


def test_px4_params_match_rotorpy_geometry_and_px4mix_allocation():
    from px4mix.sim.mixer_px4 import normalised_mix
    from px4mix.vehicle import vehicle_from_params
    from rotorpy.vehicles.multirotor import Multirotor

    nom = NominalVehicle()
    qp, px4 = nom.rotorpy_params(), nom.px4_params()
    order = px4_rotor_order(qp)
    np.testing.assert_array_equal(order, [0, 1, 2, 3])  # RotorPy's SIH preset is already in PX4's quad-X order
    v = vehicle_from_params(px4, name="rotorpy")
    # RotorPy's [F, Mx, My, Mz] (FLU) per N of rotor thrust, columns in PX4 order, moved to FRD
    f_to_TM = Multirotor(qp).f_to_TM[:, order]
    flu = np.vstack([f_to_TM[0], F_FLU2FRD @ f_to_TM[1:]])
    np.testing.assert_allclose(v.wrench_matrix(), flu, atol=1e-12)
    assert px4["SIH_T_MAX"] == pytest.approx(5.0) and px4["CA_ROTOR0_KM"] == pytest.approx(0.02)
    assert px4["CA_ROTOR0_PX"] > 0 and px4["CA_ROTOR0_PY"] > 0  # rotor 1 front-right in FRD
    from px4mix.sim.mixer_px4 import effectiveness_matrix

    np.testing.assert_allclose(normalised_setpoint_scale(px4), normalised_mix(effectiveness_matrix(v))[1], rtol=1e-9)


def test_hover_thrust_is_weight_and_demand_matches_setpoint(clean):
    tr, truth = clean
    t = tr["t_s"]
    hov = (t > 4.8) & (t < 6.8)  # takeoff 1-3 s, hold to 4 s, hover to 7 s
    t_max = truth["vehicle"]["max_thrust_n"]
    thrust = t_max * thrust_curve(tr["esc_cmd"][hov], truth["vehicle"]["thr_mdl_fac"]).sum(axis=1)
    assert thrust.mean() == pytest.approx(1.0 * G, rel=0.005)  # SIH_MASS 1 kg
    assert tr["motor_demand"][hov].sum(axis=1).mean() * t_max == pytest.approx(G, rel=0.005)
    # normalised collective = mean demand (PX4's thrust normalisation), and the mix reproduces each demand
    np.testing.assert_allclose(-tr["thrust_sp"][hov, 2], tr["motor_demand"][hov].mean(axis=1), atol=1e-9)
    assert tr["specific_force_frd"][hov, 2].mean() == pytest.approx(-G, abs=0.02)


def test_frames_position_attitude_rates_accel_consistent(clean):
    from px4mix.frames import R_frd2ned_from_quat, euler_from_quat, quat_conjugate, quat_multiply

    tr, _ = clean
    t, dt = tr["t_s"], tr["t_s"][1] - tr["t_s"][0]
    i = np.searchsorted(t, 9.0)
    # mission point [north 5, east 3, height 3] is reached in NED
    j = int(np.flatnonzero(np.linalg.norm(tr["ref_pos_ned"] - [5.0, 3.0, -3.0], axis=1) < 1e-6)[-1])  # end of pause
    np.testing.assert_allclose(tr["pos_ned"][j], [5.0, 3.0, -3.0], atol=0.1)
    # velocity is the derivative of position, acceleration of velocity
    np.testing.assert_allclose(np.gradient(tr["pos_ned"], dt, axis=0)[i:-5], tr["vel_ned"][i:-5], atol=0.02)
    # accelerometer: a_ned = R f_frd + g_down
    a_from_f = np.einsum("nij,nj->ni", R_frd2ned_from_quat(tr["q_wxyz"]), tr["specific_force_frd"]) + [0, 0, G]
    np.testing.assert_allclose(a_from_f[i:], tr["acc_ned"][i:], atol=1e-6)
    assert np.abs(tr["acc_ned"][i:, :2]).max() > 1.5  # the circle accelerates sideways
    # body rates FRD from the quaternion's derivative: omega = 2 vec(q* dq/dt)
    q = tr["q_wxyz"]
    w_q = 2 * quat_multiply(quat_conjugate(q[1:-1]), (q[2:] - q[:-2]) / (2 * dt))[:, 1:]
    np.testing.assert_allclose(w_q[i:], tr["omega_frd"][1:-1][i:], atol=0.03)
    # heading: RotorPy yaw 0 faces east = NED yaw +90 deg; banking into a left (CCW from above in ENU) circle
    assert np.degrees(euler_from_quat(q[i])[2]) == pytest.approx(90.0, abs=2.0)


def test_weak_motor_shows_as_higher_command_on_that_motor(weak):
    tr, truth = weak
    hov = (tr["t_s"] > 6.0) & (tr["t_s"] < 8.0)
    d = tr["motor_demand"][hov].mean(axis=0)
    others = np.delete(d, 2)
    assert d[2] / others.mean() == pytest.approx(1 / 0.8, rel=0.02)  # Motor 3 (CA_ROTOR2) works 1/eta harder
    assert np.ptp(others) < 0.01
    e = truth["effects"][0]
    assert e["params"]["motor"] == 3 and e["params"]["rotor_index"] == 2


def test_ulog_reads_back_with_nominal_params_and_profiles(clean, tmp_path):
    from px4mix.flightlog import SignalName as S
    from px4mix.logs import read_log
    from px4mix.logs.sidecar import read_truth_sidecar

    tr, truth = clean
    params = NominalVehicle().px4_params()
    for profile, motors_hz, rates_hz in (("high", 250.0, 250.0), ("default", 10.0, 50.0)):
        path = tmp_path / f"clean_{profile}.ulg"
        write_flight(path, tr, truth, params, rates=profile, seed=1)
        fl = read_log(path)
        assert fl.meta.params["SIH_KDV"] == pytest.approx(0.1) and fl.meta.params["THR_MDL_FAC"] == pytest.approx(0.3)
        assert "SIH_CDX" not in fl.meta.params
        md = fl[S.MOTOR_DEMAND]
        assert 1.0 / np.median(np.diff(md.t_s)) == pytest.approx(motors_hz, rel=0.05)
        av = fl[S.ANGULAR_VELOCITY]
        assert 1.0 / np.median(np.diff(av.t_s)) == pytest.approx(rates_hz, rel=0.05)
        k = np.searchsorted(md.t_s, 6.5)
        assert md.values[k].mean() == pytest.approx(0.49, abs=0.02)
        out = fl[S.MOTOR_OUTPUT]
        np.testing.assert_allclose(out.values[np.searchsorted(out.t_s, 6.5)].mean(), 0.5643, atol=0.02)
        assert read_truth_sidecar(path)["simulator"] == "rotorpy"
        assert fl.segments.in_air and fl.segments.in_air[0][0] == pytest.approx(1.2, abs=0.5)


def test_generate_flight_caches(tmp_path):
    cfg = FlightConfig("tiny", seed=3, mission=({"type": "takeoff", "height_m": 1.0}, {"type": "hover", "duration_s": 1.0}),
                       effects=({"name": "thrust_scale", "params": {"eps": -0.1}, "start_s": 0.0, "end_s": None},))
    a = generate_flight(cfg, tmp_path / "a.ulg", cache_dir=tmp_path / "cache")
    b = generate_flight(cfg, tmp_path / "b.ulg", cache_dir=tmp_path / "cache")
    assert not a["cached"] and b["cached"]
    assert (tmp_path / "a.ulg").read_bytes() == (tmp_path / "b.ulg").read_bytes()
    truth = json.loads((tmp_path / "b.truth.json").read_text())["truth"]
    assert truth["effects"][0]["name"] == "thrust_scale" and truth["labels"] == ["thrust_scale"]


def test_fast_controller_equals_rotorpy_se3control():
    from rotorpy.controllers.quadrotor_control import SE3Control

    from tools.rotorpy_gen.plant import se3_control

    qp = NominalVehicle().rotorpy_params()
    ctrl = SE3Control(qp)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q[3] = abs(q[3]) + 2.0
        state = {"x": rng.normal(size=3), "v": rng.normal(size=3), "q": q / np.linalg.norm(q), "w": rng.normal(size=3)}
        flat = {"x": rng.normal(size=3), "x_dot": rng.normal(size=3), "x_ddot": rng.normal(size=3),
                "x_dddot": np.zeros(3), "x_ddddot": np.zeros(3), "yaw": rng.uniform(-3, 3), "yaw_dot": rng.normal()}
        ref = ctrl.update(0.0, state, flat)
        w, thrust, moment = se3_control(ctrl, state, flat)
        np.testing.assert_allclose(w, ref["cmd_motor_speeds"], rtol=1e-10, atol=1e-9)
        assert thrust == pytest.approx(ref["cmd_thrust"], rel=1e-12)
        np.testing.assert_allclose(moment, ref["cmd_moment"], rtol=1e-10, atol=1e-12)


def test_random_missions_keep_reference_acceleration_moderate():
    from tools.rotorpy_gen.missions import build_reference, random_mission

    for seed in range(4):
        ref = build_reference(random_mission(np.random.default_rng(seed), 40.0), 1 / 250)
        assert np.linalg.norm(ref["acc_enu"], axis=1).max() < 5.5  # legs <= 3.5, circles <= 4, figure-8 <= 5 m/s^2
        assert ref["t_s"][-1] > 30.0


def test_ground_effect_flights_hover_where_ground_effect_exists():
    """A ground-effect flight's mission hovers with the rotors at 0.5-1.5 rotor diameters (after takeoff and before
    landing), every other clean flight does the same, and the other flights' missions are unchanged."""
    from tools.rotorpy_gen.missions import build_reference, random_mission
    from tools.rotorpy_gen.plant import cheeseman_bennett_ratio
    from tools.rotorpy_gen.suites import suite_configs

    veh = NominalVehicle()
    assert random_mission(np.random.default_rng(5), 40.0) == random_mission(np.random.default_rng(5), 40.0, None)
    default = random_mission(np.random.default_rng(5), 40.0)
    low = random_mission(np.random.default_rng(5), 40.0, 0.1)
    assert default[4:-4] == low[5:-6]  # the same random middle
    ref = build_reference(low, 1 / 250)
    h_rotor = ref["pos_enu"][:, 2] + veh.gear_height_m
    in_ge = (h_rotor > 2 * veh.rotor_radius_m * 0.5 + 0.05) & (h_rotor < 2 * veh.rotor_radius_m * 1.5)
    assert in_ge.sum() / 250 > 10.0  # >= 10 s with the rotors at 0.5-1.5 D (two hovers + the passages)
    gain = cheeseman_bennett_ratio(np.array([0.1 + veh.gear_height_m]), veh.rotor_radius_m)[0] - 1
    assert 0.015 < gain < 0.03  # +1.5..3 % thrust there, against +0.5 % at the default low hover (3.5 R)
    ref0 = build_reference(default, 1 / 250)
    z0 = ref0["pos_enu"][:, 2]
    assert ((z0 > 0.05) & (z0 < 0.2)).sum() / 250 < 2.0  # the default mission only passes through
    cfgs = suite_configs("single", seed=3, duration_s=40.0)
    lows = {c.name.split("_", 2)[2]: c.low_hover_m for c in cfgs if c.low_hover_m is not None}
    assert set(lows) == {"ground_effect", "none"}
    assert sum(c.low_hover_m is not None for c in cfgs if c.name.endswith("_none")) == 3
    assert all(0.06 <= v <= 0.16 for v in lows.values())
