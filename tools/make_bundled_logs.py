"""Regenerate the logs bundled in logs/: small flights px4mix simulates itself (never real logs; those stay in
../shared/logs). Deterministic: the same px4mix gives the same files.

    python tools/make_bundled_logs.py [--out logs]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from px4mix.sim.recorder import write_outputs
from px4mix.sim.scenario import load_scenario
from px4mix.sim.simulator import simulate

BUNDLED = {  # file stem -> (scenario, seed, effects spec)
    "sim_hover": ("hover", 0, ""),
}


def make(out_dir: Path) -> list[Path]:
    from px4mix.sim.effects import parse_effects

    written = []
    for stem, (scenario, seed, effects) in BUNDLED.items():
        result = simulate(load_scenario(scenario), seed=seed, effects=parse_effects(effects) if effects else None)
        paths = write_outputs(result, out_dir / f"{stem}.ulg", tlog_path=out_dir / f"{stem}.tlog")
        written.extend(paths.values())
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "logs"))
    for p in make(Path(ap.parse_args().out)):
        print(p)


if __name__ == "__main__":
    main()
