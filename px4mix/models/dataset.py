"""Fitting data from flight logs: desired wrench u, features x and per-motor targets y, aligned and in-air only.

Alignment: the dynamics (derivatives, wrench, state) are computed on a uniform grid at the kinematic rate
(px4mix.dynamics), then sampled at the target's own timestamps, so no target sample is invented by interpolation.
Only samples inside the in-air intervals (minus a settling margin) are kept; samples with a motor at either end of
its range are flagged (a saturated command says nothing about the thrust the vehicle needed) and left out of the fit.
"""

from __future__ import annotations

import enum
import hashlib
import logging
from dataclasses import dataclass, field, replace

import numpy as np

from px4mix.dynamics import Smoother, build_dynamics
from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.features import FEATURE_SETS, compute_features
from px4mix.flightlog import FlightLog, SignalName
from px4mix.vehicle import VehicleDescription

log = logging.getLogger(__name__)


class Target(str, enum.Enum):
    MOTOR_OUTPUT = "motor_output"  # the ESC command: what the physical thrust curve acts on
    MOTOR_DEMAND = "motor_demand"  # actuator_motors: thrust-linear, before THR_MDL_FAC


class WrenchSource(str, enum.Enum):
    KINEMATIC = "kinematic"  # eq. 5 / eq. 3 from differentiated kinematics
    ACCELEROMETER = "accelerometer"  # F_z from specific force, moments from eq. 3
    SETPOINT = "setpoint"  # logged SI wrench_setpoint_frd, else PX4's normalised setpoints through allocation + CT
    AUTO = "auto"  # the setpoint where every log has one, else the kinematic wrench (both reported where both exist)


class SplitKind(str, enum.Enum):
    RANDOM = "random"
    FLIGHT = "flight"  # whole flights if there are >= 3, else contiguous time segments


ALL_FEATURES = FEATURE_SETS["x2_battery"] + tuple(n for n in FEATURE_SETS["x1"] if n not in FEATURE_SETS["x2"])


@dataclass(frozen=True)
class DatasetConfig:
    target: Target = Target.MOTOR_OUTPUT
    wrench_source: WrenchSource = WrenchSource.AUTO
    features: tuple[str, ...] = ALL_FEATURES
    smoother: Smoother = Smoother()
    min_samples: int = 100  # in-air, unsaturated, finite samples needed over all logs
    min_target_rate_hz: float = 5.0
    settle_s: float = 0.5  # dropped after each takeoff and before each landing
    saturation_margin: float = 0.005  # command within this of 0 or 1 counts as saturated
    motor_tau_s: float | None = None  # motor lag to undo; None: the vehicle's SIH_T_TAU if given, else none

    def __post_init__(self):
        object.__setattr__(self, "target", Target(self.target))
        object.__setattr__(self, "wrench_source", WrenchSource(self.wrench_source))


@dataclass
class MixerDataset:
    u: np.ndarray  # (N, 4) [F_z N, M_x, M_y, M_z N m]
    x: np.ndarray  # (N, F) features, names in feature_names
    y: np.ndarray  # (N, n) targets, normalised command
    t_s: np.ndarray  # (N,)
    flight: np.ndarray  # (N,) index into flights
    saturated: np.ndarray  # (N,) bool, any motor at a range end
    feature_names: tuple[str, ...]
    flights: list[str]
    config: DatasetConfig
    info: dict = field(default_factory=dict)
    # the same centred smoother as the wrench applied to x and x^2 ((N, 2n): [L(x), L(x^2)]): the thrust curve
    # T = alpha x^2 + beta x is linear in (x^2, x), so L(u) = B (alpha L(x^2) + beta L(x)) holds exactly
    y_smoothed: np.ndarray | None = None
    # every wrench the logs allow, same rows: "kinematic" (lag undone), "kinematic_lagged" (what the rotors
    # produced: the thrust-curve identification lags the command instead), "setpoint" where every log has one
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.u.shape[0]

    @property
    def n_motors(self) -> int:
        return self.y.shape[1]

    def _columns(self, names) -> list[int] | None:
        missing = [n for n in names if n not in self.feature_names]
        if missing:
            raise InsufficientDataError(f"dataset lacks features {missing} (have: {', '.join(self.feature_names)})")
        idx = [self.feature_names.index(n) for n in names]
        return None if idx == list(range(self.x.shape[1])) else idx

    def features(self, names) -> np.ndarray:
        cols = self._columns(names)
        return self.x if cols is None else self.x[:, cols]

    def features_at(self, names, rows: np.ndarray) -> np.ndarray:
        """features(names)[rows] with one copy of only those rows (a 1M x 25 gather per call adds up)."""
        cols = self._columns(names)
        return self.x[rows] if cols is None else self.x[np.ix_(np.asarray(rows), cols)]

    def subset(self, idx: np.ndarray) -> "MixerDataset":
        return replace(self, u=self.u[idx], x=self.x[idx], y=self.y[idx], t_s=self.t_s[idx], flight=self.flight[idx],
                       saturated=self.saturated[idx],
                       y_smoothed=None if self.y_smoothed is None else self.y_smoothed[idx],
                       wrenches={k: v[idx] for k, v in self.wrenches.items()})

    def fingerprint(self) -> str:
        """sha256 of u, x, y, t (computed once per dataset: every fitted model's metadata carries it)."""
        key = (id(self.u), id(self.x), id(self.y), id(self.t_s), self.u.shape)
        cached = self.__dict__.get("_fingerprint")  # not a field: subset() / replace() start without it
        if cached is None or cached[0] != key:
            h = hashlib.sha256()
            for a in (self.u, self.x, self.y, self.t_s):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
            cached = self.__dict__["_fingerprint"] = (key, h.hexdigest()[:16])
        return cached[1]


