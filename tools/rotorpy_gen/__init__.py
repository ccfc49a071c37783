"""RotorPy -> PX4 ULog flight generator (validation data px4mix did not generate; not a px4mix runtime dependency).

  from tools.rotorpy_gen import FlightConfig, generate_flight
  generate_flight(FlightConfig("hover_weak", effects=({"name": "motor_weak", "params": {"motor": 2, "eta": 0.8}},)),
                  "out/hover_weak.ulg")
CLI: ``python tools/rotorpy_gen/generate.py --suite single --out DIR``. See vehicle.py (frames, parameters),
effects.py (what can be withheld), missions.py, fly.py (the loop), record.py (logging), suites.py (suites, cache).
"""

from tools.rotorpy_gen.effects import EFFECT_NAMES, FlightEffect, make_effect  # noqa: F401
from tools.rotorpy_gen.fly import FlightConfig, fly  # noqa: F401
from tools.rotorpy_gen.vehicle import NominalVehicle  # noqa: F401
