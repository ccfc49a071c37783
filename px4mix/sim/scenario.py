"""Scenarios as TOML: vehicle, initial state, mission segments, effect schedules, sensor noise, logging rates, seed.

A mission compiles to setpoint arrays at the controller rate (``MissionTrack``), so the simulation loop only
indexes arrays. Heights are of the centre of mass above flat ground (m, up positive); positions NED (m).
Segment types and their keys (defaults in brackets):
  takeoff   height_m, duration_s [4]
  hover     duration_s, height_m [current], north_m / east_m [current]
  waypoints points = [[n, e, height], ...], speed_mps [3], pause_s [1]  (min-jerk legs; peak speed = speed_mps)
  figure8   size_m [6], speed_mps [4] (peak), laps [2], height_m [current]   (Gerono lemniscate about the current point)
  yaw_turn  angle_deg, rate_dps [45], pause_s [1]
  doublet   axis (roll, pitch, yaw, thrust), amplitude (rad/s, or fraction of max thrust), period_s [0.6],
            repeats [2], pause_s [1.5]
  chirp     axis, amplitude, f0_hz [0.3], f1_hz [4], duration_s [10]
  land      speed_mps [0.7]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from px4mix.errors import ConfigError, InputFileError
from px4mix.sim.effects import Effect, check_effect_list, make_effect
from px4mix.vehicle import VehicleDescription, load_vehicle

MAX_MISSION_S = 6 * 3600.0  # simulated seconds a mission may compile to (setpoint arrays at the controller rate)
MAX_DISTANCE_M = 1e5  # |position|, |height| and any other segment number
MAX_RATE_HZ = 10_000.0
_POSITIVE_KEYS = {"speed_mps", "rate_dps", "period_s", "size_m"}
_NON_NEGATIVE_KEYS = {"duration_s", "pause_s", "laps", "repeats", "f0_hz", "f1_hz"}
AXES = {"roll": 0, "pitch": 1, "yaw": 2, "thrust": 3}
SEGMENT_KEYS = {
    "takeoff": {"height_m", "duration_s"},
    "hover": {"duration_s", "height_m", "north_m", "east_m"},
    "waypoints": {"points", "speed_mps", "pause_s"},
    "figure8": {"size_m", "speed_mps", "laps", "height_m"},
    "yaw_turn": {"angle_deg", "rate_dps", "pause_s"},
    "doublet": {"axis", "amplitude", "period_s", "repeats", "pause_s"},
    "chirp": {"axis", "amplitude", "f0_hz", "f1_hz", "duration_s"},
    "land": {"speed_mps"},
}
DEFAULT_LOG_RATES_HZ = {  # close to PX4's high-rate logger profile, so logs are fit for mixer fitting
    "vehicle_local_position": 50.0,
    "vehicle_attitude": 125.0,
    "vehicle_angular_velocity": 250.0,
    "vehicle_acceleration": 250.0,
    "sensor_combined": 250.0,
    "vehicle_thrust_setpoint": 250.0,
    "vehicle_torque_setpoint": 250.0,
    "actuator_motors": 250.0,
    "actuator_outputs": 250.0,
    "battery_status": 10.0,
    "esc_status": 50.0,
    "vehicle_land_detected": 10.0,
    "vehicle_status": 5.0,
}


@dataclass(frozen=True)
class SensorNoise:
    gyro_radps: float = 0.003  # rad/s, 1 sigma white noise on logged body rates
    accel_mps2: float = 0.05  # m/s^2, on logged specific force
    position_m: float = 0.02
    velocity_mps: float = 0.02
    attitude_rad: float = 0.002  # small-angle noise on the logged attitude
    voltage_v: float = 0.02
    current_a: float = 0.1
    rpm: float = 20.0

    def scaled(self, k: float) -> "SensorNoise":
        return SensorNoise(*(getattr(self, f) * k for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class PhysicsConfig:
    rate_hz: float = 500.0  # rigid-body RK4 rate
    controller_rate_hz: float = 250.0  # PX4's rate loop runs at the gyro rate; 250 Hz is its SIH default
    gear_height_m: float = 0.08  # m, centre-of-mass height when resting on the ground
    max_rotor_speed_radps: float = 1000.0  # rad/s at SIH_T_MAX (PX4 Gazebo x500 maxRotVelocity)
    idle_s: float = 1.0  # s on the ground, armed at zero command, before the mission starts


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicle: VehicleDescription
    mission: tuple[dict, ...]
    effects: tuple[Effect, ...] = ()
    seed: int = 0
    duration_s: float | None = None  # None: the mission's own length
    initial_north_east_m: tuple[float, float] = (0.0, 0.0)
    initial_yaw_rad: float = 0.0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    noise: SensorNoise = field(default_factory=SensorNoise)
    log_rates_hz: dict = field(default_factory=lambda: dict(DEFAULT_LOG_RATES_HZ))
    description: str = ""
    source: str = "inline"

    def with_duration(self, duration_s: float) -> "Scenario":
        return replace(self, duration_s=float(duration_s))

    def with_vehicle(self, vehicle: VehicleDescription) -> "Scenario":
        return replace(self, vehicle=vehicle)


def bundled_scenarios() -> list[str]:
    d = resources.files("px4mix") / "data" / "scenarios"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def load_scenario(spec: str | Path) -> Scenario:
    """A bundled scenario name (``hover``, ``fit_and_diagnose``, ...) or a path to a TOML file."""
    path = Path(spec)
    if not path.suffix and not path.exists():
        if str(spec) not in bundled_scenarios():
            raise ConfigError(f"unknown scenario '{spec}' (bundled: {', '.join(bundled_scenarios())}; or a .toml path)")
        path = Path(str(resources.files("px4mix") / "data" / "scenarios" / f"{spec}.toml"))
    if not path.exists():
        raise InputFileError(f"{path}: no such file")
    if path.is_dir():
        raise InputFileError(f"{path}: is a directory, expected a scenario .toml")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    return scenario_from_dict(doc, source=str(path), base_dir=path.parent)


def ground_effect_hops(k: int) -> dict[str, Any]:
    """Scenario ``k`` of a family for fitting a mixer on ground effect (sih_quadx, ground effect on): low hovers
    (CoM 0.15-0.3 m) at a different place, heading and height on every flight, with climbs out of ground effect in
    between, so absolute position and yaw say which flight a sample is from, not how much ground effect it has."""
    rng = np.random.default_rng([k, 3])
    m = [{"type": "takeoff", "height_m": 0.3, "duration_s": 3.0}]
    for _ in range(3):
        north, east = (float(v) for v in np.round(rng.uniform(-15, 15, 2), 1))
        m += [{"type": "hover", "north_m": north, "east_m": east, "height_m": 1.5, "duration_s": 1.0},
              {"type": "hover", "height_m": round(float(rng.uniform(0.15, 0.3)), 2), "duration_s": 3.0},
              {"type": "doublet", "axis": "thrust", "amplitude": 0.05, "period_s": 0.8, "repeats": 1},
              {"type": "yaw_turn", "angle_deg": round(float(rng.uniform(-120, 120))), "rate_dps": 60.0},
              {"type": "hover", "height_m": round(float(rng.uniform(1.0, 3.0)), 1), "duration_s": 2.0}]
    m.append({"type": "land"})
    return {"name": f"ge{k}", "vehicle": "sih_quadx", "seed": 10 + k, "mission": m,
            "effects": [{"name": "ground_effect"}]}


def _exists(path: Path) -> bool:
    """Path.exists that says False for a name the OS refuses (too long, NUL byte) instead of raising."""
    try:
        return path.exists()
    except (OSError, ValueError):
        return False


def _finite(v, limit: float) -> bool:
    """A TOML number (not a bool) that is finite and within +-limit."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= limit


