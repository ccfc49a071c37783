"""FlightLog: the one canonical flight log every reader produces and every later stage consumes.

Time is float64 seconds from log start (``t_s``); values are SI; world NED, body FRD, quaternions w-first.
Each Signal keeps its own sample times and its source (topic or message and instance). ``resample`` puts
signals on a common time base with explicit rules and reports the gaps it refused to interpolate across.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError, LogFormatError


class SignalName(str, enum.Enum):
    POSITION_NED = "position_ned"
    VELOCITY_NED = "velocity_ned"
    ACCELERATION_NED = "acceleration_ned"
    ATTITUDE_Q = "attitude_q"
    EULER = "euler"
    ANGULAR_VELOCITY = "angular_velocity_frd"
    ANGULAR_ACCELERATION = "angular_acceleration_frd"
    SPECIFIC_FORCE = "specific_force_frd"
    MOTOR_DEMAND = "motor_demand"
    MOTOR_OUTPUT = "motor_output"
    THRUST_SETPOINT = "thrust_setpoint"
    TORQUE_SETPOINT = "torque_setpoint"
    BATTERY_VOLTAGE = "battery_voltage"
    BATTERY_CURRENT = "battery_current"
    BATTERY_SCALE = "battery_scale"
    ESC_RPM = "esc_rpm"
    ESC_VOLTAGE = "esc_voltage"
    ESC_CURRENT = "esc_current"
    ARMED = "armed"
    LANDED = "landed"
    IN_AIR = "in_air"
    DISTANCE_TO_GROUND = "distance_to_ground"
    WRENCH_SETPOINT = "wrench_setpoint_frd"
    MOTOR_THRUST_SETPOINT = "motor_thrust_setpoint"

    def __str__(self) -> str:  # so f-strings and JSON show the plain name
        return self.value


@dataclass(frozen=True)
class SignalSpec:
    units: str
    columns: tuple[str, ...] | None  # None: one column per motor/ESC, named m0, m1, ...
    description: str
    kind: str = "continuous"  # "continuous", "quaternion" or "state" (booleans/modes: never interpolated)


XYZ = ("x", "y", "z")
SIGNAL_SPECS: dict[SignalName, SignalSpec] = {
    SignalName.POSITION_NED: SignalSpec("m", ("north", "east", "down"), "local position, world NED"),
    SignalName.VELOCITY_NED: SignalSpec("m/s", ("north", "east", "down"), "velocity, world NED"),
    SignalName.ACCELERATION_NED: SignalSpec("m/s^2", ("north", "east", "down"), "kinematic acceleration, world NED"),
    SignalName.ATTITUDE_Q: SignalSpec("1", ("w", "x", "y", "z"), "attitude quaternion FRD->NED, w first", "quaternion"),
    SignalName.EULER: SignalSpec("rad", ("roll", "pitch", "yaw"), "ZYX Euler angles"),
    SignalName.ANGULAR_VELOCITY: SignalSpec("rad/s", XYZ, "body rates, FRD"),
    SignalName.ANGULAR_ACCELERATION: SignalSpec("rad/s^2", XYZ, "body angular acceleration, FRD"),
    SignalName.SPECIFIC_FORCE: SignalSpec("m/s^2", XYZ, "accelerometer specific force, FRD (about -g z at rest)"),
    SignalName.MOTOR_DEMAND: SignalSpec("1", None, "thrust-linear motor demand [0,1] (actuator_motors)"),
    SignalName.MOTOR_OUTPUT: SignalSpec("1", None, "command the ESC receives, normalised [0,1] (PWM or ESC units)"),
    SignalName.THRUST_SETPOINT: SignalSpec("1", XYZ, "normalised thrust setpoint, body FRD (z < 0 is up)"),
    SignalName.TORQUE_SETPOINT: SignalSpec("1", XYZ, "normalised torque setpoint, body FRD"),
    SignalName.BATTERY_VOLTAGE: SignalSpec("V", ("v",), "battery voltage"),
    SignalName.BATTERY_CURRENT: SignalSpec("A", ("a",), "battery current"),
    SignalName.BATTERY_SCALE: SignalSpec("1", ("scale",), "PX4 battery thrust scale"),
    SignalName.ESC_RPM: SignalSpec("rpm", None, "ESC reported rotor speed"),
    SignalName.ESC_VOLTAGE: SignalSpec("V", None, "ESC reported voltage"),
    SignalName.ESC_CURRENT: SignalSpec("A", None, "ESC reported current"),
    SignalName.ARMED: SignalSpec("bool", ("armed",), "armed state", "state"),
    SignalName.LANDED: SignalSpec("bool", ("landed",), "land detector: landed", "state"),
    SignalName.IN_AIR: SignalSpec("bool", ("in_air",), "in air (land detector or inferred)", "state"),
    SignalName.DISTANCE_TO_GROUND: SignalSpec("m", ("dist",), "distance to ground"),
    SignalName.WRENCH_SETPOINT: SignalSpec(
        "N, N m", ("fz", "mx", "my", "mz"), "commanded body force along z and moments in SI, FRD (fz < 0 is up)"),
    SignalName.MOTOR_THRUST_SETPOINT: SignalSpec("N", None, "per-motor commanded thrust in N"),
}


@dataclass(frozen=True)
class Signal:
    """One signal: its own sample times, values (N, k), column names, units and where it came from."""

    name: SignalName
    t_s: np.ndarray
    values: np.ndarray
    source: str
    columns: tuple[str, ...]
    units: str

    @classmethod
    def make(cls, name: SignalName | str, t_s, values, source: str) -> "Signal":
        """Build a signal, validating shape and time; drops rows with non-finite time and sorts by time."""
        name = SignalName(name)
        spec = SIGNAL_SPECS[name]
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 1:
            v = v[:, None]
        if v.shape[0] != t.shape[0]:
            raise LogFormatError(f"{source}: {name}: {t.shape[0]} times but {v.shape[0]} samples")
        keep = np.isfinite(t)
        if not keep.all():
            t, v = t[keep], v[keep]
        if t.size and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        columns = spec.columns if spec.columns is not None else tuple(f"m{i}" for i in range(v.shape[1]))
        if len(columns) != v.shape[1]:
            raise LogFormatError(f"{source}: {name}: expected {len(columns)} columns, got {v.shape[1]}")
        t.setflags(write=False)
        v.setflags(write=False)
        return cls(name, t, v, source, tuple(columns), spec.units)

    def __len__(self) -> int:
        return self.t_s.shape[0]

    @property
    def rate_hz(self) -> float:
        """Median sample rate (robust to dropouts); 0 for fewer than two samples."""
        if len(self) < 2:
            return 0.0
        dt = np.diff(self.t_s)
        dt = dt[dt > 0]
        return float(1.0 / np.median(dt)) if dt.size else 0.0

    def window(self, t0_s: float, t1_s: float) -> "Signal":
        sel = (self.t_s >= t0_s) & (self.t_s <= t1_s)
        return dataclasses.replace(self, t_s=self.t_s[sel], values=self.values[sel])


@dataclass(frozen=True)
class LogMessage:
    t_s: float
    level: str
    text: str


@dataclass(frozen=True)
class Dropout:
    t_s: float
    duration_s: float


@dataclass
class LogMetadata:
    path: str
    source_format: str  # "ulog", "tlog", "dataflash", "csv"
    autopilot: str = "unknown"  # "px4", "ardupilot", "unknown"
    autopilot_version: str | None = None
    hardware: str | None = None
    vehicle_type: str = "unknown"  # "multicopter", "fixed_wing", "vtol", "ground", "unknown"
    rotor_count: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    messages: list[LogMessage] = field(default_factory=list)
    dropouts: list[Dropout] = field(default_factory=list)
    corruption: list[str] = field(default_factory=list)
    assumptions: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    header_duration_s: float | None = None
    start_time_utc_s: float | None = None
    extra: dict = field(default_factory=dict)


Interval = tuple[float, float]


@dataclass
class FlightSegments:
    """Armed and in-air intervals; ``in_air_source`` says how in-air was decided."""

    armed: list[Interval] = field(default_factory=list)
    in_air: list[Interval] = field(default_factory=list)
    in_air_source: str = "none"  # "land_detector", "inferred", "none"
    fixed_wing: list[Interval] = field(default_factory=list)  # VTOL flying as a fixed wing (not multicopter data)

    @property
    def takeoffs_s(self) -> list[float]:
        return [a for a, _ in self.in_air]

    @property
    def landings_s(self) -> list[float]:
        return [b for _, b in self.in_air]

    @property
    def in_air_s(self) -> float:
        return float(sum(b - a for a, b in self.in_air))

    def in_air_mask(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        mask = np.zeros(t.shape, dtype=bool)
        for a, b in self.in_air:
            mask |= (t >= a) & (t <= b)
        return mask

    def multicopter_in_air_mask(self, t_s: np.ndarray) -> np.ndarray:
        """In the air and not a VTOL flying as a fixed wing: the samples a multicopter mixer applies to."""
        t = np.asarray(t_s, dtype=float)
        mask = self.in_air_mask(t)
        for a, b in self.fixed_wing:
            mask &= ~((t >= a) & (t <= b))
        return mask


@dataclass(frozen=True)
class Gap:
    signal: str
    t0_s: float
    t1_s: float


@dataclass
class Resampled:
    """Signals on one time base; values NaN where a gap or the signal's end made interpolation unsafe."""

    t_s: np.ndarray
    data: dict[SignalName, np.ndarray]
    columns: dict[SignalName, tuple[str, ...]]
    gaps: list[Gap]
    method: str
    max_gap_s: float

    def to_frame(self) -> "pd.DataFrame":  # noqa: F821 (pandas loads on demand: most commands never need it)
        import pandas as pd

        cols = {"t_s": self.t_s}
        for name, values in self.data.items():
            for j, col in enumerate(self.columns[name]):
                cols[f"{name.value}.{col}"] = values[:, j]
        return pd.DataFrame(cols)

    def valid_rows(self, names: Iterable[SignalName] | None = None) -> np.ndarray:
        names = list(self.data) if names is None else [SignalName(n) for n in names]
        ok = np.ones(self.t_s.shape, dtype=bool)
        for n in names:
            ok &= np.all(np.isfinite(self.data[n]), axis=1)
        return ok


