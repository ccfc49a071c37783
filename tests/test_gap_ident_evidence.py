"""gap --ident-evidence: ident's rate-plant delay and motor lag beside gap's timing verdicts (issue 16, item 4)."""

import json

import pytest

from conftest import simulate_rate_chirps
from px4mix.cli import main
from px4mix.gap.ident_evidence import _ident_status, summary_lines


@pytest.fixture(scope="module")
def delayed_flight(tmp_path_factory):
    """A px4mix flight with roll/pitch chirps (which excite the rate plant) and a 20 ms actuator delay."""
    path = tmp_path_factory.mktemp("gap_ident") / "flight.ulg"
    simulate_rate_chirps(path, "actuator_delay:delay_s=0.02")
    return path


def test_the_dynamics_agree_with_a_delay_gap_names(delayed_flight, tmp_path, capsys):
    out = tmp_path / "gap.json"
    assert main(["gap", str(delayed_flight), "--boot", "50", "--ident-evidence", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["verdict"]["effect"] == "actuator_delay"
    ev = r["ident_evidence"]
    assert ev["nominal_delay_s"] == r["nominal"]["timing_alignment_s"]
    delay = ev["effects"]["actuator_delay"]
    assert delay == {**delay, "gap_names_it": True, "ident": "shows_it", "agreement": "agrees"}
    for ax in ("roll", "pitch"):  # 20 ms less half a 1 kHz step, as logged; the excess is over gap's alignment
        lo, hi = delay["per_axis"][ax]["excess_ci95"]
        assert lo <= 0.0195 - ev["nominal_delay_s"] <= hi
    lag = ev["effects"]["motor_lag"]
    assert (lag["gap_names_it"], lag["ident"], lag["agreement"]) == (False, "shows_none", "agrees")
    text = capsys.readouterr().out
    assert "actuator_delay: gap names it; the dynamics show it: agrees" in text


def _axis(delay, tau, lag):
    return {"actuator_delay": {"verdict": delay}, "motor_lag": {"verdict": tau}, "lag": {"verdict": lag}}


def test_status_falls_back_to_the_total_lag_and_says_so():
    both = {"roll": _axis("consistent", "more", "more"), "pitch": _axis("cannot_tell", "consistent", "more")}
    assert _ident_status(both, "motor_lag") == ("shows_it", "motor_lag")
    assert _ident_status(both, "actuator_delay") == ("shows_none", "actuator_delay")
    faster = {"roll": _axis("less", "less", "less")}  # a faster motor is a motor_lag too; a negative delay is not
    assert _ident_status(faster, "motor_lag") == ("shows_it", "motor_lag")
    assert _ident_status(faster, "actuator_delay") == ("shows_none", "actuator_delay")
    unsplit = {"roll": _axis("cannot_tell", "cannot_tell", "more")}
    assert _ident_status(unsplit, "actuator_delay") == ("shows_it", "lag")
    blind = {"roll": _axis("cannot_tell", "cannot_tell", "cannot_tell")}
    assert _ident_status(blind, "motor_lag") == ("cannot_tell", "lag")
    lines = summary_lines({"nominal_delay_s": 0.004, "nominal_tau_s": 0.05, "axes": {"roll": "roll: ..."},
                           "effects": {"motor_lag": {"gap_names_it": True, "ident": "shows_none",
                                                     "decided_by": "motor_lag", "agreement": "disagrees"}}})
    assert lines[-1] == "  motor_lag: gap names it; the dynamics show none: disagrees"
