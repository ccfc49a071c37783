"""FlightLog -> PX4 >= 1.14 ULog: canonical signals mapped onto PX4 topics (the inverse of px4mix.logs.ulog.reader).

Mapping (each topic at its primary signal's own sample times, optionally decimated by ``rates_hz``):

  position/velocity/acceleration_ned -> vehicle_local_position (x..az, heading = yaw of attitude_q) and
                                        vehicle_global_position (PX4 map projection about the home point)
  attitude_q                         -> vehicle_attitude.q
  angular_velocity (+ acceleration)  -> vehicle_angular_velocity.xyz / xyz_derivative
  specific_force                     -> vehicle_acceleration.xyz, sensor_combined (with angular_velocity)
  thrust_setpoint / torque_setpoint  -> vehicle_thrust_setpoint.xyz / vehicle_torque_setpoint.xyz
  motor_demand                       -> actuator_motors.control (unused entries NaN, as PX4 writes them)
  motor_output                       -> actuator_outputs.output in PWM us = pwm_min + (pwm_max - pwm_min) * cmd
                                        on the channels PWM_MAIN_FUNCn give the motors (else motor i on output
                                        i), with the range PWM_MAIN_MINn/MAXn set (else pwm_min/pwm_max, default
                                        1000-2000 us); missing FUNCn/MINn/MAXn are added (px4mix.logs.px4.params)
  distance_to_ground                 -> vehicle_local_position.dist_bottom (valid only where sampled; without
                                        it dist_bottom = -z, invalid)
  battery_voltage/current/scale      -> battery_status
  esc_rpm/voltage/current            -> esc_status.esc[i]
  landed / in_air                    -> vehicle_land_detected
  armed                              -> vehicle_status.arming_state (STANDBY 1 / ARMED 2)

Secondary signals of a topic are interpolated onto its primary's times (linear; quaternions by normalised lerp;
states by previous sample; NaN outside their span). Times: ``timestamp = start_timestamp_us + round(t_s * 1e6)``;
the ULog header carries ``start_timestamp_us`` (default 1 s, or later so that samples at t_s < 0 keep positive
timestamps; px4mix's reader puts t_s = 0 at the first sample at or after the header time, so a log whose signals
start at t_s = 0 reads back with identical times, otherwise shifted by its first sample time). Non-finite or
decreasing times are refused (ConfigError naming the topic), never sorted: FlightLog signals are sorted at
construction, so a decreasing clock is a producer bug. Absent quantities are written as PX4 writes invalid data
(NaN floats, cleared *_valid flags, current_a = -1, scale = -1).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from px4mix import __version__
from px4mix.errors import ConfigError
from px4mix.flightlog import FlightLog, LogMessage
from px4mix.logs.px4.formats import PX4_FORMATS, PX4_TOPIC_FORMATS, PX4_VER_SW_RELEASE, NavState
from px4mix.logs.px4.params import px4_param_value
from px4mix.logs.px4.tables import DEFAULT_HOME_LLA, SIGNAL_TOPIC, TopicTables  # noqa: F401 (SIGNAL_TOPIC re-exported)
from px4mix.logs.ulog.writer import ULogWriter

__all__ = ["PX4_TOPIC_FORMATS", "write_px4_ulog", "px4_param_value", "DEFAULT_HOME_LLA"]

_logger = logging.getLogger(__name__)

DEFAULT_START_US = 1_000_000  # boot time of t_s = 0; PX4 treats timestamp 0 as "never published"
WINDOW_S = 20.0  # data are written in time windows so the file is globally time-ordered with bounded memory
_STATE_FIELD = {"vehicle_land_detected": ("landed",), "vehicle_status": ("arming_state", "nav_state")}
# decimation keeps every change of these

_INFO_TYPES = {"ver_sw_release": "uint32_t", "sys_os_ver_release": "uint32_t", "ver_data_format": "uint32_t",
               "time_ref_utc": "int32_t"}


def write_px4_ulog(
    path: str | Path,
    log: FlightLog,
    params: Mapping[str, float],
    *,
    rates_hz: Mapping[str, float] | None = None,
    messages: Iterable[LogMessage | tuple] = (),
    pwm_min: int | None = None,
    pwm_max: int | None = None,
    info: Mapping[str, object] | None = None,
    home_lla: tuple[float, float, float] = DEFAULT_HOME_LLA,
    nav_state: NavState | Sequence[tuple[float, int]] = NavState.POSCTL,
    start_timestamp_us: int | None = None,
) -> Path:
    """Write ``log`` as a PX4 ULog at ``path`` (atomically); returns the path.

    ``params`` go to the parameter section (int32 or float as PX4 types them), plus the PWM_MAIN_* entries the
    motor outputs need. ``rates_hz`` caps a topic's rate (first sample per 1/rate slot; state topics keep every
    change; 0 omits the topic). ``messages`` (LogMessage or (t_s, level, text)) are logged after
    ``log.meta.messages``; ``log.meta.dropouts`` become dropout messages. ``info`` entries override the defaults
    (sys_name "PX4", ver_sw_release 1.15, ver_hw from log.meta.hardware ...). ``home_lla`` (deg, deg, m AMSL) is
    the local-position reference; ``nav_state`` the vehicle_status navigation state, or its timeline as
    (t_s, nav_state) changes (a replayed flight's mode changes; the first state also holds before its time).
    """
    rates = dict(rates_hz or {})
    for topic, rate in rates.items():
        if topic not in PX4_TOPIC_FORMATS:
            raise ConfigError(f"rates_hz: unknown topic '{topic}' (one of {', '.join(PX4_TOPIC_FORMATS)})")
        if not (np.isfinite(rate) and rate >= 0):
            raise ConfigError(f"rates_hz[{topic}]: rate must be >= 0 Hz, got {rate}")
    messages = list(messages)
    t_min_us = _earliest_us(log, messages)
    if start_timestamp_us is None:
        # t_s = 0 at DEFAULT_START_US, later if samples before t_s = 0 (latched states) need room above timestamp 0
        start_timestamp_us = max(DEFAULT_START_US, 1 - t_min_us)
    elif start_timestamp_us + t_min_us < 1:
        raise ConfigError(f"start_timestamp_us={start_timestamp_us}: the earliest sample ({t_min_us * 1e-6:.6f} s) "
                          f"would get a timestamp <= 0")
    if isinstance(nav_state, (int, np.integer)):
        nav = NavState(nav_state)
    else:  # a timeline of mode changes (px4mix.sim.replay)
        nav = tuple(sorted((float(t), NavState(int(v))) for t, v in nav_state)) or NavState.POSCTL
    builder = TopicTables(log, params, pwm_min, pwm_max, home_lla, nav, start_timestamp_us)
    tables = {}
    for topic, multi_id, cols in builder.build():
        rate = rates.get(topic)
        if rate == 0:
            continue
        if rate is not None:
            keep = _decimate(cols["timestamp"], rate, [cols[f] for f in _STATE_FIELD.get(topic, ())])
            cols = {k: (v[keep] if np.ndim(v) else v) for k, v in cols.items()}
        tables[(topic, multi_id)] = cols
    all_params = {k: px4_param_value(k, v) for k, v in params.items()}
    all_params.update(builder.extra_params)
    text = _messages(log, messages, start_timestamp_us)
    drops = [(_to_us(d.t_s, start_timestamp_us), d.duration_s) for d in log.meta.dropouts]

    with ULogWriter(path, start_timestamp_us=start_timestamp_us, formats=PX4_FORMATS.values()) as w:
        for key, value in _info(log, info).items():
            w.add_info(key, value, _INFO_TYPES.get(key))
        for name in sorted(all_params):
            w.add_parameter(name, all_params[name])
        _write_windows(w, tables, text, drops, start_timestamp_us)
    _logger.debug("wrote %s: %d topics", path, len(tables))
    return Path(path)


def _write_windows(w: ULogWriter, tables: dict, text: list, drops: list, start_us: int) -> None:
    """Data in time windows [start + k W, start + (k+1) W), one flush each, so the file is globally time-ordered
    with bounded memory; anything earlier joins the first window, anything later the last."""
    ids = {key: w.add_subscription(*key) for key in tables}
    ends = [int(c["timestamp"][-1]) for c in tables.values() if len(c["timestamp"])] + [t for t, _, _ in text]
    window_us = int(WINDOW_S * 1e6)
    n_windows = max(max(ends, default=start_us) - start_us, 0) // window_us + 1
    edges = start_us + window_us * np.arange(1, n_windows, dtype=np.int64)
    splits = {key: np.r_[0, np.searchsorted(c["timestamp"], edges), len(c["timestamp"])] for key, c in tables.items()}
    text_window = np.searchsorted(edges, [t for t, _, _ in text], side="right")
    drop_window = np.searchsorted(edges, [t for t, _ in drops], side="right")
    for k in range(n_windows):
        for key, cols in tables.items():
            i0, i1 = splits[key][k], splits[key][k + 1]
            if i1 > i0:
                w.write_data(ids[key], {f: (v[i0:i1] if np.ndim(v) else v) for f, v in cols.items()})
        for (t_us, level, msg), kw in zip(text, text_window):
            if kw == k:
                w.add_logged_string(level, msg, t_us)
        for (t_us, duration_s), kw in zip(drops, drop_window):
            if kw == k:
                ms = int(round(duration_s * 1e3))
                while ms > 0xFFFF:  # a dropout message holds at most 65535 ms
                    w.add_dropout(0xFFFF, t_us)
                    ms -= 0xFFFF
                w.add_dropout(ms, t_us)
        w.flush()


def _earliest_us(log: FlightLog, messages: list) -> int:
    """Earliest time (us from t_s = 0) of any sample, message or dropout; 0 if none is earlier."""
    firsts = [np.nanmin(s.t_s) for s in log.signals.values() if len(s) and np.isfinite(s.t_s).any()]
    firsts += [m.t_s if isinstance(m, LogMessage) else m[0] for m in list(log.meta.messages) + messages]
    firsts += [d.t_s for d in log.meta.dropouts]
    firsts = [t for t in firsts if np.isfinite(t)]
    return min(0, int(round(min(firsts, default=0.0) * 1e6)))


def _to_us(t_s: float, start_us: int) -> int:
    if not np.isfinite(t_s):
        raise ConfigError(f"non-finite time {t_s}")
    return int(start_us + round(float(t_s) * 1e6))


def _messages(log: FlightLog, extra: Iterable, start_us: int) -> list[tuple[int, str, str]]:
    out = []
    for m in list(log.meta.messages) + list(extra):
        t_s, level, text = (m.t_s, m.level, m.text) if isinstance(m, LogMessage) else m
        if not np.isfinite(t_s):
            raise ConfigError(f"logged message '{str(text)[:40]}': non-finite time {t_s}")
        out.append((_to_us(t_s, start_us), _LEVEL_ALIASES.get(str(level).upper(), level), str(text)))
    return out


_LEVEL_ALIASES = {"WARN": "WARNING", "ERR": "ERROR", "CRIT": "CRITICAL", "EMERG": "EMERGENCY"}


def _info(log: FlightLog, info: Mapping | None) -> dict:
    out = {
        "sys_name": "PX4",
        "ver_sw": f"px4mix-{__version__}",
        "ver_sw_release": PX4_VER_SW_RELEASE,
        "ver_hw": log.meta.hardware or "PX4MIX_SIM",
        "sys_toolchain": "px4mix",
        "sys_uuid": "px4mix-sim",
        "time_ref_utc": 0,
    }
    out.update(info or {})
    return out


def _decimate(t_us: np.ndarray, rate_hz: float, state_cols: Iterable[np.ndarray] = ()) -> np.ndarray:
    """Keep the first sample in each 1/rate slot (and every sample where a state column changes)."""
    if t_us.size == 0:
        return np.zeros(0, dtype=bool)
    slot = np.floor((t_us - t_us[0]).astype(np.float64) * (rate_hz / 1e6) + 1e-9)
    keep = np.r_[True, slot[1:] != slot[:-1]]
    for c in state_cols:
        c = np.asarray(c)
        if c.ndim:
            keep[1:] |= c[1:] != c[:-1]
    return keep
