"""gap keeps only what its selection reads again (issue 10: a cold `px4mix gap` paid ~0.3 s of page faults for
~220 MB of candidates): raw regressors are released once low-passed and remade on demand, timing offsets are made
on demand and their low-passed copies kept only near the profile's best, and candidates are reduced one effect at
a time. The remade arrays must be the very ones released."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from px4mix.gap.diagnose import fitted_nominal
from px4mix.gap.effects import EffectName, build_candidates, iter_candidates
from px4mix.gap.select import KEEP_AROUND_BEST, GridOffsets, prepare_stats
from px4mix.gap.synthetic import synthetic_flight


@pytest.fixture(scope="module")
def lagged():
    flog = synthetic_flight([("motor_lag", {"tau_s": 0.09}), ("com_offset", {"x": 0.02})], seed=5,
                            duration_s=40.0, rate_hz=250.0)
    _, model, data, _, _ = fitted_nominal(flog)
    return model, data


def test_released_regressors_are_remade_bit_identical(lagged):
    model, data = lagged
    cands, _ = build_candidates(data, model, {})
    kept = {(n, i): c.X.copy() for n, cl in cands.items() for i, c in enumerate(cl) if c.n_linear}
    prep = prepare_stats(data, cands)
    assert kept and all(prep.cands[n][i].X is None for n, i in kept)  # released after low-passing
    for (n, i), X in kept.items():
        assert np.array_equal(prep.cands[n][i].columns(), X), n
    assert prep.cands[EffectName.WIND][0].X is not None  # remade once, then kept


def test_timing_offsets_made_on_demand_match_the_thrust_they_stand_for(lagged):
    model, data = lagged
    prep = prepare_stats(data, iter_candidates(data, model, {}))
    lag = prep.filtered[EffectName.MOTOR_LAG]
    assert isinstance(lag, GridOffsets) and len(lag.stored()) <= 2 * KEEP_AROUND_BEST + 1 < len(lag)
    rows, w, J = prep.rows, 1.0 / data.noise_sigma, model.thrust_jacobian
    base = data.thrust_nom_n @ J.T
    commands = [data.u] if data.u_unaligned is None else [data.u, data.u_unaligned]
    for i, c in enumerate(prep.cands[EffectName.MOTOR_LAG]):
        tau = c.fixed["tau_s"]
        raw = c.offset
        # one of the variants (commands x lag on thrust or on speed), as the offset once was built
        variants = [model.rotor_thrust_n(u, data.dt_s, tau, lag_on_speed=sp) @ J.T - base
                    for u in commands for sp in (False, True)]
        assert min(np.max(np.abs(raw - v)) for v in variants) < 1e-9 * np.max(np.abs(base))
        of = lag[i][1]  # kept or remade: low-passed, usable rows, noise-weighted
        assert np.allclose(of, data.lowpass(raw)[rows] * w, rtol=1e-9, atol=1e-9 * np.max(np.abs(of)))
        assert c.scored_offset is None  # handed over, not kept twice


def test_one_effect_at_a_time_peaks_well_below_keeping_everything(lagged):
    model, data = lagged
    cands, _ = build_candidates(data, model, {})
    everything = sum(c.X.nbytes + (c.offset.nbytes if c.offset_of else 0) for cl in cands.values() for c in cl)
    del cands
    tracemalloc.start()
    try:
        prep = prepare_stats(data, iter_candidates(data, model, {}))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    kept = sum((xf.nbytes if xf is not None else 0) + (of.nbytes if of is not None else 0)
               for fl in prep.filtered.values() for xf, of in (fl.stored() if isinstance(fl, GridOffsets) else fl))
    # before: every raw regressor and offset plus its low-passed copy were alive at once (peak >= everything + kept);
    # now what is kept plus one effect's raw arrays and the filter's temporaries
    assert peak < kept + 0.35 * everything