RESAMPLE_METHODS = ("linear", "previous", "nearest")


@dataclass
class FlightLog:
    signals: dict[SignalName, Signal]
    meta: LogMetadata
    segments: FlightSegments = field(default_factory=FlightSegments)

    def has(self, name: SignalName | str) -> bool:
        return SignalName(name) in self.signals

    def __getitem__(self, name: SignalName | str) -> Signal:
        name = SignalName(name)
        if name not in self.signals:
            available = ", ".join(s.value for s in self.signals) or "none"
            raise InsufficientDataError(f"{self.meta.path}: signal '{name.value}' not in log (available: {available})")
        return self.signals[name]

    def add(self, signal: Signal) -> None:
        self.signals[signal.name] = signal

    @property
    def duration_s(self) -> float:
        ends = [s.t_s[-1] for s in self.signals.values() if len(s)]
        return float(max(ends)) if ends else 0.0

    def summary(self) -> list[dict]:
        """Availability report: one entry per signal with rate, sample count and source."""
        return [
            {
                "name": s.name.value,
                "rate_hz": round(s.rate_hz, 3),
                "n": len(s),
                "source": s.source,
                "units": s.units,
                "columns": list(s.columns),
            }
            for s in self.signals.values()
        ]

    def resample(
        self,
        names: Sequence[SignalName | str] | None = None,
        *,
        rate_hz: float | None = None,
        t_s: np.ndarray | None = None,
        method: str = "linear",
        max_gap_s: float = 0.25,
        t_range_s: Interval | None = None,
    ) -> Resampled:
        """Resample signals onto ``t_s`` or a uniform grid at ``rate_hz``.

        Rules: no extrapolation past a signal's first/last sample; no interpolation between two samples more
        than ``max_gap_s`` apart (those times become NaN and are reported as gaps); state signals (armed,
        landed, in_air) always use the previous sample; quaternions interpolate by normalised lerp with sign
        continuity.
        """
        if method not in RESAMPLE_METHODS:
            raise ConfigError(f"resample method '{method}' not one of {RESAMPLE_METHODS}")
        if not (max_gap_s > 0):
            raise ConfigError(f"max_gap_s must be > 0, got {max_gap_s}")
        names = [SignalName(n) for n in (names if names is not None else list(self.signals))]
        sigs = [self[n] for n in names]
        if t_s is None:
            if rate_hz is None or not (rate_hz > 0) or not np.isfinite(rate_hz):
                raise ConfigError(f"resample needs rate_hz > 0 or explicit times, got rate_hz={rate_hz}")
            if t_range_s is None:
                spans = [(s.t_s[0], s.t_s[-1]) for s in sigs if len(s)]
                if not spans:
                    raise InsufficientDataError(f"{self.meta.path}: no samples to resample")
                t_range_s = (max(a for a, _ in spans), min(b for _, b in spans))
                if t_range_s[1] < t_range_s[0]:
                    t_range_s = (min(a for a, _ in spans), max(b for _, b in spans))
            n = int(np.floor((t_range_s[1] - t_range_s[0]) * rate_hz + 1e-9)) + 1
            t_s = t_range_s[0] + np.arange(max(n, 0)) / rate_hz
        t_s = np.asarray(t_s, dtype=float)
        data, columns, gaps = {}, {}, []
        for s in sigs:
            kind = SIGNAL_SPECS[s.name].kind
            m = "previous" if kind == "state" else method
            values, sig_gaps = interpolate_signal(s.t_s, s.values, t_s, m, max_gap_s, quaternion=kind == "quaternion")
            data[s.name] = values
            columns[s.name] = s.columns
            gaps.extend(Gap(s.name.value, a, b) for a, b in sig_gaps)
        return Resampled(t_s, data, columns, gaps, method, max_gap_s)