def motor_tau(vehicle: VehicleDescription, cfg: DatasetConfig) -> float:
    """The motor lag to undo: explicit in the config, else SIH_T_TAU when the vehicle description states it
    (a PX4 default is a guess about someone else's motors, so it is not applied)."""
    if cfg.motor_tau_s is not None:
        return float(cfg.motor_tau_s)
    src = str(vehicle.sources.get("SIH_T_TAU", "PX4 default"))
    return 0.0 if src.startswith("PX4 default") else float(vehicle.motor_tau_s)


def _in_air_mask(flight_log: FlightLog, t_s: np.ndarray, settle_s: float) -> np.ndarray:
    seg = flight_log.segments
    if not seg.in_air:
        raise InsufficientDataError(f"{flight_log.meta.path}: no in-air interval (segments: {seg.in_air_source})")
    mask = np.zeros(t_s.shape, dtype=bool)
    for a, b in seg.in_air:
        mask |= (t_s >= a + settle_s) & (t_s <= b - settle_s)
    return mask


def _smoothed_target(sig, t_out: np.ndarray, smoother: Smoother) -> np.ndarray:
    """[L(x), L(x^2)] at ``t_out``: the target on a uniform grid at its own rate, smoothed like the wrench."""
    from px4mix.dynamics.smoothing import smooth_derivative
    from px4mix.flightlog import interpolate_signal

    rate = sig.rate_hz
    n = int(np.floor((sig.t_s[-1] - sig.t_s[0]) * rate)) + 1
    tg = sig.t_s[0] + np.arange(n) / rate
    xg, _ = interpolate_signal(sig.t_s, sig.values, tg, "linear", 2.5 / rate)
    sm = smooth_derivative(tg, np.concatenate([xg, xg**2], axis=1), smoother, deriv_max=0)[0]
    out, _ = interpolate_signal(tg, sm, t_out, "linear", 2.5 / rate)
    return out