def _check_segment(seg, where: str) -> None:
    """Shape and ranges of one [[mission]] table, so compiling it cannot fail on a value or grow without bound."""
    if not isinstance(seg, dict):
        raise ConfigError(f"{where}: must be a table with a type, got {type(seg).__name__}")
    t = seg.get("type")
    if not isinstance(t, str) or t not in SEGMENT_KEYS:
        raise ConfigError(f"{where}: unknown type {t!r:.40} (known: {', '.join(SEGMENT_KEYS)})")
    where = f"{where} ({t})"
    extra = set(seg) - SEGMENT_KEYS[t] - {"type"}
    if extra:
        raise ConfigError(f"{where}: unknown keys {sorted(extra)} (known: {', '.join(sorted(SEGMENT_KEYS[t]))})")
    if t in ("doublet", "chirp") and not (isinstance(seg.get("axis"), str) and seg["axis"] in AXES):
        raise ConfigError(f"{where}: axis must be one of {', '.join(AXES)}")
    for k, v in seg.items():
        if k in ("type", "axis"):
            continue
        if k == "points":
            if not (isinstance(v, list) and v and all(isinstance(p, list) and len(p) == 3 and
                                                      all(_finite(c, MAX_DISTANCE_M) for c in p) for p in v)):
                raise ConfigError(f"{where}: points must be [[north_m, east_m, height_m], ...] with "
                                  f"|value| <= {MAX_DISTANCE_M:g} m")
            continue
        if not _finite(v, MAX_DISTANCE_M):
            raise ConfigError(f"{where}: {k} must be a finite number (|value| <= {MAX_DISTANCE_M:g}), got {v!r:.40}")
        if k in _POSITIVE_KEYS and not v > 0:
            raise ConfigError(f"{where}: {k} must be > 0, got {v!r}")
        if k in _NON_NEGATIVE_KEYS and v < 0:
            raise ConfigError(f"{where}: {k} must be >= 0, got {v!r}")


