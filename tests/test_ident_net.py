"""The study's NARX net (5 tanh units, 1 input lag, 3 output lags) trained for free run (px4mix/ident/net.py).

The plant is an independent fine-step simulation of a continuous rate plant under a P feedback (closed-loop data,
an integrator: the case where a net trained only one step ahead drifts in free run), not px4mix's simulator.
"""

import numpy as np
import pytest

from px4mix.ident.data import Block
from px4mix.ident.linear import candidate_delays, evaluate
from px4mix.ident.net import NetNarx, NetTraining, _lbfgs, select_input_lag
from tests.test_ident import _continuous_rate_plant


def test_hand_written_gradients_match_finite_differences():
    rng = np.random.default_rng(0)
    net = NetNarx(ny=3, nk=1)
    x = net._init_random(rng)
    losses = [net._multi_step_loss(rng.normal(size=(6, 3)), rng.normal(size=(6, 15)), rng.normal(size=(6, 15))),
              net._one_step_loss(rng.normal(size=(40, 4)), rng.normal(size=40))]
    for f in losses:
        _, g = f(x)
        num = np.array([(f(x + e)[0] - f(x - e)[0]) / 2e-6 for e in np.eye(x.size) * 1e-6])
        np.testing.assert_allclose(g, num, atol=1e-7)


def test_lbfgs_minimises_the_rosenbrock_function():
    def f(x):
        v = 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2
        return v, np.array([-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)])

    x, v = _lbfgs(f, np.array([-1.2, 1.0]), 200)
    assert v < 1e-10 and x == pytest.approx([1.0, 1.0], abs=1e-4)


@pytest.fixture(scope="module")
def closed_loop_blocks():
    rng = np.random.default_rng(7)
    u, y = _continuous_rate_plant(rng, K=60.0, tau=0.04, delay=0.03, d0=0.01, T=0.02, n=4500, sub=20, noise=0.002)
    blocks = [Block(0, 0.0, u[i:i + 500], y[i:i + 500]) for i in range(0, 4500, 500)]
    for b, role in zip(blocks, ["train", "val", "test", "train", "train"] * 2):
        b.role = role
    return [b for b in blocks if b.role == "train"], [b for b in blocks if b.role == "val"], \
        [b for b in blocks if b.role == "test"]


def test_free_run_training_fixes_the_drift_of_a_one_step_net(closed_loop_blocks):
    train, val, test = closed_loop_blocks
    nk, table = select_input_lag(train, val, 3, candidate_delays(50.0), 0.02)
    assert len(table) == len(candidate_delays(50.0)) and nk == max(table, key=lambda r: r["val_free_run"])["nk"]
    one_step_only = NetTraining(restarts=1, refine=0, linear_init=False)
    old = NetNarx(ny=3, nk=nk, rate_hz=50.0, training=one_step_only).fit(train)  # the previous session's training
    new = NetNarx(ny=3, nk=nk, rate_hz=50.0).fit(train, val)
    e_old, e_new = evaluate(old, test), evaluate(new, test)
    assert e_new["one_step"] > 95
    assert e_new["free_run"] > 80, e_new
    assert e_new["free_run"] > e_old["free_run"] + 10, (e_old, e_new)
    sel = new.selection
    assert sel["chosen"]["stage"] in {h["stage"] for h in sel["history"]}
    assert sel["val_free_run"] == pytest.approx(max(h["val_free_run"] for h in sel["history"]))
    # the net is the study's: 5 tanh units on 3 output lags and 1 input lag (26 parameters)
    assert new.params["W1"].shape == (5, 4) and new.params["w2"].shape == (5,)