def log_samples(flight_log: FlightLog, vehicle: VehicleDescription, cfg: DatasetConfig) -> dict:
    """Aligned arrays of one log (all rows in air; NaN rows not yet removed)."""
    path = flight_log.meta.path
    target = SignalName(cfg.target.value)
    if not flight_log.has(target):
        other = Target.MOTOR_DEMAND if cfg.target is Target.MOTOR_OUTPUT else Target.MOTOR_OUTPUT
        hint = f"; the log has {other.value} (use target={other.value})" if flight_log.has(SignalName(other.value)) else ""
        raise InsufficientDataError(f"{path}: no {target.value} signal to fit{hint}")
    sig = flight_log[target]
    if sig.values.shape[1] != vehicle.rotor_count:
        raise InsufficientDataError(
            f"{path}: {target.value} has {sig.values.shape[1]} channels but vehicle '{vehicle.name}' has "
            f"{vehicle.rotor_count} rotors")
    if sig.rate_hz < cfg.min_target_rate_hz:
        raise InsufficientDataError(
            f"{path}: {target.value} logged at {sig.rate_hz:.1f} Hz, too sparse to fit (need >= "
            f"{cfg.min_target_rate_hz:g} Hz; log with SDLOG_PROFILE high-rate or system identification)")
    if cfg.wrench_source is WrenchSource.SETPOINT and not has_setpoint(flight_log):
        raise InsufficientDataError(
            f"{path}: wrench_source=setpoint needs {SignalName.WRENCH_SETPOINT.value} (SI) or both "
            f"{SignalName.THRUST_SETPOINT.value} and {SignalName.TORQUE_SETPOINT.value}")
    if cfg.wrench_source is WrenchSource.ACCELEROMETER and not flight_log.has(SignalName.SPECIFIC_FORCE):
        raise InsufficientDataError(f"{path}: wrench_source=accelerometer needs {SignalName.SPECIFIC_FORCE.value}")
    grid = build_dynamics(flight_log, vehicle, cfg.smoother, motor_tau_s=motor_tau(vehicle, cfg))
    t = sig.t_s
    keep = _in_air_mask(flight_log, t, cfg.settle_s) & (t >= grid.t_s[0]) & (t <= grid.t_s[-1])
    if not keep.any():
        seg = flight_log.segments
        raise InsufficientDataError(
            f"{path}: no {target.value} sample in air with kinematics logged ({seg.in_air_s:.1f} s in air in "
            f"{len(seg.in_air)} interval(s), {cfg.settle_s:g} s settling dropped at each end; kinematics "
            f"{grid.t_s[0]:.1f}..{grid.t_s[-1]:.1f} s)")
    t, y = t[keep], sig.values[keep]
    state, wrench = grid.at(t, max_gap_s=2.5 / grid.rate_hz)
    y_sm = _smoothed_target(sig, t, cfg.smoother)
    names = list(cfg.features)
    if "battery_v" in names and not np.isfinite(state["battery_voltage_v"]).any():
        names.remove("battery_v")
    x = compute_features(names, state)
    return {"t_s": t, "wrenches": wrench, "x": x, "y": y, "y_sm": y_sm, "features": tuple(names),
            "notes": grid.notes, "rate_hz": sig.rate_hz, "grid_rate_hz": grid.rate_hz}


def has_setpoint(flight_log: FlightLog) -> bool:
    return flight_log.has(SignalName.WRENCH_SETPOINT) or (
        flight_log.has(SignalName.THRUST_SETPOINT) and flight_log.has(SignalName.TORQUE_SETPOINT))


def compare_wrenches(a: np.ndarray, b: np.ndarray, names=("F_z", "M_x", "M_y", "M_z")) -> dict:
    """How far two wrench sources of the same samples disagree, per component: a gap measurement in itself
    (the commanded wrench the vehicle did not achieve, or a mass/inertia/CT that is off)."""
    ok = np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)
    out = {}
    for j, nm in enumerate(names):
        x, y = a[ok, j], b[ok, j]
        d = y - x
        sd = float(np.std(x))
        corr = float(np.corrcoef(x, y)[0, 1]) if sd > 0 and np.std(y) > 0 else float("nan")
        out[nm] = {"bias": float(d.mean()), "rms_difference": float(np.sqrt(np.mean(d**2))),
                   "relative_rms": float(np.sqrt(np.mean(d**2)) / sd) if sd > 0 else float("nan"),
                   "correlation": corr, "ratio_of_means": float(y.mean() / x.mean()) if abs(x.mean()) > 1e-9 else None}
    return out


