"""`px4mix ident`: ARX/ARMAX/NARX identification, validation statistics, the rate plant's physics (issue 16).

Known-plant recovery is tested three ways: synthetic ARX data (exact orders and parameters), an independent
fine-step simulation of the continuous rate plant (not px4mix's simulator), and a px4mix simulator flight written
to a ULog and read back, with a motor lag, an actuator delay and a centre-of-mass offset switched on.
"""

import json
import math

import numpy as np
import pytest

from px4mix.cli import main
from px4mix.ident.data import Block, Loop, PrepConfig, prepare_axis
from px4mix.ident.linear import Orders, evaluate, fit_linear
from px4mix.ident.physical import fit_rate_plant
from px4mix.ident.validate import correlations, nrmse_fit

TAU_S, DELAY_S, COM_X_M = 0.03, 0.02, 0.03


def _arx_blocks(rng, n_blocks=6, n=600, noise=0.01):
    a1, a2, b0, b1, nk = -1.2, 0.5, 0.4, 0.25, 2  # stable (poles 0.6 +- 0.37j), delay 2 samples
    out = []
    for _ in range(n_blocks):
        u = rng.normal(size=n)
        y = np.zeros(n)
        e = noise * rng.normal(size=n)
        for k in range(3, n):
            y[k] = -a1 * y[k - 1] - a2 * y[k - 2] + b0 * u[k - nk] + b1 * u[k - nk - 1] + e[k]
        out.append(Block(0, 0.0, u, y))
    return out, (a1, a2, b0, b1, nk)


def test_arx_recovers_known_parameters_and_fits_held_out_data():
    rng = np.random.default_rng(1)
    blocks, (a1, a2, b0, b1, nk) = _arx_blocks(rng)
    m = fit_linear(blocks[:4], Orders(2, 2, nk), 0.02)
    assert m.a[1:] == pytest.approx([a1, a2], abs=0.01)
    assert m.b == pytest.approx([b0, b1], abs=0.01)
    ev = evaluate(m, blocks[4:])
    assert ev["one_step"] > 95 and ev["free_run"] > 95
    wrong = fit_linear(blocks[:4], Orders(2, 2, nk + 1), 0.02)  # one sample too late: clearly worse
    assert evaluate(wrong, blocks[4:])["free_run"] < ev["free_run"] - 20