def _table(doc: dict, key: str, cls, where: str):
    sub = doc.get(key, {})
    if not isinstance(sub, dict):
        raise ConfigError(f"{where}: [{key}] must be a table")
    known = set(cls.__dataclass_fields__)
    bad = set(sub) - known
    if bad:
        raise ConfigError(f"{where}: [{key}] unknown keys {sorted(bad)} (known: {', '.join(sorted(known))})")
    for k, v in sub.items():
        if not (_finite(v, 1e9) and v >= 0):
            raise ConfigError(f"{where}: [{key}] {k} must be a finite number >= 0, got {v!r:.40}")
    try:
        return cls(**{k: float(v) for k, v in sub.items()})
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: [{key}]: {e}") from None


def scenario_from_dict(doc: dict[str, Any], *, source: str = "inline", base_dir: Path | None = None) -> Scenario:
    where = source
    allowed = {"name", "description", "vehicle", "seed", "duration_s", "initial", "physics", "noise", "logging",
               "mission", "effects"}
    bad = set(doc) - allowed
    if bad:
        raise ConfigError(f"{where}: unknown keys {sorted(bad)} (known: {', '.join(sorted(allowed))})")
    vspec = doc.get("vehicle", "sih_quadx")
    if not isinstance(vspec, str):
        raise ConfigError(f"{where}: vehicle must be a preset name or a file path, got {vspec!r:.40}")
    if base_dir is not None and _exists(base_dir / vspec):
        vspec = str(base_dir / vspec)
    vehicle = load_vehicle(vspec)
    mission = doc.get("mission", [])
    if not isinstance(mission, list) or not mission:
        raise ConfigError(f"{where}: needs at least one [[mission]] segment")
    for i, seg in enumerate(mission):
        _check_segment(seg, f"{where}: mission[{i}]")
    effects = []
    raw_effects = doc.get("effects", [])
    if not isinstance(raw_effects, list):
        raise ConfigError(f"{where}: effects must be an array of [[effects]] tables")
    for i, e in enumerate(raw_effects):
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise ConfigError(f"{where}: effects[{i}] must be a table with a name")
        e = dict(e)
        for k, v in e.items():
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            if k in ("start", "end") and not (number and not math.isnan(v) and (k == "end" or math.isfinite(v))):
                raise ConfigError(f"{where}: effects[{i}] {k} must be a time in seconds, got {v!r:.40}")
            if not (isinstance(v, (bool, str)) or (number and (math.isfinite(v) or k == "end"))):
                raise ConfigError(f"{where}: effects[{i}] {k!r:.40} must be a finite number or a name, got {v!r:.40}")
        try:
            effects.append(make_effect(e.pop("name"), e, where=f"{where}: effects[{i}]"))
        except (TypeError, ValueError, OverflowError) as err:
            if isinstance(err, ConfigError):
                raise
            raise ConfigError(f"{where}: effects[{i}]: bad value: {str(err)[:120]}") from None
    check_effect_list(effects, where)
    init = doc.get("initial", {})
    if not isinstance(init, dict) or set(init) - {"north_east_m", "yaw_deg"}:
        raise ConfigError(f"{where}: [initial] takes north_east_m = [n, e] and yaw_deg")
    ne = init.get("north_east_m", [0.0, 0.0])
    if not (isinstance(ne, list) and len(ne) == 2 and all(_finite(v, MAX_DISTANCE_M) for v in ne)):
        raise ConfigError(f"{where}: [initial] north_east_m must be [n, e] in metres (|value| <= {MAX_DISTANCE_M:g})")
    if not _finite(init.get("yaw_deg", 0.0), 1e6):
        raise ConfigError(f"{where}: [initial] yaw_deg must be a finite number of degrees")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"{where}: seed must be an integer in [0, 2^63), got {seed!r:.40}")
    logging_table = doc.get("logging", {})
    if not isinstance(logging_table, dict):
        raise ConfigError(f"{where}: [logging] must be a table of topic = rate_hz")
    rates = dict(DEFAULT_LOG_RATES_HZ)
    for k, v in logging_table.items():
        if k not in rates:
            raise ConfigError(f"{where}: [logging] unknown topic {k!r:.60} (known: {', '.join(rates)})")
        if not (_finite(v, MAX_RATE_HZ) and v > 0):
            raise ConfigError(f"{where}: [logging] {k} must be a rate in (0, {MAX_RATE_HZ:g}] Hz, got {v!r:.40}")
        rates[k] = float(v)
    physics = _table(doc, "physics", PhysicsConfig, where)
    if not (physics.gear_height_m > 0 and physics.max_rotor_speed_radps > 0 and physics.idle_s >= 0):
        raise ConfigError(f"{where}: [physics] needs gear_height_m > 0, max_rotor_speed_radps > 0, idle_s >= 0")
    if physics.rate_hz < 100 or physics.controller_rate_hz > physics.rate_hz:
        raise ConfigError(f"{where}: [physics] needs rate_hz >= 100 and controller_rate_hz <= rate_hz")
    if abs(physics.rate_hz / physics.controller_rate_hz - round(physics.rate_hz / physics.controller_rate_hz)) > 1e-9:
        raise ConfigError(f"{where}: [physics] rate_hz must be an integer multiple of controller_rate_hz")
    dur = doc.get("duration_s")
    if dur is not None and not (_finite(dur, MAX_MISSION_S) and dur > 0):
        raise ConfigError(f"{where}: duration_s must be in (0, {MAX_MISSION_S:g}] s, got {dur!r:.40}")
    return Scenario(
        name=str(doc.get("name", Path(source).stem)), vehicle=vehicle, mission=tuple(dict(s) for s in mission),
        effects=tuple(effects), seed=int(doc.get("seed", 0)), duration_s=None if dur is None else float(dur),
        initial_north_east_m=(float(ne[0]), float(ne[1])), initial_yaw_rad=math.radians(float(init.get("yaw_deg", 0.0))),
        physics=physics, noise=_table(doc, "noise", SensorNoise, where), log_rates_hz=rates,
        description=str(doc.get("description", "")), source=source,
    )


