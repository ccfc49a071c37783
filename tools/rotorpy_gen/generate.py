#!/usr/bin/env python3
"""Generate a suite of RotorPy flights as PX4 ULogs with truth sidecars (tools/rotorpy_gen).

  python tools/rotorpy_gen/generate.py --suite single --out /tmp/rp_single            # every effect x3 + 6 none
  python tools/rotorpy_gen/generate.py --suite all --duration 60 --workers 2 --out DIR
  python tools/rotorpy_gen/generate.py --suite smoke --out DIR --no-cache
Each flight: DIR/<name>.ulg (nominal PX4 parameters only) + DIR/<name>.truth.json (effects, motor = PX4 Motor N);
DIR/suite.json lists them. Flights are cached by a hash of (config, code version) in --cache.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tools.rotorpy_gen.suites import DEFAULT_CACHE, generate_suite, suite_configs  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="smoke", help="single, pairs, onset, default, all, smoke")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=60.0, help="mission length, s")
    p.add_argument("--per-effect", type=int, default=3)
    p.add_argument("--none", type=int, default=6, dest="n_none")
    p.add_argument("--effects", default="", help="comma-separated subset of effects for the single suite")
    p.add_argument("--rates", default="high", choices=["high", "default"], help="logger profile")
    p.add_argument("--workers", type=int, default=2, help="worker processes (at most 2)")
    p.add_argument("--cache", default=str(DEFAULT_CACHE))
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(message)s")
    try:
        cfgs = suite_configs(a.suite, seed=a.seed, duration_s=a.duration, per_effect=a.per_effect, n_none=a.n_none,
                             rates=a.rates, effects=[e for e in a.effects.split(",") if e] or None)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = generate_suite(cfgs, a.out, workers=a.workers, cache_dir=None if a.no_cache else a.cache)
    print(f"{len(rows)} flights in {a.out} ({sum(r['cached'] for r in rows)} from the cache); index {a.out}/suite.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
