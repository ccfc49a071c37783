"""Quadcopter (multirotor) simulator: 6-DOF physics with switchable effects, PX4-like control, PX4 allocation,
scenarios, and recording to FlightLog / ULog / tlog. Entry points: ``simulate``, ``simulate_batch``,
``load_scenario``, ``parse_effects``, ``Px4Mixer``.

The names below load on first use (PEP 562), so that `gap` and `inspect`, which need only px4mix.sim.motors and
the effect formulas, do not import the whole simulator at start-up (issue 10)."""

from importlib import import_module

_HOME = {
    "Effect": "effects", "EffectName": "effects", "Schedule": "effects", "all_effects": "effects",
    "make_effect": "effects", "parse_effects": "effects", "Px4Mixer": "mixer_px4", "Scenario": "scenario",
    "bundled_scenarios": "scenario", "load_scenario": "scenario", "scenario_from_dict": "scenario",
    "SimResult": "simulator", "simulate": "simulator", "simulate_batch": "simulator",
}
__all__ = list(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'px4mix.sim' has no attribute {name!r}")
    value = getattr(import_module(f"px4mix.sim.{_HOME[name]}"), name)
    globals()[name] = value
    return value