def test_armax_estimates_the_noise_model():
    rng = np.random.default_rng(2)
    n, c1 = 4000, 0.7
    u = rng.normal(size=n)
    e = 0.3 * rng.normal(size=n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 0.8 * y[k - 1] + 0.5 * u[k - 1] + e[k] + c1 * e[k - 1]
    blk = [Block(0, 0.0, u, y)]
    m = fit_linear(blk, Orders(1, 1, 1, 1), 0.01)
    assert m.a[1] == pytest.approx(-0.8, abs=0.03) and m.b[0] == pytest.approx(0.5, abs=0.03)
    assert m.c[1] == pytest.approx(c1, abs=0.06)
    arx = fit_linear(blk, Orders(1, 1, 1), 0.01)
    assert abs(arx.a[1] + 0.8) > abs(m.a[1] + 0.8)  # ARX is biased by the coloured noise, ARMAX is not


def test_whiteness_test_rejects_a_correct_model_about_5_percent_of_the_time():
    rng = np.random.default_rng(3)
    rejected_white = rejected_indep = 0
    reps = 300
    for _ in range(reps):
        e, u = rng.normal(size=800), rng.normal(size=800)
        c = correlations([e], [u])
        rejected_white += not c["whiteness_ok"]
        rejected_indep += not c["independence_ok"]
    assert 0.02 <= rejected_white / reps <= 0.09
    assert 0.02 <= rejected_indep / reps <= 0.09
    ar = np.zeros(800)
    w = rng.normal(size=800)
    for k in range(1, 800):
        ar[k] = 0.3 * ar[k - 1] + w[k]
    assert not correlations([ar], [rng.normal(size=800)])["whiteness_ok"]


def test_nrmse_fit_definition():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert nrmse_fit([y], [y]) == pytest.approx(100.0)
    assert nrmse_fit([y], [np.full(4, y.mean())]) == pytest.approx(0.0)


def _continuous_rate_plant(rng, K=120.0, tau=0.04, delay=0.0114, d0=0.01, T=0.004, n=6000, sub=40, noise=0.003):
    """Fine-step (T/sub) Euler simulation of omega_dot = K (m + d0), tau m_dot = -m + u(t - delay), u held over T,
    under a P feedback on the sampled rate plus random excitation (closed loop, like a flight). Sample k is taken
    at kT before input k acts."""
    h = T / sub
    m = w = 0.0
    u_log, y_log = np.zeros(n), np.zeros(n)
    exc = np.repeat(rng.normal(size=n // 25 + 1) * 0.15, 25)[:n]
    meas = noise * rng.normal(size=n)
    for k in range(n):
        y_log[k] = w + meas[k]
        u_log[k] = exc[k] - 0.08 * y_log[k]
        for j in range(sub):
            i = math.floor(k + (j + 0.5) / sub - delay / T)  # input index acting at the sub-step's midpoint
            ud = u_log[i] if i >= 0 else 0.0
            m += h * (ud - m) / tau
            w += h * K * (m + d0)
    return u_log, y_log


def test_rate_plant_grey_box_recovers_an_independent_continuous_plant():
    rng = np.random.default_rng(4)
    u, y = _continuous_rate_plant(rng)
    blocks = [Block(0, 0.0, u[i:i + 1500], y[i:i + 1500]) for i in range(0, 6000, 1500)]
    gb = fit_rate_plant(blocks, 250.0)
    assert gb.K == pytest.approx(120.0, rel=0.03)
    assert gb.tau_s == pytest.approx(0.04, rel=0.05)
    # 11.4 ms (2.85 samples: a fractional delay), +- the Euler sub-step (0.1 ms)
    assert gb.delay_s == pytest.approx(0.0114, abs=0.0005)
    assert gb.offset == pytest.approx(0.01, abs=0.002)


@pytest.fixture(scope="module")
def sim_flight(tmp_path_factory):
    """A 50 s px4mix flight with roll and pitch chirps, a motor lag, an actuator delay and a CoM offset."""
    from px4mix.sim.effects import parse_effects
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import scenario_from_dict
    from px4mix.sim.simulator import simulate

    chirps = []
    for _ in range(3):  # each axis excited in every 6 s block, so training, validation and test blocks all see it
        chirps += [{"type": "chirp", "axis": ax, "amplitude": 0.8, "f0_hz": 0.5, "f1_hz": 6.0, "duration_s": 6.0}
                   for ax in ("roll", "pitch")]
    doc = {"name": "ident_test", "vehicle": "sih_quadx", "seed": 11, "mission": [
        {"type": "takeoff", "height_m": 4.0, "duration_s": 3.0}, {"type": "hover", "duration_s": 1.0},
        *chirps, {"type": "land"}]}
    sc = scenario_from_dict(doc)
    effects = parse_effects(f"motor_lag:tau_s={TAU_S},actuator_delay:delay_s={DELAY_S},com_offset:x={COM_X_M}")
    res = simulate(sc, effects=effects)
    path = tmp_path_factory.mktemp("ident") / "flight.ulg"
    write_outputs(res, path)
    return path, sc


def _logged_delay_truth(sc) -> float:
    """The delay the log shows: the configured actuator delay minus half a physics step (the motor lag is applied at
    the end of each RK4 step). The recorder stamps the rate after a step with the step's end time, so no controller
    period is lost (it was, before the recorder's time stamp fix)."""
    return DELAY_S - 0.5 / sc.physics.rate_hz


def test_sim_flight_recovers_inertia_motor_lag_and_delay_within_10_percent(sim_flight):
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.logs import read_log

    path, sc = sim_flight
    res = identify([read_log(path)], IdentConfig(axes=("roll", "pitch"), models=("arx",), block_s=6.0))
    truth_delay = _logged_delay_truth(sc)
    inertia = sc.vehicle.inertia_kgm2
    for i, ax in enumerate(("roll", "pitch")):
        p = res["axes"][ax]["physical"]
        assert p["inertia_kgm2"] == pytest.approx(inertia[i], rel=0.10)
        assert p["tau_s"] == pytest.approx(TAU_S, rel=0.10)
        assert p["delay_s"] == pytest.approx(truth_delay, rel=0.10)
        ci = p["intervals"]["inertia_kgm2"]["ci95"]
        assert ci[0] < ci[1] and ci[1] - ci[0] < 0.2 * inertia[i]
    # roll is untouched by the CoM offset along x: the black-box fit meets the study's 89 %; pitch carries the
    # collective-thrust -> torque coupling an ARX on the torque setpoint alone cannot represent (see the next test)
    fit = res["axes"]["roll"]["models"]["arx"]["fit_percent"]
    assert fit["heldout_one_step"] > 89 and fit["heldout_free_run"] > 89


def test_com_offset_shows_as_a_constant_input_disturbance(sim_flight):
    """The ARMAX study's experiment: the pitch model's fit without vs with the constant input term. A CoM offset x
    along body x makes a pitch moment -x F_z that the rate loop's integrator cancels: an input offset of
    scale_pitch * x * m g in normalised torque units."""
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.logs import read_log
    from px4mix.sim.mixer_px4 import Px4Mixer

    path, sc = sim_flight
    res = identify([read_log(path)], IdentConfig(axes=("pitch",), models=("arx",), intervals=False, block_s=6.0))
    a = res["axes"]["pitch"]
    exp = a["models"]["arx"]["offset_experiment"]
    v = sc.vehicle
    expected = Px4Mixer(v).scale[2] * COM_X_M * v.mass_kg * 9.80665
    assert exp["kept"] is True
    assert exp["with"]["heldout_free_run"] > exp["without"]["heldout_free_run"] + 20
    assert abs(exp["input_offset"]) == pytest.approx(expected, rel=0.15)
    assert abs(a["physical"]["input_offset"]) == pytest.approx(expected, rel=0.10)
    assert a["physical"]["com_offset_m"] == pytest.approx(COM_X_M, rel=0.10)  # from the thrust -> torque coupling


def test_cli_json_shape_and_report(sim_flight, tmp_path, capsys):
    path, _ = sim_flight
    out = tmp_path / "rep"
    rc = main(["ident", str(path), "--axis", "roll", "--model", "all", "--no-intervals", "--json", "--out", str(out)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    roll = res["axes"]["roll"]
    assert set(roll["models"]) == {"arx", "armax", "narx_poly", "narx_net"}
    assert roll["best"] in roll["models"]
    arx = roll["models"]["arx"]
    assert {"na", "nb", "nk"} <= set(arx["orders"]) and isinstance(arx["delay_s"], float)
    assert {"train", "heldout_one_step", "heldout_free_run"} <= set(arx["fit_percent"])
    assert isinstance(arx["whiteness_ok"], bool) and len(arx["poles"]) == arx["orders"]["na"]
    assert res["rate_hz"] == 50.0 and res["split"]["method"] == "segment"
    assert roll["models"]["narx_poly"]["terms"] and roll["models"]["narx_net"]["hidden_units"] == 5
    for f in ("ident.json", "report.html", "roll_overlay.png", "roll_correlations.png", "roll_bode_step.png"):
        assert (out / f).stat().st_size > 0
    assert json.loads((out / "ident.json").read_text())["axes"]["roll"]["best"] == roll["best"]


def test_cli_bad_input_is_one_line(tmp_path, capsys, sim_flight):
    assert main(["ident", str(tmp_path / "missing.ulg")]) == 3
    assert main(["ident", str(sim_flight[0]), "--split", "flight"]) == 6
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--split flight needs at least 2 logs" in err[1]


def test_attitude_loop_needs_a_setpoint(sim_flight):
    from px4mix.errors import InsufficientDataError
    from px4mix.logs import read_log

    with pytest.raises(InsufficientDataError, match="vehicle_attitude_setpoint"):
        prepare_axis([read_log(sim_flight[0])], "roll", Loop.ATTITUDE, PrepConfig())
    assert math.isfinite(TAU_S)


def _nav_states(path):
    from pyulog import ULog

    u = ULog(str(path), ["vehicle_status"])
    d = u.get_dataset("vehicle_status").data
    t = (d["timestamp"].astype(np.int64) - int(u.start_timestamp)) * 1e-6
    return t, d["nav_state"].astype(int)


def test_sim_replay_flies_the_logs_mission_on_its_clock(sim_flight, tmp_path, capsys):
    from px4mix.logs import read_log
    from px4mix.logs.px4.ulog_writer import write_px4_ulog

    path, _ = sim_flight
    # the "real" log changes flight mode twice (STAB -> POSCTL -> ALTCTL), as a pilot's flight does
    modes = [(0.0, 15), (12.0, 2), (30.0, 1)]
    path = write_px4_ulog(tmp_path / "modes.ulg", read_log(path), read_log(path).meta.params, nav_state=modes)
    t_real, ns_real = _nav_states(path)
    assert [int(ns_real[np.searchsorted(t_real, t0)]) for t0, _ in modes] == [15, 2, 1]
    out = tmp_path / "replay.ulg"
    assert main(["sim", "--replay", str(path), "--out", str(out), "--vehicle", "sih_quadx"]) == 0
    real, sim = read_log(path), read_log(out)
    # the replay's ULog carries the same mode changes at the same log times (within vehicle_status' rows)
    t_sim, ns_sim = _nav_states(out)
    for t0, ns in modes[1:]:
        k = np.flatnonzero(ns_sim == ns)[0]
        assert t_sim[k] == pytest.approx(t0, abs=0.5) and ns_sim[k - 1] != ns
    assert set(ns_sim.tolist()) == {15, 2, 1}
    assert sim.duration_s == pytest.approx(real.duration_s, abs=0.05)
    assert sim.segments.in_air[0][0] == pytest.approx(real.segments.in_air[0][0], abs=0.5)
    rep = json.loads((tmp_path / "replay.replay" / "replay.json").read_text())
    assert max(rep["rms_real_minus_sim"]["position"].values()) < 0.5  # m: the same path
    assert (tmp_path / "replay.replay" / "replay.html").stat().st_size > 0
    assert main(["sim", "hover", "--replay", str(path), "--out", str(out)]) == 6  # one mission source only


def test_replay_follows_each_flight_mode_as_px4_controls_it(shared_logs):
    """Real PX4 logs with mode changes: AUTO_* intervals follow the position setpoint; STAB/ALTCTL (the octocopter
    has no position setpoint) the flown path; every interval says what it followed."""
    from px4mix.logs import read_log
    from px4mix.sim.replay import plan_replay

    plan = plan_replay(read_log(shared_logs / "px4" / "sample_px4_events.ulg"))
    names = [m["name"] for m in plan.modes]
    assert names == ["AUTO_LOITER", "AUTO_TAKEOFF", "AUTO_LOITER", "AUTO_RTL", "AUTO_LOITER"]
    assert plan.modes[3]["start_s"] == pytest.approx(22.136, abs=0.01)
    flown = [m for m in plan.modes if "followed" in m]
    assert flown and all(m["followed"]["position_setpoint"] > 0.9 for m in flown)
    plan = plan_replay(read_log(shared_logs / "px4" / "octo_log_61.ulg"))
    assert [(m["name"], m["replayed_as"]) for m in plan.modes] == [("STAB", "flown_path"), ("ALTCTL", "flown_path")]
    assert plan.modes[1]["start_s"] == pytest.approx(18.69, abs=0.01) and plan.source == "flown_position"


def test_against_locates_motor_lag_and_delay_in_the_phase(sim_flight):
    """Real = a flight with motor_lag 30 ms and actuator_delay 20 ms; sim = the nominal vehicle (SIH_T_TAU 50 ms,
    no delay) replaying it: ident --against must flag tau and delay (phase), not the gain."""
    from px4mix.ident.against import compare_against
    from px4mix.ident.run import IdentConfig
    from px4mix.logs import read_log

    path, sc = sim_flight
    cmp = compare_against([read_log(path)], "sih_quadx", IdentConfig(axes=("roll",), block_s=6.0))
    roll = cmp["axes"]["roll"]["parameters"]
    assert roll["tau_s"]["differs"] and roll["tau_s"]["sim"] == pytest.approx(sc.vehicle.motor_tau_s, rel=0.1)
    assert roll["delay_s"]["differs"] and roll["delay_s"]["diff"] == pytest.approx(DELAY_S, abs=0.003)
    assert not roll["K"]["differs"]
    effects = {e for ev in cmp["gap_evidence"] for e in ev["effects"]}
    assert {"motor_lag", "actuator_delay"} <= effects and "thrust_scale" not in effects


def test_gain_suggestion_keeps_the_stated_margins(tmp_path):
    from px4mix.ident.gains import suggest_axis, write_params_snippet
    from px4mix.vehicle import read_qgc_params

    s = suggest_axis({"K": 113.0, "tau_s": 0.03, "delay_s": 0.015, "rate_hz": 250.0}, {"P": 0.15, "I": 0.2, "D": 0.003})
    assert s["phase_margin_deg"] >= 45 and s["gain_margin_db"] >= 6
    slower = suggest_axis({"K": 113.0, "tau_s": 0.06, "delay_s": 0.03, "rate_hz": 250.0}, {"P": 0.15, "I": 0.2, "D": 0.003})
    assert slower["crossover_hz"] < s["crossover_hz"]  # more lag and delay: a lower safe bandwidth
    write_params_snippet(tmp_path / "g.params", {"method": "test", "axes": {"roll": s}})
    p = read_qgc_params(tmp_path / "g.params")
    assert p["MC_ROLLRATE_P"] == pytest.approx(s["P"], rel=1e-3) and p["MC_ROLLRATE_D"] / p["MC_ROLLRATE_P"] == \
        pytest.approx(0.02, rel=1e-2)


def test_real_px4_log_attitude_and_rate_loops_with_their_caveats(shared_logs):
    """quadrotor_local.ulg (real Pixhawk 6C, default logging profile, 50 Hz setpoints and rates): the closed attitude
    loop is predictable; the 50 Hz rate plant is flagged as such and its motor lag reported as unresolved."""
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.logs import read_log

    flog = read_log(shared_logs / "px4" / "quadrotor_local.ulg")
    att = identify([flog], IdentConfig(loop=Loop.ATTITUDE, axes=("pitch",), models=("arx",)))["axes"]["pitch"]
    fit = att["models"]["arx"]["fit_percent"]
    assert fit["heldout_one_step"] > 95 and 50 < fit["heldout_free_run"] < 89  # below the study's 89 % here
    assert any("closed-loop" in n for n in att["notes"])
    rate = identify([flog], IdentConfig(axes=("roll",), models=("arx",)))["axes"]["roll"]
    assert any("not observable" in n for n in rate["notes"]) and rate["physical"]["rate_hz"] < 50
    assert rate["physical"]["resolved"]["tau_s"] is False


def test_cli_against_a_sim_log_and_params_snippet(sim_flight, tmp_path, capsys):
    """The same flight on both sides: no parameter may differ; the gain snippet is written and readable."""
    from px4mix.vehicle import read_qgc_params

    path, _ = sim_flight
    rc = main(["ident", str(path), "--axis", "roll", "--model", "arx", "--against", str(path),
               "--params", str(tmp_path / "g.params"), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    rows = res["against"]["axes"]["roll"]["parameters"]
    assert rows["K"]["diff"] == pytest.approx(0.0, abs=1e-9) and not any(r["differs"] for r in rows.values())
    assert res["against"]["gap_evidence"] == []
    p = read_qgc_params(tmp_path / "g.params")
    assert p["MC_ROLLRATE_P"] > 0 and res["suggested_gains"]["axes"]["roll"]["phase_margin_deg"] >= 45


def test_flight_split_holds_out_the_last_flight(sim_flight):
    from px4mix.ident.data import Split
    from px4mix.logs import read_log

    flog = read_log(sim_flight[0])
    d = prepare_axis([flog, flog], "roll", Loop.RATE, PrepConfig(split=Split.FLIGHT, rate_hz=50.0))
    assert {b.flight for b in d.role("test")} == {1} and {b.flight for b in d.role("train")} == {0}
    assert d.role("val") and {b.flight for b in d.role("val")} == {0}
    assert d.rate_hz == 50.0 and all(b.u.size == b.y.size for b in d.blocks)
