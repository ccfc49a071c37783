"""One rule for whether a log's SIH_* parameters describe the vehicle (px4mix.sih): fit's VehicleDescription.stated /
drag_stated and gap's classify_physics answer alike on every kind of log, including those where they disagreed
before the rule was shared: px4mix.sim's ULog and tlog (fit: SIH_MASS / SIH_T_MAX at PX4's defaults "not stated",
though the simulator flew exactly them; gap: the tlog's SIH_KDV applied, though px4mix.sim has no SIH drag), PX4's
SITL SIH airframes (fit: defaults and drag not stated) and a real vehicle's SIH_* at float32 defaults (fit: SIH_T_TAU
0.0500000007 != 0.05 "stated")."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from px4mix.gap.nominal import classify_physics
from px4mix.logs import read_log
from px4mix.sih import SIH_DEFAULTS, PhysicsSource, sih_describes
from px4mix.vehicle import vehicle_from_params

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "logs" / "px4" / "quadrotor_local.ulg"
KEYS = ("SIH_MASS", "SIH_T_MAX", "SIH_T_TAU", "SIH_IXX", "SIH_KDV", "SIH_KDW")
F32 = {k: float(np.float32(v)) for k, v in SIH_DEFAULTS.items()}  # as PX4 logs them


def answers(params, hardware=None, source_format=None, version=None):
    """(gap's kind, fit's stated keys, fit's drag-stated keys) for one log's parameters."""
    kind, _ = classify_physics(params, hardware, source_format, version)
    v = vehicle_from_params(params, name="x", origin="log x.ulg")
    return (kind, {k for k in KEYS if v.stated(k)}, {k for k in ("SIH_KDV", "SIH_KDW") if v.drag_stated(k)})


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """A 6-s px4mix.sim flight of preset quad500 (mass 2 kg, SIH_KDV 0.2 that px4mix.sim does not apply) and of
    sih_quadx (every SIH_* at PX4's default), each as the ULog and the tlog `px4mix sim` writes."""
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import load_scenario
    from px4mix.sim.simulator import simulate

    d = tmp_path_factory.mktemp("sih")
    out = {}
    for name, scen in (("quad500", "dmpc_faults"), ("sih_quadx", "hover")):
        res = simulate(load_scenario(scen).with_duration(6.0), effects=[], seed=1)
        write_outputs(res, d / f"{name}.ulg", tlog_path=d / f"{name}.tlog")
        out[name] = {ext: read_log(d / f"{name}.{ext}").meta for ext in ("ulg", "tlog")}
    return out


def test_px4mix_sim_ulog_and_tlog_get_the_same_answer_from_gap_and_fit(sim_logs):
    for name, metas in sim_logs.items():
        got = {ext: answers(dict(m.params), m.hardware, m.source_format, m.autopilot_version)
               for ext, m in metas.items()}
        # the ULog names px4mix.sim in its header, the tlog does not (no SYS_AUTOSTART either): the same answer
        assert got["ulg"] == got["tlog"], (name, got)
        kind, stated, drag = got["tlog"]
        assert kind == PhysicsSource.PX4MIX_SIM, name
        # the simulator flew the logged mass and thrust, defaults or not; its plant has no SIH_KDV/KDW drag
        assert stated == {"SIH_MASS", "SIH_T_MAX", "SIH_T_TAU", "SIH_IXX"} and drag == set(), (name, stated, drag)
    v = vehicle_from_params(dict(sim_logs["sih_quadx"]["tlog"].params), name="x", origin="log x.tlog")
    assert v.mass_kg == 1.0 and v.stated("SIH_MASS")  # PX4's default value, and still the simulated vehicle's


def test_gaps_nominal_model_of_a_px4mix_sim_tlog_has_no_sih_drag(sim_logs):
    """Before the shared rule gap put a px4mix.sim tlog's logged SIH_KDV (0.1 N/(m/s) for sih_quadx, 0.2 for quad500)
    into its nominal model, though px4mix.sim applies none: on a 3-minute sih_quadx flight with rotor drag
    c = 0.00015 (0.150 N/(m/s) at the hubs) gap found 0.114 on the tlog, 0.149 on the ULog; with the rule 0.149 on
    both (session 6's report)."""
    from px4mix.gap.diagnose import nominal_model

    for name, metas in sim_logs.items():
        for ext, meta in metas.items():
            model, missing, _ = nominal_model(read_log(meta.path))
            assert model.physics == PhysicsSource.PX4MIX_SIM, (name, ext)
            assert model.drag_linear_n_per_mps == 0.0 and model.drag_angular_nm_per_radps == 0.0, (name, ext)
            assert "drag" not in missing and model.mass_kg == {"quad500": 2.0, "sih_quadx": 1.0}[name]


def test_a_real_vehicles_float32_sih_defaults_describe_nothing():
    """quadrotor_local.ulg (a PX4 v1.16 FMU-v6C, SYS_AUTOSTART 4001) with SIH_* as PX4 logs its defaults: float32
    0.05 is 0.0500000007, which the old exact comparison took for a stated SIH_T_TAU (and SIH_IXX, SIH_KDV...)."""
    if not REAL.exists():
        pytest.skip("../shared/logs not present")
    params = dict(read_log(REAL).meta.params) | F32
    assert F32["SIH_T_TAU"] != 0.05
    kind, stated, drag = answers(params, "PX4_FMU_V6C", "ulog", "v1.16.1")
    assert kind == PhysicsSource.REAL_VEHICLE and stated == set() and drag == set()
    # one changed SIH_* on a PX4 parameter set is an SIH set-up: then every SIH_* is the simulated vehicle
    kind, stated, drag = answers(params | {"SIH_MASS": 1.6}, "PX4_FMU_V6C", "ulog", "v1.16.1")
    assert kind == PhysicsSource.PX4_SIH and stated == set(KEYS) and drag == {"SIH_KDV", "SIH_KDW"}


def test_sitl_sih_airframe_states_every_sih_parameter_drag_included():
    params = F32 | {"SYS_AUTOSTART": 10040, "SYS_HITL": 0, "MAV_TYPE": 2}
    kind, stated, drag = answers(params, "PX4_SITL", "ulog", "v1.15.0")
    assert kind == PhysicsSource.PX4_SIH and stated == set(KEYS) and drag == {"SIH_KDV", "SIH_KDW"}


def test_stated_and_drag_stated_follow_classify_physics_on_every_combination():
    """No second rule: over SYS_HITL x SYS_AUTOSTART x SIH_* values, fit's answer per key is the rule's."""
    hitl = (None, 0, 1, 2)
    autostart = (None, 4001, 1100, 10040)
    values = ({}, F32, F32 | {"SIH_MASS": 1.6}, {"SIH_T_MAX": 7.0})
    n_kinds = set()
    for h, a, vals in itertools.product(hitl, autostart, values):
        params = dict(vals) | {k: v for k, v in (("SYS_HITL", h), ("SYS_AUTOSTART", a)) if v is not None}
        kind, stated, drag = answers(params)
        n_kinds.add(kind)
        assert stated == {k for k in KEYS if k in params and sih_describes(kind, k)}, (params, kind)
        assert drag == ({k for k in ("SIH_KDV", "SIH_KDW") if k in params} if kind == PhysicsSource.PX4_SIH
                        else set()), (params, kind)
    assert n_kinds == {PhysicsSource.PX4_SIH, PhysicsSource.PX4MIX_SIM, PhysicsSource.REAL_VEHICLE}


def test_a_vehicle_file_still_wins_over_the_log():
    """Given in a .toml/.params or an override: stated whatever the log's kind (a real vehicle's mass, say)."""
    base = vehicle_from_params(F32 | {"SYS_AUTOSTART": 4001}, name="x", origin="log x.ulg")
    assert not base.stated("SIH_MASS") and not base.drag_stated("SIH_KDV")
    given = base.with_params(SIH_MASS=1.0, SIH_KDV=0.1)
    assert given.stated("SIH_MASS") and given.drag_stated("SIH_KDV")
    toml = vehicle_from_params({"SIH_MASS": 1.0}, name="x", origin="heavy.toml")
    assert toml.stated("SIH_MASS") and not toml.stated("SIH_T_MAX")  # a default the file does not give