def build_dataset(logs: list[FlightLog], vehicle: VehicleDescription, cfg: DatasetConfig = DatasetConfig()) -> MixerDataset:
    """Samples of all logs (one flight index per log); refuses with InsufficientDataError naming what is missing."""
    if not logs:
        raise InsufficientDataError("no logs given")
    parts = [log_samples(fl, vehicle, cfg) for fl in logs]
    requested = cfg.wrench_source
    if requested is WrenchSource.AUTO:
        every = all("setpoint" in p["wrenches"] for p in parts)
        cfg = replace(cfg, wrench_source=WrenchSource.SETPOINT if every else WrenchSource.KINEMATIC)
    if cfg.wrench_source is WrenchSource.ACCELEROMETER and not all("accelerometer" in p["wrenches"] for p in parts):
        raise InsufficientDataError(f"wrench_source=accelerometer needs {SignalName.SPECIFIC_FORCE.value} in every log")
    keys = [k for k in ("kinematic", "kinematic_lagged", "setpoint") if all(k in p["wrenches"] for p in parts)]
    for p in parts:
        p["u"] = p["wrenches"][cfg.wrench_source.value]
    names = tuple(n for n in parts[0]["features"] if all(n in p["features"] for p in parts))
    # features finite in fewer than half the in-air samples are dropped (their signal is missing)
    total = sum(len(p["y"]) for p in parts)
    finite = sum(np.isfinite(p["x"][:, [p["features"].index(n) for n in names]]).sum(axis=0) for p in parts)
    keep_f = [j for j in range(len(names)) if finite[j] >= 0.5 * total]
    dropped = [names[j] for j in range(len(names)) if j not in keep_f]
    if dropped:
        log.warning("features %s dropped: finite in fewer than half the in-air samples (signals missing)", dropped)
        names = tuple(names[j] for j in keep_f)
    if not any(np.all(np.isfinite(p["u"]), 1).any() for p in parts):
        raise InsufficientDataError(f"wrench ({cfg.wrench_source.value}) cannot be computed in any in-air sample")
    # each log reduced to its finite, unsaturated rows, written straight into the final arrays (sized first):
    # one copy of the data, and each log's arrays freed as soon as they are copied
    m = cfg.saturation_margin
    masks, info_logs, n_in_air, n_sat, n_invalid = [], [], 0, 0, 0
    wkeys = [k for k in keys if k != cfg.wrench_source.value]
    for i, flight_log in enumerate(logs):
        p = parts[i]
        x = p["x"][:, [p["features"].index(n) for n in names]]
        ok = (np.all(np.isfinite(p["u"]), 1) & np.all(np.isfinite(x), 1) & np.all(np.isfinite(p["y"]), 1)
              & np.all(np.isfinite(p["y_sm"]), 1))
        if "kinematic_lagged" in wkeys:  # the thrust-curve fit needs it on the same rows
            ok &= np.all(np.isfinite(p["wrenches"]["kinematic_lagged"]), 1)
        sat = ok & np.any((p["y"] <= m) | (p["y"] >= 1.0 - m), axis=1)
        masks.append(ok & ~sat)
        n_in_air, n_sat, n_invalid = n_in_air + int(ok.sum()), n_sat + int(sat.sum()), n_invalid + int((~ok).sum())
        info_logs.append({"path": flight_log.meta.path, "in_air_samples": int(len(x)),
                          "target_rate_hz": round(p["rate_hz"], 3), "grid_rate_hz": round(p["grid_rate_hz"], 3),
                          "notes": p["notes"], "valid": int(ok.sum())})
    N = int(sum(k.sum() for k in masks))
    n_m = parts[0]["y"].shape[1]
    u, x, y, t = np.empty((N, 4)), np.empty((N, len(names))), np.empty((N, n_m)), np.empty(N)
    y_sm, flight = np.empty((N, 2 * n_m)), np.empty(N, dtype=np.int64)
    wrenches = {k: np.empty((N, 4)) for k in wkeys}
    at = 0
    for i in range(len(logs)):
        p, keep = parts[i], masks[i]
        parts[i] = None  # free this log's arrays as soon as they are copied
        k = int(keep.sum())
        sl = slice(at, at + k)
        u[sl], y[sl], t[sl], y_sm[sl] = p["u"][keep], p["y"][keep], p["t_s"][keep], p["y_sm"][keep]
        x[sl] = p["x"][keep][:, [p["features"].index(n) for n in names]]
        flight[sl] = i
        for w in wkeys:
            wrenches[w][sl] = p["wrenches"][w][keep]
        at += k
        del p
    n_ok = len(u)
    if n_ok < cfg.min_samples:
        raise InsufficientDataError(
            f"only {n_ok} usable in-air samples ({n_in_air} in air, {n_sat} saturated) in "
            f"{len(logs)} log(s); need >= {cfg.min_samples}")
    saturated = np.zeros(n_ok, dtype=bool)
    info = {"logs": info_logs, "n_in_air": n_in_air, "n_saturated": n_sat, "n_usable": n_ok,
            "dropped_features": sorted(set(cfg.features) - set(names)), "n_invalid": n_invalid,
            "wrench_source_requested": requested.value, "wrench_source": cfg.wrench_source.value}
    wrenches[cfg.wrench_source.value] = u
    if "kinematic" in wrenches and "setpoint" in wrenches:
        info["wrench_comparison"] = {"a": "kinematic", "b": "setpoint",
                                     **compare_wrenches(wrenches["kinematic"], wrenches["setpoint"])}
    return MixerDataset(u, x, y, t, flight, saturated, names, [fl_.meta.path for fl_ in logs], cfg, info, y_sm,
                        wrenches)


# --- splits ------------------------------------------------------------------------------------------------------

def _assign(units: list[np.ndarray], fractions, rng) -> list[int]:
    """Greedy: shuffle units, fill test then val to their fractions of samples, the rest is train; every split
    gets at least one unit."""
    order = rng.permutation(len(units))
    total = sum(len(u) for u in units)
    label = [0] * len(units)
    k = 0
    for split, frac, reserve in ((2, fractions[2], 2), (1, fractions[1], 1)):
        got = 0
        while k < len(order) - reserve and (got == 0 or got < frac * total):
            if got and got + len(units[order[k]]) > 1.5 * frac * total:
                break
            label[order[k]] = split
            got += len(units[order[k]])
            k += 1
    return label


