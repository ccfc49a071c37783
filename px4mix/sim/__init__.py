"""Quadcopter (multirotor) simulator: 6-DOF physics with switchable effects, PX4-like control, PX4 allocation,
scenarios, and recording to FlightLog / ULog / tlog. Entry points: ``simulate``, ``simulate_batch``,
``load_scenario``, ``parse_effects``, ``Px4Mixer``."""

from px4mix.sim.effects import Effect, EffectName, Schedule, all_effects, make_effect, parse_effects
from px4mix.sim.mixer_px4 import Px4Mixer
from px4mix.sim.scenario import Scenario, bundled_scenarios, load_scenario, scenario_from_dict
from px4mix.sim.simulator import SimResult, simulate, simulate_batch

__all__ = ["Effect", "EffectName", "Schedule", "all_effects", "make_effect", "parse_effects", "Px4Mixer", "Scenario",
           "bundled_scenarios", "load_scenario", "scenario_from_dict", "SimResult", "simulate", "simulate_batch"]
