"""ident's grey-box intervals (jackknife + model form + time stamps), the gyroscopic column and the gap evidence API.

The plant data come from an independent fine-step simulation of the continuous rate plant (not px4mix's simulator,
not the grey box's own discretisation) and from one px4mix simulator flight written to a ULog and read back.
"""

import math

import numpy as np
import pytest

from px4mix.ident.data import Block
from px4mix.ident.physical import fit_rate_plant, intervals

T = 0.004


def _plant(rng, K=120.0, tau=0.04, delay=0.0114, n=6000, sub=20, noise=0.003, gyro=0.0, comp=0.0):
    """Fine-step Euler simulation of omega_dot = K m + gyro s, tau m_dot = -m + u(t - delay), u held over T, under
    a P feedback on the sampled rate plus random excitation. ``s`` is an exogenous product of two other rates;
    the controller adds ``comp`` s to its setpoint (as RotorPy's SE3 does with its w x I w feed-forward), which
    makes the setpoint correlate with s. Returns (u, y, s) sampled at T."""
    h = T / sub
    m = w = 0.0
    u_log, y_log = np.zeros(n), np.zeros(n)
    exc = np.repeat(rng.normal(size=n // 25 + 1) * 0.15, 25)[:n]
    s = np.repeat(rng.normal(size=n // 40 + 1), 40)[:n]
    s = np.convolve(s, np.ones(20) / 20, mode="same") * 2.0
    meas = noise * rng.normal(size=n)
    for k in range(n):
        y_log[k] = w + meas[k]
        u_log[k] = exc[k] - 0.08 * y_log[k] + comp * s[k]
        for j in range(sub):
            i = math.floor(k + (j + 0.5) / sub - delay / T)
            ud = u_log[i] if i >= 0 else 0.0
            m += h * (ud - m) / tau
            w += h * (K * m + gyro * s[k])
    return u_log, y_log, s


def _blocks(u, y, s=None, n=1000):
    return [Block(0, 0.0, u[i:i + n], y[i:i + n], gyro=None if s is None else s[i:i + n])
            for i in range(0, u.size - n + 1, n)]


def test_gyroscopic_column_removes_the_gain_bias_of_a_feed_forward_setpoint():
    rng = np.random.default_rng(5)
    u, y, s = _plant(rng, gyro=-3.0, comp=0.025)  # the setpoint carries +comp s, the physics -3 s (K comp = 3)
    with_col = fit_rate_plant(_blocks(u, y, s), 250.0, min_delay_s=0.0)
    without = fit_rate_plant(_blocks(u, y), 250.0, min_delay_s=0.0)
    assert with_col.K == pytest.approx(120.0, rel=0.03)
    assert with_col.gyro_coupling == pytest.approx(-3.0, rel=0.1)
    assert with_col.tau_s == pytest.approx(0.04, rel=0.1)
    assert abs(without.K - 120.0) / 120.0 > 0.05  # the column is what removes it
    assert without.gyro_coupling is None


def test_intervals_add_model_form_and_time_stamp_parts_and_cover_the_truth():
    covered = {"K": 0, "tau_s": 0, "delay_s": 0, "effective_lag_s": 0}
    truth = {"K": 120.0, "tau_s": 0.04, "delay_s": 0.0114, "effective_lag_s": 0.0514}
    reps = 8
    for seed in range(reps):
        rng = np.random.default_rng(100 + seed)
        # gyro noise 0.03 rad/s: the sampling spread dominates the Euler simulation's own ~0.1 % tau bias
        u, y, _ = _plant(rng, n=5000, sub=40, noise=0.03)
        blocks = _blocks(u, y)
        gb = fit_rate_plant(blocks, 250.0, min_delay_s=0.0)
        ci = intervals(blocks, 250.0, gb, min_delay_s=0.0)
        for k in covered:
            lo, hi = ci[k]["ci95"]
            covered[k] += lo <= truth[k] <= hi
        parts = ci["delay_s"]["se_parts"]
        assert parts["time_stamp"] == pytest.approx(T / math.sqrt(12))
        assert ci["K"]["se_parts"]["time_stamp"] == 0.0
        assert ci["delay_s"]["se"] == pytest.approx(math.sqrt(sum(v ** 2 for v in parts.values())))
        # intervals stay informative: K within a few %, delay within a few ms
        assert ci["K"]["ci95"][1] - ci["K"]["ci95"][0] < 0.1 * 120.0
        assert ci["delay_s"]["ci95"][1] - ci["delay_s"]["ci95"][0] < 0.015
    for k, c in covered.items():
        assert c >= reps - 1, (k, c)  # a 95 % interval misses 1 of 8 with probability 0.28, 2 of 8 with 0.05


def test_an_unresolved_trade_off_spans_delay_plus_tau_and_the_gains_along_it():
    rng = np.random.default_rng(7)
    u, y, _ = _plant(rng, n=5000)
    blocks = _blocks(u, y)
    gb = fit_rate_plant(blocks, 250.0, min_delay_s=0.0)
    res = intervals(blocks, 250.0, gb, min_delay_s=0.0)
    unres = intervals(blocks, 250.0, gb, min_delay_s=0.0, tau_resolved=False)
    lag_hi = unres["effective_lag_s"]["ci95"][1]
    assert unres["tau_s"]["ci95"][0] == 0.0 and unres["tau_s"]["ci95"][1] >= lag_hi - 1e-12
    assert unres["delay_s"]["ci95"] == [0.0, pytest.approx(max(lag_hi, res["delay_s"]["ci95"][1]))]
    assert lag_hi > 0.0514  # the sum is still pinned down
    k_res, k_un = res["K"]["ci95"], unres["K"]["ci95"]
    assert k_un[0] <= k_res[0] and k_un[1] >= k_res[1]
    assert (k_un[1] - k_un[0]) > 2 * (k_res[1] - k_res[0])  # the gain moves along the trade-off
    assert "trade_off" in unres and "trade_off" not in res


@pytest.fixture(scope="module")
def delayed_flight(tmp_path_factory):
    """A 30 s px4mix flight with roll/pitch chirps, 30 ms motor lag and 20 ms actuator delay."""
    from conftest import simulate_rate_chirps

    path = tmp_path_factory.mktemp("evidence") / "flight.ulg"
    return path, simulate_rate_chirps(path, "motor_lag:tau_s=0.03,actuator_delay:delay_s=0.02")


def test_gap_evidence_api_calls_the_delay_and_keeps_the_lag_nominal(delayed_flight):
    from px4mix.ident.evidence import SCHEMA, Verdict, lag_verdicts, rate_plant_evidence, summary_line

    path, sc = delayed_flight
    ev = rate_plant_evidence([str(path)], axes=("roll", "pitch"))
    assert ev["schema"] == SCHEMA and ev["closed_loop"] is True
    truth_delay = 0.02 - 0.5 / sc.physics.rate_hz  # as logged (tests/test_ident.py: _logged_delay_truth)
    for ax in ("roll", "pitch"):
        a = ev["axes"][ax]
        assert a["can_tell"]["delay_vs_tau"] and not a["reasons"]
        lo, hi = a["delay_s"]["ci95"]
        assert lo <= truth_delay <= hi and hi - lo < 0.012
        lo, hi = a["tau_s"]["ci95"]
        assert lo <= 0.03 <= hi
        assert a["inertia_kgm2"]["ci95"][0] <= sc.vehicle.inertia_kgm2[("roll", "pitch").index(ax)] \
            <= a["inertia_kgm2"]["ci95"][1]
    v = lag_verdicts(ev, nominal_tau_s=0.03, nominal_delay_s=0.0)
    for ax in ("roll", "pitch"):
        assert v[ax]["actuator_delay"]["verdict"] == Verdict.MORE.value
        assert v[ax]["actuator_delay"]["excess_s"] == pytest.approx(truth_delay, abs=0.003)
        assert v[ax]["motor_lag"]["verdict"] == Verdict.CONSISTENT.value
        assert v[ax]["lag"]["verdict"] == Verdict.MORE.value
    assert lag_verdicts(ev, nominal_tau_s=0.03, nominal_delay_s=truth_delay)["roll"]["actuator_delay"]["verdict"] \
        == Verdict.CONSISTENT.value
    assert "delay" in summary_line(ev, "roll") and "ms" in summary_line(ev, "roll")


def test_gap_evidence_says_when_the_data_cannot_tell():
    from px4mix.ident.evidence import Verdict, _axis_evidence, lag_verdicts

    phys = {"delay_s": 0.01, "tau_s": 0.03, "effective_lag_s": 0.04, "K": 50.0, "inertia_kgm2": 0.02,
            "input_offset": 0.0, "resolved": {"tau_s": True, "delay_s": True, "K": True},
            "intervals": {k: {"ci95": [v * 0.5, v * 1.5]} for k, v in
                          (("delay_s", 0.01), ("tau_s", 0.03), ("effective_lag_s", 0.04), ("K", 50.0),
                           ("inertia_kgm2", 0.02), ("offset", 0.001))}}
    low = _axis_evidence(phys, 48.0)  # PX4's default logging profile: 48 Hz rates
    assert not low["can_tell"]["delay_s"] and not low["can_tell"]["tau_s"] and low["can_tell"]["effective_lag_s"]
    assert any("rate too low" in r for r in low["reasons"])
    v = lag_verdicts({"axes": {"roll": low}}, nominal_tau_s=0.005)["roll"]
    assert v["actuator_delay"]["verdict"] == v["motor_lag"]["verdict"] == Verdict.CANNOT_TELL.value
    assert v["lag"]["verdict"] == Verdict.MORE.value  # 0.04 [0.02, 0.06] > 0.005
    bound = _axis_evidence({**phys, "resolved": {"tau_s": False, "delay_s": True, "K": True}}, 250.0)
    assert not bound["can_tell"]["delay_vs_tau"] and any("not split" in r for r in bound["reasons"])
    err = lag_verdicts({"axes": {"yaw": {"error": "only 2 s of data"}}}, 0.03)["yaw"]
    assert {x["verdict"] for x in err.values()} == {Verdict.CANNOT_TELL.value}


def test_against_evidence_carries_intervals_and_what_it_cannot_tell():
    from px4mix.ident.against import compare_physical, summary_lines

    def side(delay, delay_ok=True):
        return {"physical": {"K": 50.0, "tau_s": 0.03, "delay_s": delay, "input_offset": 0.0,
                             "resolved": {"tau_s": True, "delay_s": delay_ok, "K": True},
                             "intervals": {"K": {"ci95": [48.0, 52.0], "half_width": 2.0},
                                           "tau_s": {"ci95": [0.028, 0.032], "half_width": 0.002},
                                           "delay_s": {"ci95": [delay - 0.002, delay + 0.002], "half_width": 0.002},
                                           "offset": {"ci95": [-0.001, 0.001], "half_width": 0.001}}}}

    cmp = compare_physical({"roll": side(0.02), "pitch": side(0.02, delay_ok=False)},
                           {"roll": side(0.004), "pitch": side(0.004)})
    ev = cmp["gap_evidence"]
    assert [(e["axis"], e["parameter"]) for e in ev] == [("roll", "delay_s")]
    assert ev[0]["diff"] == pytest.approx(0.016)
    h = 0.002 * math.sqrt(2)  # each side's half-width in quadrature
    assert ev[0]["diff_ci95"] == [pytest.approx(0.016 - h), pytest.approx(0.016 + h)]
    assert ev[0]["real_ci95"] == [pytest.approx(0.018), pytest.approx(0.022)] and "actuator_delay" in ev[0]["effects"]
    assert cmp["cannot_tell"] == [{"axis": "pitch", "parameter": "delay_s", "effects": ["actuator_delay"],
                                   "why": "not resolved on the real side"}]
    assert any(line.startswith("   cannot tell: pitch delay_s") for line in summary_lines({**cmp, "sim_source": "x"}))