def split_indices(ds: MixerDataset, kind: SplitKind | str, seed: int = 0, fractions=(0.6, 0.2, 0.2),
                  block_s: float | None = None, guard_s: float = 1.0) -> tuple[dict[str, np.ndarray], dict]:
    """Indices for train/val/test. Random: the paper's 60/20/20. Flight: whole flights when there are at least
    three, else contiguous ``block_s`` segments with ``guard_s`` removed at every boundary between splits (the
    smoothing window and the vehicle's own dynamics make neighbouring samples nearly identical)."""
    kind = SplitKind(kind)
    rng = np.random.default_rng(seed)
    n = len(ds)
    if kind is SplitKind.RANDOM:
        perm = rng.permutation(n)
        a, b = int(fractions[0] * n), int((fractions[0] + fractions[1]) * n)
        idx = {"train": np.sort(perm[:a]), "val": np.sort(perm[a:b]), "test": np.sort(perm[b:])}
        return idx, {"kind": "random", "unit": "sample", "fractions": list(fractions),
                     "flights": {nm: [ds.flights[int(f)] for f in np.unique(ds.flight[v])] for nm, v in idx.items()}}
    flights = np.unique(ds.flight)
    if len(flights) >= 3:
        units = [np.flatnonzero(ds.flight == f) for f in flights]
        unit = "flight"
    else:
        units = []
        if block_s is None:  # about ten blocks, 2..10 s each
            span = sum(float(np.ptp(ds.t_s[ds.flight == f])) for f in flights)
            block_s = float(np.clip(span / 10.0, 2.0, 10.0))
        for f in flights:
            sel = np.flatnonzero(ds.flight == f)
            t = ds.t_s[sel]
            block = np.floor((t - t[0]) / block_s).astype(int)
            units += [sel[block == b] for b in np.unique(block)]
        unit = "segment"
        guard_s = min(guard_s, block_s / 4)  # a guard must not swallow a whole block
        if len(units) < 3:
            raise InsufficientDataError(f"cannot make a blocked split: {len(units)} segment(s) of {block_s:g} s")
    label = _assign(units, fractions, rng)
    which = np.empty(n, dtype=int)
    for lab, u in zip(label, units):
        which[u] = lab
    keep = np.ones(n, dtype=bool)
    if unit == "segment":
        for f in flights:
            sel = np.flatnonzero(ds.flight == f)
            change = np.flatnonzero(np.diff(which[sel]) != 0)
            for c in change:
                tb = 0.5 * (ds.t_s[sel[c]] + ds.t_s[sel[c + 1]])
                keep[sel[np.abs(ds.t_s[sel] - tb) < guard_s]] = False
    names = ("train", "val", "test")
    idx = {nm: np.flatnonzero((which == i) & keep) for i, nm in enumerate(names)}
    for nm in names:
        if idx[nm].size == 0:
            raise InsufficientDataError(f"blocked split left '{nm}' empty ({len(units)} {unit}s)")
    meta = {"kind": "flight", "unit": unit, "n_units": len(units), "guard_s": guard_s if unit == "segment" else 0.0,
            "units_per_split": {nm: int(sum(1 for lab in label if lab == i)) for i, nm in enumerate(names)}}
    meta.update(describe_split(ds, idx))
    return idx, meta


def describe_split(ds: MixerDataset, idx: dict[str, np.ndarray]) -> dict:
    """Which flights (log paths) and which time segments [log, t_start_s, t_end_s] each split holds."""
    flights, segments = {}, {}
    for nm, sel in idx.items():
        fl = np.unique(ds.flight[sel])
        flights[nm] = [ds.flights[int(f)] for f in fl]
        segs = []
        for f in fl:
            s = np.sort(sel[ds.flight[sel] == f])
            t = ds.t_s[s]
            if t.size == 0:
                continue
            step = np.median(np.diff(t)) if t.size > 1 else 0.0
            cut = np.flatnonzero(np.diff(t) > max(5 * step, 0.05)) + 1  # a jump in time: the next segment
            for a, b in zip(np.r_[0, cut], np.r_[cut, t.size]):
                segs.append([ds.flights[int(f)], round(float(t[a]), 3), round(float(t[b - 1]), 3)])
        segments[nm] = segs
    return {"flights": flights, "segments": segments}