# --- mission compilation ----------------------------------------------------------------------------------------

@dataclass
class MissionTrack:
    """Setpoints at the controller rate; index k is time k * dt_s."""

    dt_s: float
    pos_ned_m: np.ndarray  # (N, 3)
    vel_ned_mps: np.ndarray  # (N, 3) feed-forward
    acc_ned_mps2: np.ndarray  # (N, 3) feed-forward
    yaw_rad: np.ndarray  # (N,)
    rate_exc_radps: np.ndarray  # (N, 3) excitation added to the rate setpoint
    thrust_exc: np.ndarray  # (N,) excitation added to the collective, fraction of max thrust
    landing: np.ndarray  # (N,) bool: in a land segment (disarm allowed once landed)
    segments: list[tuple[str, float, float]]  # (type, t0, t1)

    @property
    def duration_s(self) -> float:
        return self.pos_ned_m.shape[0] * self.dt_s


def _minjerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def compile_mission(sc: Scenario, dt_s: float) -> MissionTrack:
    phys = sc.physics
    n0, e0 = sc.initial_north_east_m
    cur = np.array([n0, e0, -phys.gear_height_m])
    yaw = sc.initial_yaw_rad
    P, Y, X, T, L, segs = [], [], [], [], [], []
    t_now = 0.0

    def emit(pos, yaw_arr, exc=None, thr=None, landing=False, kind="idle"):
        nonlocal t_now
        n = pos.shape[0]
        P.append(pos)
        Y.append(yaw_arr)
        X.append(np.zeros((n, 3)) if exc is None else exc)
        T.append(np.zeros(n) if thr is None else thr)
        L.append(np.full(n, landing))
        segs.append((kind, t_now, t_now + n * dt_s))
        t_now += n * dt_s

    planned_s = 0.0  # every array a segment asks for counts, so a mission cannot outgrow MAX_MISSION_S

    def steps(duration, times: float = 1.0):
        nonlocal planned_s
        planned_s += max(duration, dt_s) * times
        if not planned_s <= MAX_MISSION_S:
            raise ConfigError(f"{sc.source}: the mission is longer than {MAX_MISSION_S:g} s of simulated time")
        return max(int(round(duration / dt_s)), 1)

    def hold(duration, kind="hold"):
        n = steps(duration)
        emit(np.repeat(cur[None], n, 0), np.full(n, yaw), kind=kind)

    def move_to(target, duration, kind):
        nonlocal cur
        n = steps(duration)
        s = _minjerk(np.arange(1, n + 1) / n)[:, None]
        emit(cur + (target - cur) * s, np.full(n, yaw), kind=kind)
        cur = target.copy()

    hold(phys.idle_s, "idle")
    for i, seg in enumerate(sc.mission):
        t = seg["type"]
        where = f"{sc.source}: mission[{i}] ({t})"
        try:
            if t == "takeoff":
                target = np.array([cur[0], cur[1], -float(seg.get("height_m", 2.0))])
                move_to(target, float(seg.get("duration_s", 4.0)), t)
            elif t == "hover":
                target = np.array([float(seg.get("north_m", cur[0])), float(seg.get("east_m", cur[1])),
                                   -float(seg.get("height_m", -cur[2]))])
                dist = float(np.linalg.norm(target - cur))
                if dist > 1e-6:
                    move_to(target, max(1.875 * dist / 1.0, 1.0), "move")
                hold(float(seg["duration_s"]), t)
            elif t == "waypoints":
                speed = float(seg.get("speed_mps", 3.0))
                for pt in seg["points"]:
                    target = np.array([float(pt[0]), float(pt[1]), -float(pt[2])])
                    dist = float(np.linalg.norm(target - cur))
                    move_to(target, max(1.875 * dist / speed, 0.5), t)
                    hold(float(seg.get("pause_s", 1.0)), t)
            elif t == "figure8":
                a = float(seg.get("size_m", 6.0)) / 2.0
                speed = float(seg.get("speed_mps", 4.0))
                laps = float(seg.get("laps", 2.0))
                if "height_m" in seg:
                    move_to(np.array([cur[0], cur[1], -float(seg["height_m"])]), 3.0, "move")
                # Gerono lemniscate x = a sin(th), y = (a/2) sin(2 th): peak speed sqrt(2) a th_dot at the crossing
                th_rate = speed / (math.sqrt(2.0) * a)
                ramp = 2.0
                total = laps * 2 * np.pi / th_rate + ramp
                tt = np.arange(1, steps(total) + 1) * dt_s
                rate = th_rate * np.clip(np.minimum(tt, total - tt) / ramp, 0.0, 1.0)
                th = np.cumsum(rate) * dt_s
                pos = cur + np.stack([a * np.sin(th), 0.5 * a * np.sin(2 * th), 0 * th], axis=1)
                emit(pos, np.full(len(tt), yaw), kind=t)
                cur = pos[-1].copy()
                hold(1.0, t)
            elif t == "yaw_turn":
                ang = math.radians(float(seg["angle_deg"]))
                dur = max(abs(ang) / math.radians(float(seg.get("rate_dps", 45.0))) * 1.875, 0.5)
                n = steps(dur)
                emit(np.repeat(cur[None], n, 0), yaw + ang * _minjerk(np.arange(1, n + 1) / n), kind=t)
                yaw = yaw + ang
                hold(float(seg.get("pause_s", 1.0)), t)
            elif t in ("doublet", "chirp"):
                ax = AXES[seg["axis"]]
                amp = float(seg["amplitude"])
                if t == "doublet":
                    per = float(seg.get("period_s", 0.6))
                    reps = int(seg.get("repeats", 2))
                    pause = float(seg.get("pause_s", 1.5))
                    steps(per + pause, reps)  # the tiled doublets count against the mission length
                    one = np.concatenate([np.full(steps(per / 2), amp), np.full(steps(per / 2), -amp),
                                          np.zeros(steps(pause))])
                    sig = np.tile(one, reps)
                else:
                    dur = float(seg.get("duration_s", 10.0))
                    f0, f1 = float(seg.get("f0_hz", 0.3)), float(seg.get("f1_hz", 4.0))
                    tt = np.arange(steps(dur)) * dt_s
                    sig = amp * np.sin(2 * np.pi * (f0 * tt + 0.5 * (f1 - f0) * tt * tt / dur))
                    sig *= np.clip(np.minimum(tt, dur - tt) / 0.5, 0, 1)  # soft start and end
                n = sig.shape[0]
                exc = np.zeros((n, 3))
                thr = np.zeros(n)
                if ax == 3:
                    thr = sig
                else:
                    exc[:, ax] = sig
                emit(np.repeat(cur[None], n, 0), np.full(n, yaw), exc, thr, kind=t)
            elif t == "land":
                speed = float(seg.get("speed_mps", 0.7))
                height = -cur[2]
                n = steps(height / speed + 4.0)  # descend at speed (1 s smooth start) until touchdown and disarm
                v_down = speed * _minjerk(np.arange(1, n + 1) * dt_s / 1.0)
                pos = np.repeat(cur[None], n, 0)
                pos[:, 2] = cur[2] + np.cumsum(v_down) * dt_s
                emit(pos, np.full(n, yaw), landing=True, kind=t)
                cur = pos[-1].copy()
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ConfigError(f"{where}: bad or missing value: {e}") from None
    if sc.mission[-1]["type"] != "land":
        hold(1.0, "hold")
    pos = np.concatenate(P)
    if sc.duration_s is not None:
        n = max(int(round(sc.duration_s / dt_s)), 1)  # duration_s <= MAX_MISSION_S (checked on load)
        if n > pos.shape[0]:
            pos = np.concatenate([pos, np.repeat(pos[-1:], n - pos.shape[0], 0)])
            Y.append(np.full(n - sum(len(y) for y in Y), Y[-1][-1]))
            X.append(np.zeros((n - sum(len(x) for x in X), 3)))
            T.append(np.zeros(n - sum(len(x) for x in T)))
            L.append(np.full(n - sum(len(x) for x in L), L[-1][-1]))
        pos = pos[:n]
    n = pos.shape[0]
    vel = np.gradient(pos, dt_s, axis=0)
    acc = np.gradient(vel, dt_s, axis=0)
    return MissionTrack(dt_s, pos, vel, acc, np.concatenate(Y)[:n], np.concatenate(X)[:n], np.concatenate(T)[:n],
                        np.concatenate(L)[:n], segs)
