"""Recorder: FlightLog semantics, ULog round trip through px4mix's reader and pyulog, nominal params, sidecar."""

import json

import numpy as np
import pytest

from px4mix.flightlog import SignalName as S
from px4mix.logs import read_log
from px4mix.sim import load_scenario, make_effect, simulate
from px4mix.sim.motors import thrust_curve
from px4mix.sim.recorder import write_outputs


@pytest.fixture(scope="module")
def flight():
    sc = load_scenario("waypoints").with_duration(16)
    effects = [make_effect("motor_weak", {"motor": 1, "eta": 0.85}), make_effect("wind", {"speed": 3.0})]
    return simulate(sc, effects=effects, seed=3)


def _at(sig, t):
    idx = np.searchsorted(sig.t_s, t)
    assert np.all(np.abs(sig.t_s[idx] - t) < 1e-6)
    return sig.values[idx]


def test_flightlog_semantics_and_rates(flight):
    fl = flight.flightlog
    sc = flight.scenario
    assert fl[S.MOTOR_OUTPUT].rate_hz == pytest.approx(sc.log_rates_hz["actuator_outputs"])
    assert fl[S.POSITION_NED].rate_hz == pytest.approx(sc.log_rates_hz["vehicle_local_position"])
    assert fl[S.BATTERY_VOLTAGE].rate_hz == pytest.approx(sc.log_rates_hz["battery_status"])
    out, dem = fl[S.MOTOR_OUTPUT].values, fl[S.MOTOR_DEMAND].values
    ok = np.isfinite(dem[:, 0])
    np.testing.assert_allclose(dem[ok], thrust_curve(out[ok], sc.vehicle.thr_mdl_fac))  # demand is thrust-linear
    assert np.isnan(dem[~ok]).all() and (~ok).any()  # NaN while disarmed, as PX4 writes
    # thrust setpoint z is minus the normalised collective: -F_up / (n CT)
    tr = flight.trace
    sp = fl[S.THRUST_SETPOINT].values[:, 2]
    np.testing.assert_allclose(sp, -tr["wrench_sp"][:, 0] / (4 * sc.vehicle.rotors[0].ct), rtol=1e-12)
    # noise is there, and of the configured size
    pos_err = fl[S.POSITION_NED].values - tr["pos_ned_m"][::5]
    assert pos_err.std() == pytest.approx(sc.noise.position_m, rel=0.1)
    sf = fl[S.SPECIFIC_FORCE].values - tr["specific_force_frd_mps2"]
    assert sf.std() == pytest.approx(sc.noise.accel_mps2, rel=0.1)
    assert fl.segments.in_air and fl.segments.in_air_source == "land_detector"
    # at rest on the ground the accelerometer reads -g along body z
    assert fl[S.SPECIFIC_FORCE].values[:100, 2].mean() == pytest.approx(-9.80665, abs=0.02)


def test_states_are_stamped_after_the_step_commands_at_its_start(flight):
    """A trace row holds the command computed at t and the state after the step: the log stamps the command t and
    the state t + one controller period, so a command can never move a state of its own stamp (causal, as a real
    PX4 log). The controller's setpoint at t is computed from the rate stamped t."""
    fl, tr = flight.flightlog, flight.trace
    dt_c = 1.0 / flight.scenario.physics.controller_rate_hz
    w, tq, mo = fl[S.ANGULAR_VELOCITY], fl[S.TORQUE_SETPOINT], fl[S.MOTOR_OUTPUT]
    np.testing.assert_allclose(tq.t_s, tr["t_s"][:: round(tq.t_s[1] / dt_c)], atol=1e-12)
    np.testing.assert_allclose(mo.t_s[:5], tr["t_s"][:5] * round(mo.t_s[1] / dt_c), atol=1e-12)
    k = round((w.t_s[1] - w.t_s[0]) / dt_c)
    np.testing.assert_allclose(w.t_s, tr["t_s"][::k] + dt_c, atol=1e-12)
    for name in (S.POSITION_NED, S.ATTITUDE_Q, S.SPECIFIC_FORCE, S.BATTERY_VOLTAGE, S.ESC_RPM, S.LANDED, S.ARMED):
        assert fl[name].t_s[0] == pytest.approx(dt_c, abs=1e-12), name
    # actuator_motors is NaN (stopped) until the first command computed under the armed state: the command stamped
    # at the first armed state's stamp (the step after the one that armed)
    dem = fl[S.MOTOR_DEMAND]
    first_armed_row = int(np.argmax(tr["armed"] >= 0.5))
    first_cmd = dem.t_s[np.flatnonzero(np.isfinite(dem.values[:, 0]))[0]]
    assert first_cmd == pytest.approx(tr["t_s"][first_armed_row] + dt_c, abs=1e-9)
    assert np.isnan(dem.values[dem.t_s < first_cmd]).all() and (dem.t_s < first_cmd).sum() > 10


