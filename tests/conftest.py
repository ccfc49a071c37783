"""Shared test fixtures and hypothesis profiles. Real logs are read from ../shared/logs (never copied into the repo).

Hypothesis profiles
- ``default`` (CI and every plain ``pytest`` run): ``derandomize=True`` seeds each property test from a hash of
  the test itself and ``database=None`` ignores locally saved failures, so every machine runs the same examples
  and a green suite stays green. Each test keeps its own ``max_examples`` budget. Bugs a fuzz run found are pinned
  as explicit tests or ``@example`` cases, which run in every profile.
- ``fuzz`` (``pytest tests/test_dataflash.py --hypothesis-profile=fuzz``, or ``HYPOTHESIS_PROFILE=fuzz``): random
  examples, at least ``FUZZ_MIN_EXAMPLES`` per test (raised over the test's own budget), failures saved in
  ``.hypothesis/`` and replayed first on the next run. For hunting bugs locally, not for CI.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_LOGS = REPO_ROOT.parent / "shared" / "logs"
FUZZ_MIN_EXAMPLES = int(os.environ.get("PX4MIX_FUZZ_EXAMPLES", "2000"))

settings.register_profile("default", derandomize=True, database=None, print_blob=True)
settings.register_profile("fuzz", derandomize=False, max_examples=FUZZ_MIN_EXAMPLES, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def pytest_collection_modifyitems(config, items):
    """Under ``fuzz``, raise every property test's explicit ``max_examples`` to the profile's (a test's
    ``@settings`` otherwise overrides the profile)."""
    if settings.get_current_profile_name() != "fuzz":
        return
    fuzz = settings.get_profile("fuzz")
    for item in items:
        test = getattr(item, "obj", None)
        own = getattr(test, "_hypothesis_internal_use_settings", None)  # hypothesis' per-test settings
        if own is not None and own.max_examples < fuzz.max_examples:
            test._hypothesis_internal_use_settings = settings(
                own, max_examples=fuzz.max_examples, derandomize=False,
                suppress_health_check=list(own.suppress_health_check) + list(fuzz.suppress_health_check))


def simulate_rate_chirps(path: Path, effects: str):
    """A ~30 s px4mix flight of roll/pitch chirps (which excite the rate plant for ident), with ``effects``
    (px4mix.sim.effects syntax), written to the ULog ``path``; returns the scenario."""
    from px4mix.sim.effects import parse_effects
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import scenario_from_dict
    from px4mix.sim.simulator import simulate

    chirps = []
    for _ in range(2):
        chirps += [{"type": "chirp", "axis": ax, "amplitude": 0.8, "f0_hz": 0.5, "f1_hz": 6.0, "duration_s": 6.0}
                   for ax in ("roll", "pitch")]
    sc = scenario_from_dict({"name": "evidence", "vehicle": "sih_quadx", "seed": 3, "mission": [
        {"type": "takeoff", "height_m": 4.0, "duration_s": 3.0}, {"type": "hover", "duration_s": 1.0}, *chirps,
        {"type": "land"}]})
    write_outputs(simulate(sc, effects=parse_effects(effects)), path)
    return sc


@pytest.fixture
def shared_logs() -> Path:
    if not SHARED_LOGS.is_dir():
        pytest.skip(f"real logs not found at {SHARED_LOGS}")
    return SHARED_LOGS
