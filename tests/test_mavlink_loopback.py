"""loopback-test end to end: an exported model (exact sqrt baseline for quad500) flown three times over MAVLink."""

from __future__ import annotations

import json

import numpy as np
import pytest

from px4mix import cli
from px4mix.export.exporter import export_model
from px4mix.mavlink.loopback import Tolerances, run_loopback
from px4mix.mavlink.loopback_mission import LoopbackMission, load_mission
from px4mix.mavlink.modes import MixerKind
from px4mix.models.artifact import MixerArtifact
from px4mix.sim.effects import parse_effects
from px4mix.vehicle import preset
from test_mavlink_support import exact_baseline_artifact

TINY = LoopbackMission(takeoff_alt_m=1.5, ge_height_m=0.3, ge_hold_s=1.0, waypoints_m=((3.0, 0.0),), speed_mps=3.0,
                       pause_s=0.3, att_step_deg=8.0, att_step_s=0.6, settle_s=0.6, timeout_s=60.0)


def _export(art, out):
    """Export with calibration wrenches around hover (mean +- 3 std of the model's normalisation)."""
    rng = np.random.default_rng(0)
    nm = art.meta["normalisation"]
    u = np.asarray(nm["wrench_mean"]) + np.asarray(nm["wrench_std"]) * np.clip(rng.standard_normal((4000, 4)), -3, 3)
    export_model(art, out, onnx=False, calibration=(u, np.zeros((len(u), 0))))


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mavlink_export") / "exp"
    _export(exact_baseline_artifact(preset("quad500")), out)
    return out


@pytest.mark.slow
def test_loopback_three_runs_pass_and_c_matches_float_in_the_loop(export_dir, tmp_path):
    rep = run_loopback(export_dir, mission=TINY, effects=parse_effects("ground_effect"), out_dir=tmp_path)
    assert rep.vehicle == "quad500"  # taken from the model's metadata
    by = {r.kind: r for r in rep.runs}
    assert set(by) == {"px4", "model", "c"} and all(r.completed for r in rep.runs), [r.failure for r in rep.runs]
    assert rep.passed, rep.checks
    # the exact baseline realises PX4's allocation: same tracking as PX4's mixer to the centimetre
    assert abs(by["model"].waypoint_rms_m - by["px4"].waypoint_rms_m) < 0.01
    assert 0.0 < by["px4"].waypoint_rms_m < 0.5 and by["px4"].attitude_rms_deg < 1.5
    # the fixed-point C kernel differs from the float model by quantisation only
    assert 0.0 < by["c"].c_vs_float_max < 2e-3
    assert rep.float_vs_c_telemetry_rms_us is not None and rep.float_vs_c_telemetry_rms_us < 2.0
    saved = json.loads((tmp_path / "loopback_report.json").read_text())
    assert saved["passed"] is True and len(saved["runs"]) == 3
    assert (tmp_path / "loopback_c.ulg").stat().st_size > 10_000


def test_loopback_catches_a_wrong_model(export_dir, tmp_path):
    """Motors 1 and 3 swapped in the model: the float run must fail (the C run would too)."""
    art = exact_baseline_artifact(preset("quad500"))
    swap = [0, 2, 1, 3]
    bad = MixerArtifact(dict(art.meta), {k: (v[swap] if v.ndim >= 1 and v.shape[0] == 4 else v)
                                         for k, v in art.weights.items()})
    bad_dir = tmp_path / "bad_export"
    _export(bad, bad_dir)
    rep = run_loopback(bad_dir, mission=TINY, kinds=[MixerKind.MODEL])
    assert not rep.passed
    assert not rep.runs[0].completed or rep.runs[0].waypoint_rms_m > Tolerances().waypoint_rms_m


def test_loopback_cli_exit_codes(export_dir, tmp_path):
    assert cli.main(["loopback-test", str(tmp_path / "nothing")]) == 3  # InputFileError
    mission = tmp_path / "m.toml"
    mission.write_text("no_such_field = 1\n")
    assert cli.main(["loopback-test", str(export_dir), "--mission", str(mission)]) == 6  # ConfigError


