"""Issue 11 part A: the nominal model from everything the log says (SIH vs real vehicle, logged vs identified
drag, one vehicle's flights identified once) and the logs real users have (default logger profile, flights
airborne throughout, crashes at the end), with inspect's supports.gap agreeing with gap."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from px4mix.flightlog import FlightLog, FlightSegments, Signal, SignalName
from px4mix.frames import R_frd2ned_from_quat
from px4mix.gap import diagnose_gap
from px4mix.gap.diagnose import diagnose_gaps, identify_vehicle
from px4mix.gap.nominal import PhysicsSource, classify_physics
from px4mix.gap.segments import GapMode, gap_plan
from px4mix.gap.synthetic import synthetic_flight
from px4mix.vehicle import PX4_DEFAULTS

S = SignalName
DEFAULT_PROFILE_HZ = {S.MOTOR_OUTPUT: 10.0, S.ANGULAR_VELOCITY: 50.0, S.ANGULAR_ACCELERATION: 50.0,
                      S.SPECIFIC_FORCE: 200.0, S.ATTITUDE_Q: 20.0, S.VELOCITY_NED: 10.0, S.POSITION_NED: 10.0,
                      S.DISTANCE_TO_GROUND: 10.0, S.BATTERY_VOLTAGE: 5.0}


def _replace(flog: FlightLog, name: SignalName, values: np.ndarray) -> None:
    s = flog[name]
    flog.signals[name] = Signal.make(name, s.t_s, values, s.source)


def with_linear_drag(flog: FlightLog, kdv: float, mass_kg: float = 1.0) -> FlightLog:
    """Add SIH's linear drag F = -K_dv v (world) to the measured specific force; make the log look like a PX4
    ULog (not px4mix's synthetic format, whose nominal has no drag)."""
    R = R_frd2ned_from_quat(flog[S.ATTITUDE_Q].values)
    v = flog[S.VELOCITY_NED].values
    f = flog[S.SPECIFIC_FORCE].values + np.einsum("nji,nj->ni", R, -kdv * v) / mass_kg
    _replace(flog, S.SPECIFIC_FORCE, f)
    flog.meta.source_format = "ulog"
    return flog


def default_profile(flog: FlightLog, phase_s: float = 0.0037) -> FlightLog:
    """PX4's default logger profile: point samples of each topic at its default-profile rate."""
    sig = {}
    for name, s in flog.signals.items():
        if name in DEFAULT_PROFILE_HZ:
            step = max(1, int(round(s.rate_hz / DEFAULT_PROFILE_HZ[name])))
            idx = np.arange(int(round(phase_s * s.rate_hz)) % step, len(s), step)
            sig[name] = Signal.make(name, s.t_s[idx], s.values[idx], s.source)
    return FlightLog(sig, flog.meta, flog.segments)


def real_params(flog: FlightLog) -> FlightLog:
    """Parameters as a real vehicle's log has them: no SIH_*, a flight controller's SYS_AUTOSTART."""
    p = {k: v for k, v in flog.meta.params.items() if not k.startswith("SIH_")}
    p.update({"SYS_AUTOSTART": 4001, "SYS_HITL": 0})
    flog.meta.params.clear()
    flog.meta.params.update(p)
    flog.meta.source_format = "ulog"
    return flog


def linear_drag(result: dict) -> list[dict]:
    return [i for i in result["nominal"]["nuisance"] if "linear body drag" in i["name"]]


def test_classify_physics_tells_sih_from_real_vehicles():
    sih = {k: PX4_DEFAULTS[k] for k in ("SIH_MASS", "SIH_KDV", "SIH_T_MAX")}
    assert classify_physics({**sih, "SYS_HITL": 2, "SYS_AUTOSTART": 4001})[0] == PhysicsSource.PX4_SIH
    assert classify_physics({**sih, "SYS_HITL": 0, "SYS_AUTOSTART": 10040})[0] == PhysicsSource.PX4_SIH
    assert classify_physics({**sih, "SYS_HITL": 0, "SYS_AUTOSTART": 1100})[0] == PhysicsSource.PX4_SIH
    kind, why = classify_physics({**sih, "SIH_MASS": 1.6, "SYS_AUTOSTART": 4001})
    assert kind == PhysicsSource.PX4_SIH and "SIH_MASS" in why
    # SIH_* at PX4 defaults on a flight controller's parameter set (a real vehicle whose build has SIH)
    kind, why = classify_physics({**sih, "SYS_HITL": 0, "SYS_AUTOSTART": 4001})
    assert kind == PhysicsSource.REAL_VEHICLE and "PX4 defaults" in why
    assert classify_physics({"SYS_HITL": 1, "SYS_AUTOSTART": 4001})[0] == PhysicsSource.REAL_VEHICLE
    assert classify_physics(sih, "SIM", "ulog", "v1.15.0 dev (px4mix-0.1.0)")[0] == PhysicsSource.PX4MIX_SIM
    # tools/rotorpy_gen's logs: PX4_SITL with px4mix's version string, and SYS_HITL = 2 (they apply SIH_KDV/KDW)
    rotorpy = {**sih, "SYS_HITL": 2}
    assert classify_physics(rotorpy, "PX4_SITL", "ulog", "v1.15.0 dev (px4mix-0.1.0)")[0] == PhysicsSource.PX4_SIH
    # SIH_* without SYS_AUTOSTART (no PX4 parameter set, e.g. px4mix.sim's tlog): the vehicle, but not SIH's drag
    kind, why = classify_physics(sih, "PX4_SITL", "ulog", "v1.15.0 dev (px4mix-0.1.0)")
    assert kind == PhysicsSource.PX4MIX_SIM and "SYS_AUTOSTART" in why


@pytest.fixture(scope="module")
def drag_flight():
    """A clean synthetic flight with SIH's linear drag K_dv = 0.15 N/(m/s) on a 1 kg vehicle, logged as SIH."""
    flog = with_linear_drag(synthetic_flight(None, seed=21, duration_s=48.0, rate_hz=100.0), 0.15)
    flog.meta.params.update({"SYS_HITL": 2, "SIH_KDV": 0.15, "SIH_KDW": 0.0})
    return flog


def test_logged_sih_drag_is_the_nominal_and_a_clean_flight_gives_none(drag_flight):
    r = diagnose_gap(drag_flight, n_boot=30)
    assert r["nominal"]["physics"] == "px4_sih"
    assert r["nominal"]["drag_linear_n_per_mps"] == pytest.approx(0.15)
    assert r["nominal"]["identified"] == [] and r["nominal"]["nuisance"] == []
    assert r["verdict"]["effect"] == "none", r["verdict"]
    assert all(e.get("heldout_reduction", 0) < 0.05 for e in r["effects"])


def test_unlogged_drag_is_identified_as_a_nuisance_term_not_an_effect(drag_flight):
    flog = drag_flight
    saved = {k: flog.meta.params.pop(k) for k in ("SIH_KDV", "SIH_KDW")}
    try:
        r = diagnose_gap(flog, n_boot=30)
    finally:
        flog.meta.params.update(saved)
    (drag,) = linear_drag(r)
    assert drag["value"] == pytest.approx(0.15, rel=0.03)  # K_dv / m, 1/s
    (ang,) = [i for i in r["nominal"]["nuisance"] if "angular drag" in i["name"]]
    assert ang["value"] < 1e-3  # SIH_KDW not logged either; the synthetic flight has no angular drag
    assert r["nominal"]["drag_linear_n_per_mps"] == pytest.approx(0.15, rel=0.03)
    assert r["verdict"]["effect"] == "none", r["verdict"]


def test_ignoring_the_logged_drag_would_invent_an_effect(drag_flight):
    """The issue's failure, reproduced: a nominal without the drag the log describes 'finds' wind/rotor_drag."""
    drag_flight.meta.source_format = "synthetic"  # px4mix's own generator: nominal without drag
    try:
        r = diagnose_gap(drag_flight, n_boot=30)
    finally:
        drag_flight.meta.source_format = "ulog"
    assert r["verdict"]["effect"] in ("wind", "rotor_drag")


@pytest.mark.parametrize("effect,params,check", [
    (None, {}, None),
    ("com_offset", {"x": 0.02}, lambda p: p["com_x_m"] == pytest.approx(0.02, abs=0.002)),
    ("motor_weak", {"motor": 2, "eta": 0.8}, lambda p: p["efficiency"] == pytest.approx(0.8, abs=0.02)),
    ("wind", {}, None),
])
def test_default_logger_profile_is_diagnosed_on_interval_means(effect, params, check):
    flog = default_profile(synthetic_flight(effect, params, seed=11, duration_s=60.0, rate_hz=200.0))
    plan = gap_plan(flog)
    assert plan.mode == GapMode.AVERAGED and plan.grid_rate_hz == pytest.approx(10.0, rel=0.01)
    assert set(plan.not_testable) == {"motor_lag", "actuator_delay"}
    assert "SDLOG_PROFILE" in plan.not_testable["motor_lag"]
    r = diagnose_gap(flog, n_boot=30)
    assert r["data"]["mode"] == "averaged"
    assert r["verdict"]["effect"] == (effect or "none"), r["verdict"]
    untestable = {e["name"] for e in r["effects"] if e.get("testable") is False}
    assert {"motor_lag", "actuator_delay"} <= untestable
    if check:
        check(r["effects"][0]["params"])


def _flight(seconds: float, airborne_from_start: bool = False, crash: bool = False) -> FlightLog:
    flog = synthetic_flight(None, seed=3, duration_s=seconds, rate_hz=100.0)
    t = flog[S.MOTOR_OUTPUT].t_s
    a = 0.0 if airborne_from_start else 2.0
    b = t[-1] if crash else t[-1] - 2.0
    if crash:  # falling at 6 m/s, then a 12 g impact 0.3 s before the log ends
        v = flog[S.VELOCITY_NED].values.copy()
        fall = t > t[-1] - 1.5
        v[fall, 2] = 6.0
        _replace(flog, S.VELOCITY_NED, v)
        f = flog[S.SPECIFIC_FORCE].values.copy()
        f[np.abs(t - (t[-1] - 0.3)) < 0.02, 2] = -120.0
        _replace(flog, S.SPECIFIC_FORCE, f)
    flog.segments = FlightSegments(armed=[(0.0, t[-1])], in_air=[(a, b)], in_air_source="land_detector")
    return flog


def test_segments_trim_only_real_takeoffs_and_landings_and_keep_a_crash():
    plan = gap_plan(_flight(14.5))
    assert list(plan.intervals[0]) == pytest.approx([3.0, 11.5], abs=0.02)  # takeoff at 2 s, landing 2 s before end
    assert plan.supported
    plan = gap_plan(_flight(12.0, airborne_from_start=True))
    assert plan.intervals[0][0] == 0.0 and any("airborne from the log's start" in n for n in plan.notes)
    assert plan.in_air_s == pytest.approx(9.0, abs=0.02) and plan.supported
    flog = _flight(12.0, airborne_from_start=True, crash=True)
    plan = gap_plan(flog)
    t_end = flog[S.MOTOR_OUTPUT].t_s[-1]
    assert plan.intervals[-1][1] == pytest.approx(t_end - 0.3 - 0.02 - 0.2, abs=0.02)
    assert any(n.startswith("crash at") for n in plan.notes) and plan.supported
    short = gap_plan(_flight(11.0))  # 7 s in the air after the guards
    assert not short.supported and "need >= 8 s" in short.reasons[0]


def test_one_vehicles_flights_share_one_identified_nominal():
    """A reference flight fixes the thrust-to-weight ratio; a heavier flight of the same vehicle then shows its
    thrust deficit instead of having it absorbed by a per-flight identification."""
    ref = real_params(synthetic_flight(None, seed=31, duration_s=40.0, rate_hz=100.0))
    heavy = real_params(synthetic_flight("thrust_scale", {"eps": -0.08}, seed=32, duration_s=40.0, rate_hz=100.0))
    alone = diagnose_gap(heavy, n_boot=30)
    assert alone["nominal"]["physics"] == "real_vehicle"
    assert alone["verdict"]["effect"] == "none"  # absorbed: thrust-to-weight identified on this flight alone
    r = diagnose_gap(heavy, n_boot=30, reference=ref)
    assert r["verdict"]["effect"] == "thrust_scale", r["verdict"]
    assert r["effects"][0]["params"]["thrust_scale"] == pytest.approx(0.92, abs=0.01)
    model = identify_vehicle([ref, heavy])
    both = diagnose_gaps([ref, heavy], n_boot=30)
    ratios = {i["name"]: i["value"] for i in model.summary()["identified"]}
    assert ratios["SIH_T_MAX/SIH_MASS"] == pytest.approx(5.0 * 0.96, rel=0.01)  # between the two flights
    assert [b["nominal"]["t_max_n"] for b in both] == [pytest.approx(model.t_max_n)] * 2
    scales = [next(e for e in b["effects"] if e["name"] == "thrust_scale")["params"]["thrust_scale"] for b in both]
    assert scales[0] - scales[1] == pytest.approx(1.0 / 0.96 - 0.92 / 0.96, abs=0.01)


# --- the real logs in ../shared/logs -----------------------------------------------------------------------------

from pathlib import Path  # noqa: E402

SHARED_LOGS = Path(__file__).parents[1].parent / "shared" / "logs"
REAL = ["px4/quadrotor_local.ulg", "px4/octo_log_61.ulg", "px4/octo_log_123.ulg", "px4/sample_px4_events.ulg",
        "px4/esc_status_log.ulg", "px4/robologs_short_hops.ulg", "px4/sample.ulg", "ardupilot/log171.bin"]


@pytest.fixture(scope="module")
def real_results():
    if not SHARED_LOGS.is_dir():
        pytest.skip(f"real logs not found at {SHARED_LOGS}")
    from px4mix.logs import read_log
    from px4mix.logs.inspect import inspect_log

    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in REAL:
            flog = read_log(SHARED_LOGS / name)
            out[name] = (inspect_log(flog)["supports"]["gap"], diagnose_gap(flog, n_boot=30))
    return out


def test_inspect_supports_gap_says_exactly_what_gap_does(real_results):
    for name, (sup, r) in real_results.items():
        assert sup["supported"] == r["verdict"]["supported"], name
        if not sup["supported"]:
            assert all(m in r["verdict"]["reason"] for m in sup["missing"]), name


def test_real_default_profile_logs_are_diagnosed(real_results):
    """The numbers BENCHMARKS.md reports (issue 11 part A): every default-profile PX4 log is now served."""
    for name in ("px4/quadrotor_local.ulg", "px4/octo_log_61.ulg", "px4/octo_log_123.ulg", "px4/sample_px4_events.ulg"):
        sup, r = real_results[name]
        assert sup["supported"] and sup["mode"] == "averaged" and r["data"]["mode"] == "averaged", name
        assert r["nominal"]["physics"] == "real_vehicle", name
        assert {"motor_lag", "actuator_delay"} <= set(sup["not_testable"]), name
    nuis = {n: linear_drag(real_results[n][1]) for n in ("px4/octo_log_61.ulg", "px4/octo_log_123.ulg")}
    assert nuis["px4/octo_log_123.ulg"][0]["value"] == pytest.approx(0.187, abs=0.02)  # K_dv/m, 1/s
    assert nuis["px4/octo_log_61.ulg"][0]["value"] == pytest.approx(0.062, abs=0.02)
    from px4mix.logs import read_log
    from px4mix.logs.inspect import format_inspect, inspect_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        text = format_inspect(inspect_log(read_log(SHARED_LOGS / "px4" / "quadrotor_local.ulg")))
    assert "  gap        yes (averaged mode; motor_lag, actuator_delay, wind, rotor_drag not testable)" in text.splitlines()
    q = real_results["px4/quadrotor_local.ulg"]
    assert linear_drag(q[1]) == []  # no horizontal velocity (no position fix): no linear drag identified
    assert "wind" in q[0]["not_testable"] and "no GPS" in q[0]["not_testable"]["wind"]
    ratio = {n: next(i["value"] for i in real_results[n][1]["nominal"]["identified"] if i["name"] == "SIH_T_MAX/SIH_MASS")
             for n in ("px4/octo_log_61.ulg", "px4/octo_log_123.ulg", "px4/quadrotor_local.ulg")}
    assert ratio["px4/octo_log_61.ulg"] == pytest.approx(1.95, abs=0.05)  # per-rotor T_max/m of an octocopter
    assert ratio["px4/octo_log_123.ulg"] == pytest.approx(1.88, abs=0.05)
    assert ratio["px4/quadrotor_local.ulg"] == pytest.approx(3.83, abs=0.1)
    # PX4 SITL (Gazebo, SYS_AUTOSTART 10017): a clean simulated flight, physics unknown to the log
    assert real_results["px4/sample_px4_events.ulg"][1]["verdict"]["effect"] == "none"


@pytest.mark.parametrize("name,why", [
    ("px4/robologs_short_hops.ulg", "only 0.0 s usable in the air (2.7 s in the air"),
    ("px4/sample.ulg", "only 0.0 s usable in the air"),
    ("px4/esc_status_log.ulg", "misses it by 0.59 g RMS"),
    ("ardupilot/log171.bin", "misses it by 0.41 g RMS"),
])
def test_real_logs_refused_say_why(real_results, name, why):
    sup, r = real_results[name]
    assert not sup["supported"] and why in sup["missing"][0] and why in r["verdict"]["reason"]


def test_a_log_without_imu_uses_the_velocity_or_leaves_the_force_channels_out():
    flog = default_profile(synthetic_flight(None, seed=5, duration_s=20.0, rate_hz=200.0))
    del flog.signals[S.SPECIFIC_FORCE]
    plan = gap_plan(flog)  # velocity at 10 Hz on a 10 Hz grid: its change over each interval is the mean force
    assert plan.supported and plan.force_source == "velocity" and all(plan.channel_ok)
    assert any("no IMU" in n for n in plan.notes)
    v = flog[S.VELOCITY_NED]
    flog.signals[S.VELOCITY_NED] = Signal.make(S.VELOCITY_NED, v.t_s[::5], v.values[::5], v.source)  # 2 Hz
    plan = gap_plan(flog)
    assert plan.channel_ok == (False, False, False, True, True, True)
    assert plan.as_dict()["channels_left_out"] == ["f_x", "f_y", "f_z"]
    assert any(n.startswith("force channels left out") for n in plan.notes)


def test_channels_left_out_are_not_used_and_the_rest_still_names_the_effect():
    flog = default_profile(synthetic_flight("com_offset", {"x": 0.02}, seed=5, duration_s=30.0, rate_hz=200.0))
    del flog.signals[S.SPECIFIC_FORCE]
    v = flog[S.VELOCITY_NED]
    flog.signals[S.VELOCITY_NED] = Signal.make(S.VELOCITY_NED, v.t_s[::5], v.values[::5], v.source)  # 2 Hz
    r = diagnose_gap(flog, n_boot=20)
    assert r["data"]["channels_left_out"] == ["f_x", "f_y", "f_z"]
    assert r["verdict"]["effect"] == "com_offset"
    assert r["effects"][0]["params"]["com_x_m"] == pytest.approx(0.02, abs=0.002)


def test_cli_several_logs_of_one_vehicle_and_a_reference_flight(tmp_path, capsys):
    import json

    from px4mix.cli import main as cli_main

    if not SHARED_LOGS.is_dir():
        pytest.skip(f"real logs not found at {SHARED_LOGS}")
    a, b = (str(SHARED_LOGS / "px4" / n) for n in ("octo_log_61.ulg", "octo_log_123.ulg"))
    assert cli_main(["gap", a, b, "--json", str(tmp_path / "both.json"), "--boot", "20"]) == 0
    both = json.loads((tmp_path / "both.json").read_text())
    assert len(both) == 2
    (d0,), (d1,) = (linear_drag(r) for r in both)
    assert d0 == d1 and 0.062 < d0["value"] < 0.187  # one drag for the vehicle, between the per-flight values
    assert both[0]["nominal"]["t_max_n"] == both[1]["nominal"]["t_max_n"]
    out = capsys.readouterr().out
    assert out.count("== ") == 2 and "part of the nominal model, not an effect" in out
    assert cli_main(["gap", b, "--vehicle", a, "--json", str(tmp_path / "ref.json"), "--boot", "20"]) == 0
    ref = json.loads((tmp_path / "ref.json").read_text())
    assert linear_drag(ref)[0]["value"] == pytest.approx(0.062, abs=0.02)  # identified on the reference
    assert "identified once across 1 flight(s): octo_log_61.ulg" in ref["nominal"]["source"]


def test_sih_logs_take_the_geometry_from_sih_l_and_q_max_not_the_allocation():
    from px4mix.gap.nominal import nominal_for
    from px4mix.vehicle import preset, vehicle_from_params

    p = dict(preset("sih_quadx").params)
    for i in range(4):  # an allocation that differs from SIH's physics (as PX4's 1100 airframe: CA 0.1 m, SIH 0.2 m)
        p[f"CA_ROTOR{i}_PX"] *= 0.5
        p[f"CA_ROTOR{i}_PY"] *= 0.5
        p[f"CA_ROTOR{i}_KM"] *= 0.5
    v = vehicle_from_params({**p, "SYS_HITL": 2}, name="sih")
    model, _ = nominal_for(v, "log", PhysicsSource.PX4_SIH, "SYS_HITL = 2")
    pos = model.vehicle.rotor_positions_frd_m
    assert np.allclose(np.abs(pos[:, :2]), 0.2) and np.allclose(np.sign(pos), np.sign(v.rotor_positions_frd_m))
    assert np.allclose(np.abs(model.vehicle.km_m), 0.1 / 5.0) and np.allclose(np.sign(model.vehicle.km_m), np.sign(v.km_m))
    assert "SIH_L_PITCH" in model.physics_reason
    real, _ = nominal_for(v, "log", PhysicsSource.REAL_VEHICLE, "real")
    assert np.allclose(np.abs(real.vehicle.rotor_positions_frd_m[:, :2]), 0.1)  # a real vehicle keeps CA_ROTOR*
