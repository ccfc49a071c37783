"""Helpers shared by the tlog, DataFlash and CSV readers: PWM normalisation, motor channels, damage reports.

PWM ranges and motor-channel maps come from the log's own parameters when it has them, in this order:
PX4 per-output ``PWM_MAIN_MINn/MAXn`` (PX4 >= 1.13), PX4 ``PWM_MAIN_MIN/MAX``, legacy PX4 ``PWM_MIN/MAX``,
ArduPilot ``MOT_PWM_MIN/MAX`` (0 means "use RC3"), ArduPilot ``RC3_MIN/MAX``; otherwise 1000-2000 us, stated
as an assumption. Motor channels come from ``PWM_MAIN_FUNCn`` (PX4: 101..112 = Motor 1..12) or
``SERVOn_FUNCTION`` (ArduPilot: 33..40 = motor 1..8, 82..85 = motor 9..12), else the first ``rotor_count``
outputs in the autopilot's default order.
"""

from __future__ import annotations

import warnings

import numpy as np

from px4mix.flightlog import FlightLog, FlightSegments, LogMetadata

DEFAULT_PWM_MIN_US = 1000.0  # us, the MAVLink/PX4/ArduPilot convention for a stopped motor at "armed idle 0"
DEFAULT_PWM_MAX_US = 2000.0  # us, full throttle in the same convention

_PWM_PAIRS = (
    ("PWM_MAIN_MIN", "PWM_MAIN_MAX"),  # PX4 < 1.13, all main outputs
    ("PWM_MIN", "PWM_MAX"),  # PX4 legacy
    ("MOT_PWM_MIN", "MOT_PWM_MAX"),  # ArduPilot (0/0 means: use RC3_MIN/MAX)
    ("RC3_MIN", "RC3_MAX"),  # ArduPilot throttle channel range, MOT_PWM_* fallback
)
def shown(text, limit: int = 60) -> str:
    """File content quoted in an error message: newlines and other control characters escaped and the text cut
    to ``limit`` characters, so the message stays one line whatever the file holds."""
    s = repr(str(text))[1:-1]
    return s if len(s) <= limit else s[:limit] + "..."


_ARDUPILOT_MOTOR_FUNCTIONS = {**{33 + k: k for k in range(8)}, **{82 + k: 8 + k for k in range(4)}}


class LogDamageWarning(UserWarning):
    """A log was partly damaged (truncated, garbage, bad checksums); it was read up to or around the damage."""


def report_damage(meta: LogMetadata, text: str) -> None:
    """Record damage in the log's metadata and emit a LogDamageWarning with the same text."""
    line = f"{meta.path}: {text}"
    meta.corruption.append(text)
    warnings.warn(line, LogDamageWarning, stacklevel=3)


def pwm_range(params: dict[str, float], channel: int) -> tuple[float, float, str]:
    """(min_us, max_us, where it came from) for output ``channel`` (0-based)."""
    n = channel + 1
    a, b = params.get(f"PWM_MAIN_MIN{n}"), params.get(f"PWM_MAIN_MAX{n}")
    if a is not None and b is not None and b > a > 0:
        return float(a), float(b), f"PWM_MAIN_MIN{n}/PWM_MAIN_MAX{n}"
    for lo, hi in _PWM_PAIRS:
        a, b = params.get(lo), params.get(hi)
        if a is not None and b is not None and b > a > 0:
            return float(a), float(b), f"{lo}/{hi}"
    return DEFAULT_PWM_MIN_US, DEFAULT_PWM_MAX_US, "default 1000-2000 us (no PWM range params in the log)"


def motor_channels(params: dict[str, float], n_channels: int, rotor_count: int | None) -> tuple[list[int], str]:
    """0-based output channels that drive motors 1..n, and how that was decided."""
    px4 = {int(v) - 101: k for k in range(n_channels) if 101 <= (v := params.get(f"PWM_MAIN_FUNC{k + 1}", 0)) <= 112}
    if px4:
        order = [px4[m] for m in sorted(px4)]
        return order, "PWM_MAIN_FUNCn motor functions"
    ap = {}
    for k in range(n_channels):
        f = int(params.get(f"SERVO{k + 1}_FUNCTION", -1))
        if f in _ARDUPILOT_MOTOR_FUNCTIONS:
            ap[_ARDUPILOT_MOTOR_FUNCTIONS[f]] = k
    if ap:
        return [ap[m] for m in sorted(ap)], "SERVOn_FUNCTION motor functions"
    if rotor_count:
        n = min(rotor_count, n_channels)
        return list(range(n)), f"first {n} outputs (rotor count {rotor_count}, default output order)"
    return [], "no rotor count or output-function params"


def normalise_pwm(pwm_us: np.ndarray, channels: list[int], params: dict[str, float]) -> tuple[np.ndarray, str]:
    """(N, len(channels)) normalised [0,1] commands from raw PWM columns, and a one-line assumption."""
    cols, sources = [], set()
    for c in channels:
        lo, hi, src = pwm_range(params, c)
        cols.append(np.clip((pwm_us[:, c] - lo) / (hi - lo), 0.0, 1.0))
        sources.add(f"{src} ({lo:g}-{hi:g} us)")
    return np.stack(cols, axis=1), "PWM normalised with " + "; ".join(sorted(sources)) + ", clipped to [0,1]"


def attach_segments(log: FlightLog) -> FlightLog:
    """Run flight segmentation (px4mix.logs.segmentation) if it is available; else leave empty segments."""
    try:
        from px4mix.logs.segmentation import segment_flight
    except ImportError:
        log.segments = FlightSegments()
        return log
    log.segments = segment_flight(log)
    return log