def test_mission_files(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("speed_mps = 2.5\nwaypoints_m = [[1, 2], [3, 4]]\n")
    m = load_mission(str(p))
    assert m.speed_mps == 2.5 and m.waypoints_m == ((1.0, 2.0), (3.0, 4.0)) and m.takeoff_alt_m == 2.5
    assert load_mission("short").ge_hold_s < load_mission("standard").ge_hold_s


@pytest.mark.parametrize("kind", ["model", "c"])
def test_serve_session_loads_the_exported_mixer(export_dir, kind):
    """`px4mix serve --mixer model DIR | c EXPORT_DIR` puts the artifact / the C kernel in the mixer slot."""
    from px4mix.mavlink.server import LinkConfig, SessionOptions, serve_session
    from test_mavlink_support import free_udp_port

    path = export_dir / "model" if kind == "model" else export_dir
    lines = []
    rep = serve_session(SessionOptions(vehicle="quad500", mixer=(kind, str(path)), realtime=False, speed=0,
                                       duration_s=0.2, links=LinkConfig(api_port=free_udp_port(), gcs_port=0,
                                                                        api_local_port=0)),
                        announce=lines.append)
    assert rep.clock.ticks == 50
    assert f"mixer {'model:exact_baseline' if kind == 'model' else 'c:px4mix_mixer'}" in lines[0]


def test_exported_c_mixer_flies_a_pymavlink_takeoff(export_dir):
    """The C kernel in the loop: arm + NAV_TAKEOFF over UDP, the vehicle climbs to MIS_TAKEOFF_ALT and hovers."""
    import math
    import time

    from pymavlink import mavutil

    from px4mix.export.ctypes_mixer import CMixer
    from test_mavlink_support import served_vehicle

    with served_vehicle(speed=4.0, vehicle_name="quad500", mixer=CMixer(export_dir), mixer_kind=MixerKind.C) as (port, h):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
        assert conn.wait_heartbeat(timeout=10) is not None
        conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        conn.mav.command_long_send(1, 1, 22, 0, *([math.nan] * 7))
        t_end, rel = time.monotonic() + 15, None
        while time.monotonic() < t_end:
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
            if m is not None and abs(m.relative_alt - 2500) < 100:
                rel = m.relative_alt
                break
        conn.close()
        assert rel is not None, "did not reach 2.5 m on the C mixer"
        assert h["backend"].mixer_name == "c:px4mix_mixer"
        assert np.all((h["backend"].esc_cmd > 0.3) & (h["backend"].esc_cmd < 0.8))


def test_shadow_separates_quantisation_from_input_saturation(export_dir):
    """Outside the calibrated box the kernel saturates by design: the in-loop check compares C with the float model
    on the inputs the kernel saw, and reports the raw difference and the saturated fraction separately."""
    from px4mix.export.ctypes_mixer import CMixer
    from px4mix.mavlink.loopback import ShadowMixer
    from px4mix.mixing import MixerState
    from px4mix.models.artifact import load_artifact

    cm = CMixer(export_dir)
    shadow = ShadowMixer(cm, load_artifact(export_dir / "model"))
    hover = 2.0 * 9.80665
    inside = np.array([hover, 0.0, 0.0, 0.0])
    outside = np.array([hover, 1.5 * cm.input_hi[1], 0.0, 0.0])  # roll moment beyond the calibrated range
    assert cm.input_lo[0] < hover < cm.input_hi[0]
    shadow.mix(inside, MixerState())
    shadow.mix(outside, MixerState())
    assert shadow.saturated == 1
    same_inputs = np.abs(np.concatenate(shadow.diffs))
    raw = np.abs(np.concatenate(shadow.raw_diffs))
    assert same_inputs.max() < 2e-3  # quantisation only
    assert raw[4:].max() > 10 * same_inputs.max()  # the saturated cycle differs from the unsaturated float model
