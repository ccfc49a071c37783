"""inspect_log: golden summaries of every real log, the required JSON keys, warnings and `supports`."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from px4mix.flightlog import FlightLog, LogMetadata, Signal
from px4mix.flightlog import SignalName as S
from px4mix.logs.inspect import format_inspect, inspect_log
from px4mix.logs.segmentation import segment_flight

REPO = Path(__file__).resolve().parents[1]
LOGS = REPO.parent / "shared" / "logs"
GOLDEN = REPO / "tests" / "golden"
GOLDENS = sorted(GOLDEN.glob("*.json"))


def _regen():
    spec = importlib.util.spec_from_file_location("regen_golden", REPO / "tools" / "regen_golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def assert_same(got, want, where="report"):
    """Equal structure; floats equal to 1e-6 relative (JSON round trip and platform libm differences)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and list(got) == list(want), f"{where}: keys {list(got)} != {list(want)}"
        for k in want:
            assert_same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: {got} != {want}"
        for i, (g, w) in enumerate(zip(got, want)):
            assert_same(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-6), f"{where}: {got} != {want}"
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"


def test_every_real_log_has_a_golden_with_its_license():
    if not LOGS.is_dir():
        pytest.skip(f"real logs not found at {LOGS}")
    regen = _regen()
    rows = regen.sources()
    assert len(rows) == 14  # the logs listed in ../shared/logs/SOURCES.md
    assert {regen.golden_name(r["file"]) for r in rows} == {p.name for p in GOLDENS}
    notes = (GOLDEN / "LICENSES.md").read_text()
    for r in rows:
        assert r["license"] in notes and r["file"] in notes


@pytest.mark.parametrize("golden", GOLDENS, ids=[p.name for p in GOLDENS])
def test_golden_summary(golden):
    doc = json.loads(golden.read_text())
    if not (LOGS / doc["source"]).is_file():
        pytest.skip(f"real log {doc['source']} not found under {LOGS}")
    assert doc["license"] and doc["origin"]
    got = _regen().report_for(doc["source"])
    try:
        assert_same(got, doc["report"])
    except AssertionError as e:
        raise AssertionError(f"{golden.name} out of date ({e}); if the reader change is intended, "
                             "run: python tools/regen_golden.py") from None


def test_required_json_keys_and_sparse_motor_warning():
    if not LOGS.is_dir():
        pytest.skip(f"real logs not found at {LOGS}")
    from px4mix.logs.ulog.reader import read_ulog

    r = inspect_log(read_ulog(LOGS / "px4" / "sample_px4_events.ulg"))
    json.dumps(r, allow_nan=False)  # strict JSON
    for key in ("format", "autopilot", "vehicle_type", "rotor_count", "duration_s", "in_air_s", "signals",
                "battery", "warnings", "supports"):
        assert key in r
    assert {"name", "rate_hz", "source"} <= set(r["signals"][0])
    assert {"v_min", "v_max"} <= set(r["battery"]) and r["battery"]["v_min"] == 15.748
    assert r["duration_s"] == 31.132 and r["in_air_s"] == 11.392
    assert ("motor outputs logged at 10 Hz: too sparse to fit a mixer (need >= 20 Hz; PX4: SDLOG_PROFILE high "
            "rate or system identification)") in r["warnings"]
    assert r["supports"]["fit"] == {"supported": False, "missing": ["motor commands at 10 Hz, need >= 20 Hz"]}
    assert r["supports"]["gap"]["supported"] and r["supports"]["sim"]["supported"]
    assert r["supports"]["export"]["supported"] is False
    assert r["params_of_interest"]["CA_ROTOR_COUNT"] == 4 and r["params_of_interest"]["CA_ROTOR3_KM"] == -0.05


def fit_capable_log(rate_hz: float = 100.0, flight_s: float = 30.0) -> FlightLog:
    """A synthetic hover log at a logging rate that supports a fit, with SIH-like PX4 parameters."""
    t = np.arange(0.0, flight_s + 4.0, 1.0 / rate_hz)
    air = (t > 2.0) & (t < flight_s + 2.0)
    h = np.where(air, 1.5, 0.0)
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    cmd = np.where(air, 0.5, 0.05)[:, None] * np.ones((1, 4))
    sig = {
        S.POSITION_NED: Signal.make(S.POSITION_NED, t, np.column_stack([0 * t, 0 * t, -h]), "sim"),
        S.VELOCITY_NED: Signal.make(S.VELOCITY_NED, t, np.zeros((t.size, 3)), "sim"),
        S.ATTITUDE_Q: Signal.make(S.ATTITUDE_Q, t, q, "sim"),
        S.ANGULAR_VELOCITY: Signal.make(S.ANGULAR_VELOCITY, t, np.zeros((t.size, 3)), "sim"),
        S.MOTOR_OUTPUT: Signal.make(S.MOTOR_OUTPUT, t, cmd, "sim"),
        S.ARMED: Signal.make(S.ARMED, [0.0, t[-1]], [1.0, 1.0], "sim"),
        S.BATTERY_VOLTAGE: Signal.make(S.BATTERY_VOLTAGE, t, 16.8 - 0.01 * t, "sim"),
    }
    from px4mix.vehicle import _sih_quadx_params

    meta = LogMetadata(path="/somewhere/sim.ulg", source_format="ulog", autopilot="px4",
                       vehicle_type="multicopter", rotor_count=4, params=_sih_quadx_params())
    log = FlightLog(sig, meta)
    log.segments = segment_flight(log)
    return log