def interpolate_signal(
    t_src: np.ndarray,
    v_src: np.ndarray,
    t_dst: np.ndarray,
    method: str,
    max_gap_s: float,
    quaternion: bool = False,
) -> tuple[np.ndarray, list[Interval]]:
    """Interpolate (N, k) samples onto t_dst with the gap rules of FlightLog.resample; returns (values, gaps)."""
    out = np.full((t_dst.shape[0], v_src.shape[1]), np.nan)
    n = t_src.shape[0]
    if n == 0 or t_dst.size == 0:
        return out, []
    dt = np.diff(t_src)
    gap_idx = np.flatnonzero(dt > max_gap_s)
    gaps = [(float(t_src[i]), float(t_src[i + 1])) for i in gap_idx]
    # index of the last source sample at or before each destination time
    right = np.searchsorted(t_src, t_dst, side="right")
    left = right - 1
    inside = (t_dst >= t_src[0]) & (t_dst <= t_src[-1])
    if method == "previous":
        ok = left >= 0
        li = np.clip(left, 0, n - 1)
        ok &= (t_dst - t_src[li]) <= max_gap_s
        ok &= t_dst <= t_src[-1] + max_gap_s
        out[ok] = v_src[li[ok]]
        return out, gaps
    li = np.clip(left, 0, n - 1)
    ri = np.clip(right, 0, n - 1)
    span = t_src[ri] - t_src[li]
    ok = inside & ((span <= max_gap_s) | (t_dst == t_src[li]))  # a source time is exact even beside a gap
    if method == "nearest":
        pick = np.where(np.abs(t_dst - t_src[li]) <= np.abs(t_src[ri] - t_dst), li, ri)
        out[ok] = v_src[pick[ok]]
        return out, gaps
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(span > 0, (t_dst - t_src[li]) / np.where(span > 0, span, 1.0), 0.0)
    a = v_src[li]
    b = v_src[ri]
    if quaternion:
        flip = np.sum(a * b, axis=1) < 0
        b = np.where(flip[:, None], -b, b)
    vals = a + (b - a) * w[:, None]
    if quaternion:
        vals = vals / np.linalg.norm(vals, axis=1, keepdims=True)
    out[ok] = vals[ok]
    return out, gaps