def test_ulog_round_trip_reproduces_states_within_logging_noise(flight, tmp_path):
    import pyulog
    path = tmp_path / "flight.ulg"
    paths = write_outputs(flight, path, tlog_path=tmp_path / "flight.tlog")
    assert path.exists() and paths["truth"].exists() and (tmp_path / "flight.tlog").exists()
    back = read_log(path)
    fl, tr, nz = flight.flightlog, flight.trace, flight.scenario.noise
    for name, key, sigma in [(S.POSITION_NED, "pos_ned_m", nz.position_m), (S.VELOCITY_NED, "vel_ned_mps", nz.velocity_mps),
                             (S.ANGULAR_VELOCITY, "omega_frd_radps", nz.gyro_radps),
                             (S.SPECIFIC_FORCE, "specific_force_frd_mps2", nz.accel_mps2)]:
        sig = back[name]
        idx = np.round(sig.t_s / 0.004).astype(int) - 1  # a state is stamped at the end of its trace row's step
        err = sig.values - tr[key][idx]
        assert np.abs(err).max() < 6 * sigma + 1e-4, name  # logging noise (and float32 storage) only
        assert err.std() == pytest.approx(sigma, rel=0.15), name
    q = back[S.ATTITUDE_Q]
    idx = np.round(q.t_s / 0.004).astype(int) - 1
    dots = np.abs(np.sum(q.values * tr["q_wxyz"][idx], axis=1))
    assert np.arccos(np.minimum(dots, 1.0)).max() * 2 < 6 * nz.attitude_rad * 1.8
    mo = back[S.MOTOR_OUTPUT]
    idx = np.round(mo.t_s / 0.004).astype(int)
    np.testing.assert_allclose(mo.values, tr["esc_cmd"][idx], atol=1e-3)  # PWM us resolution
    # parameters: nominal only, never the active effects
    assert back.meta.params["THR_MDL_FAC"] == pytest.approx(flight.scenario.vehicle.thr_mdl_fac)
    assert back.meta.params["SIH_MASS"] == pytest.approx(flight.scenario.vehicle.mass_kg)
    assert not any("weak" in k.lower() or "wind" in k.lower() for k in back.meta.params)
    u = pyulog.ULog(str(path))
    names = {d.name for d in u.data_list}
    for topic in ("vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity", "vehicle_acceleration",
                  "sensor_combined", "vehicle_thrust_setpoint", "vehicle_torque_setpoint", "actuator_motors",
                  "actuator_outputs", "battery_status", "esc_status", "vehicle_land_detected", "vehicle_status"):
        assert topic in names, topic
    truth = json.loads(paths["truth"].read_text())["truth"]
    assert [e["name"] for e in truth["effects"]] == ["motor_weak", "wind"]
    assert truth["effects"][0]["params"] == {"motor": 1, "eta": 0.85}
    assert truth["seed"] == 3 and truth["vehicle"]["name"] == "sih_quadx"
