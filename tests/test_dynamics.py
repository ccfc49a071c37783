"""Dynamics: centred smoothing/differentiation, kinematic and setpoint wrench, state arrays from a FlightLog."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.dynamics import Smoother, build_dynamics, kinematic_wrench, px4_normalised_mix, setpoint_wrench
from px4mix.dynamics.smoothing import smooth_derivative
from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.features import FEATURE_SETS, compute_features
from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName as S
from px4mix.frames import GRAVITY_MPS2, quat_from_euler
from px4mix.mixing import STATE_FIELDS
from px4mix.models.synthetic import synthetic_flight
from px4mix.vehicle import preset

VEH = preset("sih_quadx")


@pytest.mark.parametrize("kind", ["loess", "savgol"])
def test_cubic_is_differentiated_exactly_including_the_ends(kind):
    t = np.arange(200) / 100.0
    y = 2 - 3 * t + 0.5 * t**2 + 0.25 * t**3
    d = smooth_derivative(t, y, Smoother(kind, 0.2, 3), deriv_max=2)
    np.testing.assert_allclose(d[0], y, atol=1e-9)
    np.testing.assert_allclose(d[1], -3 + t + 0.75 * t**2, atol=1e-8)
    np.testing.assert_allclose(d[2], 1 + 1.5 * t, atol=1e-6)


def test_centred_filter_has_no_lag_and_small_amplitude_error():
    t = np.arange(2000) / 200.0
    w = 2 * np.pi * 1.0
    d = smooth_derivative(t, np.sin(w * t), Smoother("loess", 0.2, 3))[1]
    inner = slice(50, -50)
    err = d[inner] - w * np.cos(w * t[inner])
    assert np.max(np.abs(err)) < 2e-3 * w
    # a lag would correlate the error with -sin (the derivative of cos): it does not
    assert abs(np.corrcoef(err, np.sin(w * t[inner]))[0, 1]) < 0.2 or np.max(np.abs(err)) < 1e-4


def test_noise_is_attenuated_by_the_loess_window():
    rng = np.random.default_rng(1)
    t = np.arange(5000) / 250.0
    y = rng.normal(0, 0.01, t.size)
    raw = np.gradient(y, t).std()
    sm = smooth_derivative(t, y, Smoother("loess", 0.3, 3))[1].std()
    assert sm < raw / 10


def test_nan_gaps_split_runs_and_short_runs_stay_nan():
    t = np.arange(300) / 100.0
    y = t**2
    y[100:103] = np.nan
    y[200:295] = np.nan  # leaves a 5-sample tail, shorter than the 21-sample window: still fitted one-sided
    d = smooth_derivative(t, y, Smoother("savgol", 0.2, 2))[1]
    assert np.all(np.isnan(d[100:103])) and np.all(np.isnan(d[200:295]))
    np.testing.assert_allclose(d[:100], 2 * t[:100], atol=1e-8)
    np.testing.assert_allclose(d[103:200], 2 * t[103:200], atol=1e-8)


def test_non_uniform_time_is_refused():
    t = np.cumsum(np.r_[0, np.full(50, 0.01), 0.02, np.full(50, 0.01)])
    with pytest.raises(ConfigError, match="uniform"):
        smooth_derivative(t, np.sin(t), Smoother())


def test_hover_thrust_and_tilted_thrust_eq5():
    q = quat_from_euler(np.array([[0.0, 0.0, 0.3], [0.3, 0.0, 0.0]]))
    acc = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    w = kinematic_wrench(acc, q, np.zeros((2, 3)), np.zeros((2, 3)), VEH)
    # level hover: F_z = m g; tilted by 0.3 rad with zero acceleration: the thrust axis component m g cos(0.3)
    np.testing.assert_allclose(w[:, 0], VEH.mass_kg * GRAVITY_MPS2 * np.array([1.0, np.cos(0.3)]), rtol=1e-12)
    # climbing at 2 m/s^2 (NED down = -2) needs m (g + 2)
    w = kinematic_wrench(np.array([[0, 0, -2.0]]), q[:1], np.zeros((1, 3)), np.zeros((1, 3)), VEH)
    assert w[0, 0] == pytest.approx(VEH.mass_kg * (GRAVITY_MPS2 + 2.0))


def test_moment_eq3_gyroscopic_term():
    omega = np.array([[1.0, 2.0, 0.0]])
    wdot = np.array([[0.5, 0.0, 0.0]])
    w = kinematic_wrench(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), omega, wdot, VEH)
    Ixx, Iyy, Izz = VEH.inertia_kgm2[:3]
    # M = I w_dot + w x I w; (w x Iw)_z = p q (Iyy - Ixx)
    np.testing.assert_allclose(w[0, 1:], [Ixx * 0.5, 0.0, 1.0 * 2.0 * (Iyy - Ixx)], atol=1e-15)


def test_px4_mix_collective_one_gives_all_motors_one():
    mix = px4_normalised_mix(VEH)
    np.testing.assert_allclose(mix @ np.array([0, 0, 0, 0, 0, -1.0]), np.ones(4), atol=1e-12)
    # roll torque: left/right motors opposite, equal magnitude
    r = mix @ np.array([1.0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(np.abs(r), np.abs(r[0]))
    np.testing.assert_allclose(r.sum(), 0.0, atol=1e-12)
    # full collective in SI is the sum of the rotors' CT
    w = setpoint_wrench(np.array([[0, 0, -1.0]]), np.zeros((1, 3)), VEH)
    assert w[0, 0] == pytest.approx(sum(r.ct for r in VEH.rotors))


def test_build_dynamics_reconstructs_the_true_wrench_from_differentiated_velocity():
    fl = synthetic_flight(VEH, duration_s=20, seed=3)
    grid = build_dynamics(fl.log, VEH)
    assert set(grid.state) == set(STATE_FIELDS)
    inner = slice(20, -20)
    err = np.abs(grid.wrench["kinematic"] - fl.extra["wrench"])[inner]
    assert err[:, 0].max() < 1e-3 * VEH.mass_kg * GRAVITY_MPS2  # F_z within 0.1 %
    assert err[:, 1:].max() < 1e-3
    np.testing.assert_allclose(grid.wrench["setpoint"], fl.extra["thrust_cmd_n"] @ VEH.wrench_matrix().T, atol=1e-9)
    x = compute_features(FEATURE_SETS["x2_battery"], grid.state)
    assert np.all(np.isfinite(x[inner]))
    # height above ground from distance_to_ground; V_a = climb rate when level
    np.testing.assert_allclose(grid.state["height_agl_m"][:, 0], -fl.log[S.POSITION_NED].values[:, 2], atol=1e-9)
    # euler rates from body rates reproduce the derivative of the Euler angles
    er = np.gradient(np.unwrap(grid.state["euler_rad"], axis=0), grid.t_s, axis=0)
    np.testing.assert_allclose(grid.state["euler_rate_radps"][inner], er[inner], atol=5e-3)


def test_missing_signals_are_named():
    fl = synthetic_flight(VEH, duration_s=5, seed=0).log
    sigs = {k: v for k, v in fl.signals.items() if k not in (S.ANGULAR_VELOCITY, S.VELOCITY_NED)}
    log = FlightLog(sigs, LogMetadata(path="x.ulg", source_format="ulog"), fl.segments)
    with pytest.raises(InsufficientDataError, match="x.ulg.*missing velocity_ned, angular_velocity_frd"):
        build_dynamics(log, VEH)


def test_motor_lag_is_undone_exactly():
    fl = synthetic_flight(VEH, duration_s=20, seed=3)
    grid = build_dynamics(fl.log, VEH, motor_tau_s=VEH.motor_tau_s)
    cmd = fl.extra["thrust_cmd_n"] @ VEH.wrench_matrix().T
    err = np.abs(grid.wrench["kinematic"] - cmd)[20:-20]
    assert err[:, 0].max() < 5e-3 * VEH.mass_kg * 9.80665  # 8.9x noise gain of the inverse on smoothing error
    assert np.abs(fl.extra["wrench"] - cmd)[20:-20, 0].max() > 10 * err[:, 0].max()  # the lag matters


def test_logged_accelerations_are_used_when_present():
    fl = synthetic_flight(VEH, duration_s=10, seed=2, log_acceleration=True)
    grid = build_dynamics(fl.log, VEH)
    assert any(n.startswith("acceleration_ned: logged") for n in grid.notes)
    np.testing.assert_allclose(grid.state["acceleration_ned_mps2"], fl.extra["acc"], atol=5e-5)  # smoothed
