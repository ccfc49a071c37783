"""PX4 parameter meaning the recorder needs: int32 vs float typing, and which output channel carries which motor
at which PWM range (PWM_MAIN_FUNCn / PWM_MAIN_MINn / PWM_MAIN_MAXn, PX4 >= 1.13 control allocation)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from px4mix.errors import ConfigError
from px4mix.logs.px4.formats import ACTUATOR_FUNCTION_MOTOR1, OUTPUTS_MAX

DEFAULT_PWM_US = (1000, 2000)  # us: PX4's PWM_MAIN_MINn/MAXn defaults

# PX4 parameters of type int32 (bitmasks, counts, enums, booleans); every other float stays float
_INT_PARAM_RE = re.compile(
    r"^(CA_AIRFRAME|CA_METHOD|CA_ROTOR_COUNT|CA_R_REV|MC_AIRMODE|BAT\d?_N_CELLS|BAT\d_SOURCE|SYS_AUTOSTART|SYS_HITL"
    r"|SDLOG_PROFILE|SDLOG_MODE|MAV_SYS_ID|MAV_COMP_ID|MAV_TYPE|SIH_VEHICLE_T|PWM_(MAIN|AUX)_(FUNC|MIN|MAX|DIS|FAIL)\d+"
    r"|PWM_(MAIN|AUX)_(MIN|MAX|DISARMED|REV)|PWM_(MIN|MAX|DISARMED)|.*_EN)$"
)


def px4_param_value(name: str, value) -> int | float:
    """The typed value PX4 would log: int32 for integer parameters (by Python type or PX4 name), else float."""
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        return int(value)
    v = float(value)
    if _INT_PARAM_RE.match(name):
        if not v.is_integer():
            raise ConfigError(f"parameter {name}: PX4 stores it as int32 but the value is {value}")
        return int(v)
    return v


def configured_pwm_range(params: Mapping[str, float], channel: int) -> tuple[int, int] | None:
    """PWM range PX4 applies to output ``channel`` (0-based): PWM_MAIN_MINn/MAXn, else the pre-1.13 globals
    PWM_MAIN_MIN/MAX or PWM_MIN/MAX (a value <= 0, e.g. -1, means "not set"); None when nothing is set."""
    n = channel + 1
    lo, hi = float(params.get(f"PWM_MAIN_MIN{n}", -1)), float(params.get(f"PWM_MAIN_MAX{n}", -1))
    if lo > 0 or hi > 0:  # PX4 >= 1.13: per-channel, the other bound at its default
        lo, hi = (lo if lo > 0 else DEFAULT_PWM_US[0]), (hi if hi > 0 else DEFAULT_PWM_US[1])
        if hi <= lo:
            raise ConfigError(f"parameters PWM_MAIN_MIN{n}/MAX{n}: {lo:g} >= {hi:g} us")
        return int(lo), int(hi)
    for lo_key, hi_key in (("PWM_MAIN_MIN", "PWM_MAIN_MAX"), ("PWM_MIN", "PWM_MAX")):
        lo, hi = float(params.get(lo_key, -1)), float(params.get(hi_key, -1))
        if lo > 0 and hi > lo:
            return int(lo), int(hi)
    return None


@dataclass(frozen=True)
class MotorOutputs:
    channels: tuple[int, ...]  # 0-based output channel of motor 1..n
    pwm_min_us: tuple[int, ...]  # per motor
    pwm_max_us: tuple[int, ...]
    added_params: dict[str, int]  # parameters the log needs so a reader can undo the mapping


def motor_outputs(params: Mapping[str, float], n_motors: int, pwm_min: int | None, pwm_max: int | None) -> MotorOutputs:
    """Channels and PWM ranges for ``n_motors``: the PWM_MAIN_FUNCn motor functions when they place every motor,
    else motor i on channel i (FUNCn added). Ranges from the parameters when set, else ``pwm_min``/``pwm_max``
    (default 1000-2000 us); explicit pwm values that contradict set parameters are refused."""
    if n_motors > OUTPUTS_MAX:
        raise ConfigError(f"actuator_outputs.output: {n_motors} motors, PX4 logs at most {OUTPUTS_MAX} outputs")
    if (pwm_min is None) != (pwm_max is None):
        raise ConfigError("give both pwm_min and pwm_max, or neither")
    if pwm_min is not None and not (float(pwm_min).is_integer() and float(pwm_max).is_integer() and 0 < pwm_min < pwm_max):
        raise ConfigError(f"pwm_min/pwm_max must be integers with 0 < pwm_min < pwm_max, got {pwm_min}, {pwm_max}")
    motor_of = {}
    for k in range(OUTPUTS_MAX):
        f = int(float(params.get(f"PWM_MAIN_FUNC{k + 1}", 0)))
        if ACTUATOR_FUNCTION_MOTOR1 <= f < ACTUATOR_FUNCTION_MOTOR1 + n_motors:
            motor_of.setdefault(f - ACTUATOR_FUNCTION_MOTOR1, k)
    added: dict[str, int] = {}
    if len(motor_of) == n_motors:
        channels = tuple(motor_of[m] for m in range(n_motors))
    else:
        channels = tuple(range(n_motors))
        for k in channels:
            name, want = f"PWM_MAIN_FUNC{k + 1}", ACTUATOR_FUNCTION_MOTOR1 + k
            have = int(float(params.get(name, 0)))
            if have not in (0, want):
                raise ConfigError(f"parameter {name}={have} contradicts the recorder's {want} (motor {k + 1} on output "
                                  f"{k + 1}; the PWM_MAIN_FUNCn parameters place only {len(motor_of)} of {n_motors} motors)")
            if have != want:
                added[name] = want
    lows, highs = [], []
    for k in channels:
        configured = configured_pwm_range(params, k)
        if configured is not None and pwm_min is not None and configured != (int(pwm_min), int(pwm_max)):
            raise ConfigError(f"parameters give output {k + 1} {configured[0]}-{configured[1]} us, contradicting the recorder's "
                              f"pwm_min/pwm_max {int(pwm_min)}-{int(pwm_max)} us")
        lo, hi = configured or ((int(pwm_min), int(pwm_max)) if pwm_min is not None else DEFAULT_PWM_US)
        if configured is None:
            added[f"PWM_MAIN_MIN{k + 1}"], added[f"PWM_MAIN_MAX{k + 1}"] = lo, hi
        lows.append(lo)
        highs.append(hi)
    return MotorOutputs(channels, tuple(lows), tuple(highs), added)
