"""Benchmark suites of RotorPy flights, generation in worker processes, and the on-disk cache.

Suites (each flight a FlightConfig with a random mission and effect magnitudes drawn from the suite seed):
  single   every effect alone, ``per_effect`` flights each (>= 3), plus ``n_none`` clean flights (>= 6)
  pairs    two effects at once (PAIRS)
  onset    faults with an onset: a motor losing efficiency mid-flight, a payload drop, a thrust loss
  default  a few single-effect and clean flights logged with PX4's default logger profile (10 Hz motors)
  smoke    4 short flights (tests)
Cache: ``<cache>/<key>.ulg`` (+ ``.truth.json``), key = sha256 of (config, code version); the code version hashes
this package's sources and the RotorPy version (not px4mix's writer, which other work changes all the time: a
writer fix that matters needs ``--no-cache`` or a new cache directory).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from tools.rotorpy_gen.effects import EFFECT_NAMES
from tools.rotorpy_gen.fly import FlightConfig

log = logging.getLogger("rotorpy_gen")
HERE = Path(__file__).resolve().parent
DEFAULT_CACHE = Path(os.environ.get("ROTORPY_GEN_CACHE", Path.home() / ".cache" / "px4mix-rotorpy"))

PAIRS = [("wind", "motor_weak"), ("com_offset", "thrust_scale"), ("battery_sag", "rotor_drag"),
         ("motor_weak", "payload_drop"), ("blade_flapping", "wind"), ("frame_drag", "com_offset"),
         ("motor_lag", "thrust_scale"), ("actuator_delay", "motor_weak")]

# Ground effect exists only near the ground: its flights (and every other clean flight) hover low after takeoff
# and before landing, body origin 0.06-0.16 m up = rotors at 0.8-1.3 rotor diameters (+2.5 % to +0.9 % thrust).
# Until session 4 they flew the default mission, whose lowest hover leaves the rotors at 3.4 R (+0.5 %, under the
# accelerometer noise): those flights carried no measurable ground effect and scored a diagnoser on nothing.
LOW_FLYING = {"ground_effect"}
LOW_HOVER_RANGE_M = (0.06, 0.16)


def draw_effect(name: str, rng: np.random.Generator, *, onset_s: float | None = None) -> dict:
    """An effect config with a random magnitude in the range a diagnosis should detect."""
    u = rng.uniform
    sgn = float(rng.choice([-1.0, 1.0]))
    p: dict = {}
    if name == "ground_effect":
        p = {"model": "cheeseman_bennett"}
    elif name == "rotor_drag":
        p = {"c": u(0.6e-4, 1.2e-4), "c_z": u(0.0, 1.0e-4)}
    elif name == "frame_drag":
        p = {"c": u(0.02, 0.05)}
    elif name == "translational_lift":
        p = {"k_h": u(2e-3, 4e-3)}
    elif name == "blade_flapping":
        p = {"k_flap": u(3e-6, 7e-6)}
    elif name == "wind":
        p = {"speed": u(3.0, 7.0), "heading_deg": u(0, 360), "gust_sigma": u(0.2, 0.8)}
    elif name == "battery_sag":
        p = {"soc0": u(0.4, 0.9), "capacity_mah": u(600, 1200), "r_cell_ohm": u(0.015, 0.03)}
    elif name == "motor_lag":
        p = {"tau_s": u(0.09, 0.15)}
    elif name == "motor_weak":
        p = {"motor": int(rng.integers(1, 5)), "eta": u(0.72, 0.9)}
    elif name == "com_offset":
        p = {"x": sgn * u(0.01, 0.03), "y": float(rng.choice([-1, 1])) * u(0.0, 0.03)}
    elif name == "thrust_scale":
        p = {"eps": sgn * u(0.05, 0.12)}
    elif name == "actuator_delay":
        p = {"delay_s": u(0.02, 0.05)}
    elif name == "payload_drop":
        p = {"mass_kg": u(0.15, 0.3)}
        if onset_s is not None:
            p["drop_s"] = onset_s
    else:
        raise ValueError(f"unknown effect {name}")
    d = {"name": name, "params": p, "start_s": 0.0, "end_s": None}
    if onset_s is not None and name != "payload_drop":
        d["start_s"] = float(onset_s)
    return d


def suite_configs(suite: str, *, seed: int = 0, duration_s: float = 60.0, per_effect: int = 3, n_none: int = 6,
                  rates: str = "high", effects: list[str] | None = None) -> list[FlightConfig]:
    """The flights of a suite (deterministic in ``seed``)."""
    rng = np.random.default_rng([seed, 11, sum(map(ord, suite))])
    names = effects or EFFECT_NAMES
    low_rng = np.random.default_rng([seed, 13, sum(map(ord, suite))])  # its own stream: the other draws stay put
    out: list[FlightConfig] = []

    def add(tag: str, effs: list[dict], dur: float = duration_s, profile: str = rates, low: bool = False) -> None:
        k = len(out)
        out.append(FlightConfig(name=f"{suite}_{k:03d}_{tag}", seed=int(seed * 100003 + k * 7919 + len(suite)),
                                duration_s=dur, effects=tuple(effs), rates=profile,
                                noise_scale=float(rng.uniform(0.7, 1.5)),
                                low_hover_m=round(float(low_rng.uniform(*LOW_HOVER_RANGE_M)), 3) if low else None))

    if suite in ("single", "all"):
        for i in range(per_effect):
            for name in names:
                add(name, [draw_effect(name, rng)], low=name in LOW_FLYING)
        for j in range(n_none):
            add("none", [], low=j % 2 == 1)  # every other clean flight flies as low: ground effect must not be a tell
    if suite in ("pairs", "all"):
        for a, b in PAIRS:
            add(f"{a}+{b}", [draw_effect(a, rng), draw_effect(b, rng)])
    if suite in ("onset", "all"):
        for name in ("motor_weak", "payload_drop", "thrust_scale"):
            for _ in range(per_effect):
                add(f"{name}@onset", [draw_effect(name, rng, onset_s=round(float(rng.uniform(0.35, 0.7)) * duration_s, 2))])
    if suite in ("default", "all"):
        for name in ("thrust_scale", "motor_weak", "com_offset", "wind", "battery_sag"):
            add(f"{name}@default", [draw_effect(name, rng)], profile="default")
        add("none@default", [], profile="default")
        add("none@default", [], profile="default")
    if suite == "smoke":
        add("none", [], 25.0)
        add("motor_weak", [{"name": "motor_weak", "params": {"motor": 2, "eta": 0.75}}], 25.0)
        add("thrust_scale", [draw_effect("thrust_scale", rng)], 25.0)
        add("motor_weak@onset", [draw_effect("motor_weak", rng, onset_s=14.0)], 25.0)
    if not out:
        raise ValueError(f"unknown suite '{suite}' (single, pairs, onset, default, all, smoke)")
    return out


def code_version() -> str:
    """Hash of everything that shapes a generated file."""
    import rotorpy  # noqa: F401
    from importlib.metadata import version

    h = hashlib.sha256(version("rotorpy").encode())
    for f in sorted(HERE.glob("*.py")):
        if f.exists():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_key(cfg: FlightConfig, version: str) -> str:
    blob = json.dumps({"config": cfg.to_dict(), "code": version}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def generate_flight(cfg: FlightConfig, out_path: str | Path, cache_dir: str | Path | None = DEFAULT_CACHE,
                    version: str | None = None) -> dict:
    """Fly ``cfg`` (or take it from the cache) and put ``out_path`` (.ulg) + its truth sidecar there."""
    from tools.rotorpy_gen.fly import fly
    from tools.rotorpy_gen.record import write_flight
    from tools.rotorpy_gen.vehicle import NominalVehicle

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    version = version or code_version()
    t0 = time.perf_counter()
    cached = None
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        cached = cache_dir / f"{cache_key(cfg, version)}.ulg"
        if cached.exists() and cached.with_suffix(".truth.json").exists():
            _copy(cached, out_path)
            return {"name": cfg.name, "ulog": str(out_path), "cached": True, "wall_s": time.perf_counter() - t0}
    trace, truth = fly(cfg)
    truth["config"] = cfg.to_dict()
    truth["code_version"] = version
    params = NominalVehicle(**cfg.vehicle).px4_params()
    target = cached if cached is not None else out_path
    write_flight(target, trace, truth, params, rates=cfg.rates, seed=cfg.seed, noise_scale=cfg.noise_scale)
    if cached is not None:
        _copy(cached, out_path)
    return {"name": cfg.name, "ulog": str(out_path), "cached": False, "wall_s": time.perf_counter() - t0,
            "flight_s": float(trace["t_s"][-1])}


def _copy(cached: Path, out_path: Path) -> None:
    for src, dst in ((cached, out_path), (cached.with_suffix(".truth.json"), out_path.with_suffix(".truth.json"))):
        if src.resolve() != dst.resolve():
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(src, tmp)
            os.replace(tmp, dst)


def _worker(args):
    cfg_dict, out_path, cache_dir, version = args
    try:
        os.nice(10)
    except OSError:
        pass
    return generate_flight(FlightConfig.from_dict(cfg_dict), out_path, cache_dir, version)


def generate_suite(configs: list[FlightConfig], out_dir: str | Path, *, workers: int = 2,
                   cache_dir: str | Path | None = DEFAULT_CACHE, progress: bool = True) -> list[dict]:
    """Generate every flight (<= 2 worker processes), write ``out_dir/suite.json``; returns one row per flight."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    version = code_version()
    jobs = [(c.to_dict(), str(out_dir / f"{c.name}.ulg"), None if cache_dir is None else str(cache_dir), version)
            for c in configs]
    workers = max(1, min(int(workers), 2, len(jobs)))
    rows = []
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), desc="rotorpy flights", unit="flight")
        except ImportError:
            bar = None
    if workers == 1:
        for j in jobs:
            rows.append(generate_flight(FlightConfig.from_dict(j[0]), j[1], j[2], j[3]))
            bar and bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = [ex.submit(_worker, j) for j in jobs]
            for f in as_completed(futs):
                rows.append(f.result())
                bar and bar.update(1)
                log.info("%s done in %.1f s%s", rows[-1]["name"], rows[-1]["wall_s"],
                         " (cached)" if rows[-1]["cached"] else "")
    bar and bar.close()
    by_name = {r["name"]: r for r in rows}
    index = []
    for c in configs:
        r = by_name[c.name]
        index.append({"name": c.name, "ulog": Path(r["ulog"]).name, "labels": sorted({e["name"] for e in c.effects})
                      or ["none"], "effects": list(c.effects), "rates": c.rates, "cached": r["cached"],
                      "wall_s": r["wall_s"]})
    from px4mix.io import atomic_write_text

    atomic_write_text(out_dir / "suite.json", json.dumps({"code_version": version, "flights": index}, indent=2) + "\n")
    return index
