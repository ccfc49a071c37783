"""Bundled scenarios: every one flies stably with every effect on; scenario TOML validation; fit_and_diagnose coverage."""

import numpy as np
import pytest

from px4mix.errors import ConfigError, InputFileError
from px4mix.sim import all_effects, bundled_scenarios, load_scenario, scenario_from_dict, simulate
from px4mix.sim.scenario import compile_mission

CAP_S = 50.0
BUNDLED = ["dmpc_faults", "figure8", "fit_and_diagnose", "hover", "low_hover_ground_effect", "waypoints"]


def test_bundled_scenarios_are_all_there():
    assert set(BUNDLED) <= set(bundled_scenarios())


@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scenario_is_stable_with_every_effect_on(name):
    sc = load_scenario(name)
    full = compile_mission(sc, 0.004).duration_s
    if full > CAP_S:  # long missions: their first CAP_S s (dmpc_faults: every fault; fit_and_diagnose: low hovers,
        sc = sc.with_duration(CAP_S)  # doublets, chirps; waypoints: three legs), to keep the suite fast
    res = simulate(sc, effects=list(sc.effects) + [e for e in all_effects() if e.name not in {x.name for x in sc.effects}],
                   record_log=False)
    tr = res.trace
    assert all(np.isfinite(v).all() for v in tr.values())
    air = tr["contact"] < 0.5
    err = np.linalg.norm(tr["pos_ned_m"] - tr["pos_sp_ned_m"], axis=1)
    # bounded under wind, weak motors (dmpc_faults: motor 0 at 0.6 with a payload saturates for a while), CoM
    # offset, payload, delay, lag and drag; an unstable loop diverges far beyond this
    assert err[air].max() < 6.0
    q = tr["q_wxyz"]
    tilt_deg = np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1)))
    assert tilt_deg.max() < 60.0
    if full <= CAP_S:
        assert tr["armed"][-1] == 0 and tr["contact"][-1] == 1  # landed and disarmed


def test_fit_and_diagnose_covers_heights_speeds_yaw_and_excitation():
    sc = load_scenario("fit_and_diagnose")
    tr = compile_mission(sc, 0.004)
    assert 150 <= tr.duration_s <= 220
    height = -tr.pos_ned_m[:, 2]
    R = sc.vehicle.rotor_radius_m
    low = [h for h in np.unique(np.round(height, 3)) if 1.0 * R <= h <= 3.0 * R]
    assert len(low) >= 3 and height.max() >= 10.0
    assert np.linalg.norm(tr.vel_ned_mps[:, :2], axis=1).max() == pytest.approx(8.0, abs=0.1)
    assert np.ptp(tr.yaw_rad) >= np.pi
    assert np.abs(tr.rate_exc_radps).max(axis=0).min() > 0.5 and np.abs(tr.thrust_exc).max() > 0.05
    kinds = {k for k, _, _ in tr.segments}
    assert {"doublet", "chirp", "figure8", "waypoints", "yaw_turn", "land"} <= kinds


def test_short_duration_request():
    sc = load_scenario("fit_and_diagnose").with_duration(5.0)
    assert compile_mission(sc, 0.004).duration_s == pytest.approx(5.0)


@pytest.mark.parametrize("doc,match", [
    ({"mission": []}, "at least one"),
    ({"mission": [{"type": "loop"}]}, "unknown type 'loop'"),
    ({"mission": [{"type": "hover", "duration": 3}]}, r"hover\): unknown keys \['duration'\]"),
    ({"mission": [{"type": "doublet", "axis": "up", "amplitude": 1}]}, "axis must be one of"),
    ({"mission": [{"type": "hover", "duration_s": 3}], "physics": {"rate_hz": 50}}, "rate_hz >= 100"),
    ({"mission": [{"type": "hover", "duration_s": 3}], "logging": {"vehicle_gps": 5}}, "unknown topic 'vehicle_gps'"),
    ({"mission": [{"type": "hover", "duration_s": 3}], "effects": [{"name": "wind", "speed": -1}]}, "speed >= 0"),
    ({"mission": [{"type": "hover", "duration_s": 3}], "vehicle": "nope"}, "neither a vehicle preset"),
    ({"mission": [{"type": "hover", "duration_s": 3}], "colour": "red"}, r"unknown keys \['colour'\]"),
])
def test_bad_scenarios_fail_with_one_clear_line(doc, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(doc, source="bad.toml")


def test_bad_scenario_files(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(ConfigError, match="broken.toml: invalid TOML"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def test_bad_runtime_configuration_is_refused():
    from px4mix.sim import make_effect

    sc = load_scenario("hover").with_duration(2)
    with pytest.raises(ConfigError, match="motor=7 but vehicle 'sih_quadx' has motors 1..4"):
        simulate(sc, effects=[make_effect("motor_weak", {"motor": 7})], record_log=False)

    class Bad:
        n_motors, name = 4, "bad"

        def reset(self):
            pass

        def mix(self, wrench_sp, state):
            return np.zeros(3)

    with pytest.raises(ConfigError, match=r"mixer 'bad' returned shape \(3,\), expected \(4,\)"):
        simulate(sc, mixer=Bad(), record_log=False)
    with pytest.raises(ConfigError, match=r"\[initial\] takes"):
        scenario_from_dict({"mission": [{"type": "hover", "duration_s": 1}], "initial": {"z": 3}})