def test_a_fast_long_flight_supports_everything():
    r = inspect_log(fit_capable_log())
    assert r["in_air_source"] == "inferred" and r["in_air_s"] == pytest.approx(30.0, abs=0.02)
    assert all(s["supported"] for s in r["supports"].values()), r["supports"]
    assert r["warnings"] == []
    assert r["battery"]["v_start"] == 16.8 and r["battery"]["v_end"] == pytest.approx(16.46, abs=1e-3)
    assert r["file"] == "sim.ulg"


def test_too_short_or_too_slow_flights_say_why():
    r = inspect_log(fit_capable_log(flight_s=8.0))
    assert r["supports"]["fit"]["missing"] == ["8.0 s of multicopter flight, need >= 10 s"]
    assert r["supports"]["gap"]["missing"] == ["only 6.0 s usable in the air (8.0 s in the air before trimming "
                                               "takeoff/landing transients); need >= 8 s"]
    assert inspect_log(fit_capable_log(flight_s=10.5))["supports"]["gap"]["supported"]
    r = inspect_log(fit_capable_log(rate_hz=12.5))
    assert r["supports"]["fit"]["missing"] == ["motor commands at 12 Hz, need >= 20 Hz"]
    assert any(w.startswith("motor outputs logged at 12 Hz: too sparse") for w in r["warnings"])


def test_vtol_fixed_wing_time_does_not_count_as_multicopter_flight():
    log = fit_capable_log(flight_s=14.0)
    log.meta.vehicle_type = "vtol"
    log.segments.fixed_wing = [(4.0, 10.0)]
    r = inspect_log(log)
    assert r["fixed_wing_s"] == 6.0
    assert r["supports"]["fit"]["missing"] == ["8.0 s of multicopter flight, need >= 10 s"]
    assert "VTOL flew 6.0 s as a fixed wing: those intervals are not multicopter data" in r["warnings"]


def test_non_px4_log_cannot_describe_the_vehicle():
    log = fit_capable_log()
    log.meta.autopilot, log.meta.params = "ardupilot", {"MOT_THST_EXPO": 0.65}
    r = inspect_log(log)
    assert r["supports"]["sim"]["missing"] == ["no PX4 parameters to describe the vehicle (give a vehicle file "
                                               "or preset instead)"]
    assert r["params_of_interest"] == {"MOT_THST_EXPO": 0.65}


def test_human_summary():
    text = format_inspect(inspect_log(fit_capable_log()))
    lines = text.splitlines()
    assert lines[0] == "sim.ulg: ulog log, px4"
    assert "  vehicle    multicopter, 4 rotors, hardware unknown" in lines
    assert any(line.startswith("    flight   ") and "(30.0 s)" in line for line in lines)
    assert "  battery    16.80 -> 16.46 V (range 16.46-16.80 V)" in lines
    assert "  fit        yes" in lines


def test_require_support_is_a_one_line_error_naming_the_file():
    from px4mix.errors import ConfigError, InsufficientDataError
    from px4mix.logs.inspect import require_support

    log = fit_capable_log(flight_s=8.0)
    with pytest.raises(InsufficientDataError, match=r"^/somewhere/sim\.ulg: cannot serve 'fit': 8\.0 s of multicopter "
                                                    r"flight, need >= 10 s$"):
        require_support(log, "fit")
    require_support(fit_capable_log(flight_s=10.5), "gap")  # 8 s usable after the takeoff/landing guards
    with pytest.raises(ConfigError, match="unknown command 'fly'"):
        require_support(log, "fly")


def test_multicopter_mask_excludes_fixed_wing_time():
    log = fit_capable_log(flight_s=14.0)
    log.segments.fixed_wing = [(4.0, 10.0)]
    t = np.array([1.0, 3.0, 5.0, 11.0, 17.0])
    assert log.segments.in_air_mask(t).tolist() == [False, True, True, True, False]
    assert log.segments.multicopter_in_air_mask(t).tolist() == [False, True, False, True, False]
