"""PX4 motor commands: ``actuator_motors`` -> motor_demand, and the ``actuator_outputs`` channels that drive the
motors -> motor_output normalised to [0, 1].

Which instance and channels carry the motors
  Every actuator_outputs instance is a candidate (an instance written by two drivers, told apart by
  ``noutputs``, is split into one candidate per ``noutputs`` value). While armed, a motor channel moves with
  the collective thrust command (actuator_motors mean, -vehicle_thrust_setpoint.z or actuator_controls_0[3]);
  servo and idle channels do not. The candidate with the most channels correlating (Pearson r > 0.3) with
  the collective wins. Within it, PX4 >= 1.13 function parameters (PWM_MAIN_FUNCn / UAVCAN_EC_FUNCn, 101..112
  = motor 1..12) give the channel of each motor; otherwise the best-correlating ``rotor_count`` channels,
  in channel order, are motors 1..n. Logs that never armed fall back to the function parameters or to
  channels 1..n of instance 0, stated as an assumption.

Normalisation
  PWM (values <= 2500): (us - min) / (max - min) with min/max from PWM_MAIN_MINn/MAXn (per channel, > 0),
  PWM_MAIN_MIN/MAX, PWM_MIN/PWM_MAX, else 1000-2000 us. A range the armed data contradict (5th percentile
  more than 50 us below min) is replaced by 1000-2000 us with a warning. Clipped to [0, 1]: the disarmed
  value (PWM_MAIN_DISARM, typically 900 us) becomes 0.
  UAVCAN ESC raw commands (values > 2500): (value - UAVCAN_EC_MINn) / (UAVCAN_EC_MAXn - UAVCAN_EC_MINn) with
  PX4 >= 1.13's per-output limits, else value / 8191, the full scale of uavcan.equipment.esc.RawCommand
  (14-bit signed, max 8191) that PX4's UAVCAN ESC driver outputs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from px4mix.flightlog import Signal, SignalName, interpolate_signal
from px4mix.logs.px4.topics import Mapped, Topics, get

PWM_MAX_PLAUSIBLE_US = 2500.0  # above this an output cannot be a PWM pulse width (PX4 clamps PWM to 2150 us)
UAVCAN_RAW_FULL_SCALE = 8191.0  # uavcan.equipment.esc.RawCommand max (PX4 src/drivers/uavcan/actuators/esc.hpp)
DEFAULT_PWM_US = (1000.0, 2000.0)  # us: the PX4/MAVLink convention when no range parameter applies
MOTOR_CORRELATION_MIN = 0.3  # Pearson r with the collective above which a channel is taken for a motor
PWM_RANGE_TOLERANCE_US = 50.0  # how far armed outputs may sit below the configured minimum


@dataclass(frozen=True)
class _Candidate:
    label: str
    instance: int
    t_s: np.ndarray
    values: np.ndarray  # (N, channels) raw output values

    @property
    def raw_esc(self) -> bool:
        return bool(np.nanmax(self.values, initial=0.0) > PWM_MAX_PLAUSIBLE_US)


def _candidates(topics: Topics) -> list[_Candidate]:
    out = []
    for t in topics.get("actuator_outputs", []):
        chans = [k for k in range(16) if f"output[{k}]" in t.fields]
        if not chans or not len(t):
            continue
        values = t.cols(*[f"output[{k}]" for k in chans])
        groups = np.unique(t.fields["noutputs"]) if "noutputs" in t.fields else np.array([-1])
        if groups.size == 1:
            out.append(_Candidate(t.label, t.instance, t.t_s, values))
            continue
        for g in groups:
            sel = t.fields["noutputs"] == g
            if sel.sum() >= 2:
                out.append(_Candidate(f"{t.label} (noutputs={int(g)})", t.instance, t.t_s[sel], values[sel]))
    return out


def _collective(topics: Topics, n: int | None) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t_s, (N, 4) [collective, roll, pitch, yaw] command, source); torque columns NaN when not logged."""
    thr, tor = get(topics, "vehicle_thrust_setpoint"), get(topics, "vehicle_torque_setpoint")
    ac = get(topics, "actuator_controls_0")
    if thr is not None and "xyz[2]" in thr.fields:
        t, c, src = thr.t_s, -thr.col("xyz[2]"), thr.label
    elif ac is not None and "control[3]" in ac.fields:
        t, c, src = ac.t_s, ac.col("control[3]"), ac.label
    else:
        am = get(topics, "actuator_motors")
        keys = [f"control[{i}]" for i in range(n or 0) if am is not None and f"control[{i}]" in am.fields]
        if not keys:
            return None
        t, c, src = am.t_s, np.nan_to_num(am.cols(*keys)).mean(axis=1), am.label
    torque = np.full((t.size, 3), np.nan)
    if tor is not None and tor.has("xyz[0]", "xyz[1]", "xyz[2]"):
        torque, _ = interpolate_signal(tor.t_s, tor.cols("xyz[0]", "xyz[1]", "xyz[2]"), t, "linear", np.inf)
    elif ac is not None and ac.has("control[0]", "control[1]", "control[2]"):
        torque, _ = interpolate_signal(ac.t_s, ac.cols("control[0]", "control[1]", "control[2]"), t, "linear", np.inf)
    return t, np.column_stack([c, torque]), src


def _armed_mask(out: Mapped, t_s: np.ndarray) -> np.ndarray:
    armed = next((s for s in out.signals if s.name == SignalName.ARMED), None)
    if armed is None or not len(armed):
        return np.ones(t_s.shape, dtype=bool)
    v, _ = interpolate_signal(armed.t_s, armed.values, t_s, "previous", np.inf)
    return np.nan_to_num(v[:, 0]) > 0.5


def _scores(c: _Candidate, ref, armed: np.ndarray) -> np.ndarray:
    """Per channel, while armed: partial correlation with the collective given the torque commands (a motor
    follows the collective whatever the torques; a servo does not), or plain correlation without torques;
    0 for channels that do not move."""
    scores = np.zeros(c.values.shape[1])
    if armed.sum() < 5:
        return scores
    x = np.nan_to_num(c.values[armed])
    moving = np.ptp(x, axis=0) > 1e-6 * np.maximum(1.0, np.max(np.abs(x), axis=0))
    if not moving.any():
        return scores
    if ref is None:
        return moving.astype(float) * 0.5
    r, _ = interpolate_signal(ref[0], ref[1], c.t_s[armed], "linear", np.inf)
    ok = np.isfinite(r[:, 0])
    if ok.sum() < 8 or np.std(r[ok, 0]) == 0:
        return moving.astype(float) * 0.5
    coll = r[ok, 0]
    x = x[ok]
    tq = r[ok, 1:]
    if np.all(np.isfinite(tq)) and ok.sum() > 12:
        basis = np.column_stack([np.ones(ok.sum()), tq])
        coll = coll - basis @ np.linalg.lstsq(basis, coll, rcond=None)[0]
        x = x - basis @ np.linalg.lstsq(basis, x, rcond=None)[0]
    cc = coll - coll.mean()
    xc = x - x.mean(axis=0)
    denom = np.sqrt(np.sum(xc * xc, axis=0) * np.sum(cc * cc))
    ok = moving & (denom > 0)
    scores[ok] = (cc @ xc[:, ok]) / denom[ok]
    return scores


def _function_map(params: dict[str, float], prefix: str, n_channels: int) -> list[int] | None:
    """Channels of motors 1..n from PX4 output-function parameters (101 = Motor 1), or None."""
    motors = {}
    for k in range(n_channels):
        f = int(params.get(f"{prefix}{k + 1}", 0) or 0)
        if 101 <= f <= 112:
            motors[f - 101] = k
    if not motors or sorted(motors) != list(range(len(motors))):
        return None
    return [motors[m] for m in range(len(motors))]


def _pwm_range(params: dict[str, float], channel: int) -> tuple[float, float, str]:
    n = channel + 1
    for lo_key, hi_key in ((f"PWM_MAIN_MIN{n}", f"PWM_MAIN_MAX{n}"), ("PWM_MAIN_MIN", "PWM_MAIN_MAX"),
                           ("PWM_MIN", "PWM_MAX")):
        lo, hi = params.get(lo_key, -1), params.get(hi_key, -1)
        if lo > 0 and hi > lo:
            return float(lo), float(hi), f"{lo_key}/{hi_key}"
    return DEFAULT_PWM_US[0], DEFAULT_PWM_US[1], "default 1000-2000 us (no PWM range parameters)"


def _normalise(c: _Candidate, chans: list[int], params, armed: np.ndarray, out: Mapped) -> np.ndarray:
    raw = c.values[:, chans]
    if c.raw_esc:
        lo = np.array([params.get(f"UAVCAN_EC_MIN{k + 1}", 0.0) for k in chans], dtype=float)
        hi = np.array([params.get(f"UAVCAN_EC_MAX{k + 1}", UAVCAN_RAW_FULL_SCALE) for k in chans], dtype=float)
        if np.any(hi <= lo):
            lo, hi = np.zeros(len(chans)), np.full(len(chans), UAVCAN_RAW_FULL_SCALE)
        rule = ("(value - UAVCAN_EC_MINn) / (UAVCAN_EC_MAXn - UAVCAN_EC_MINn)" if f"UAVCAN_EC_MAX{chans[0] + 1}" in params
                else f"value / {UAVCAN_RAW_FULL_SCALE:.0f} (RawCommand full scale)")
        out.assumptions.append(f"motor_output: {c.label} carries UAVCAN ESC raw commands; normalised as {rule}")
        return np.clip((raw - lo) / (hi - lo), 0.0, 1.0)
    norm = np.empty_like(raw)
    used = set()
    for j, ch in enumerate(chans):
        lo, hi, src = _pwm_range(params, ch)
        armed_vals = raw[armed, j]
        if armed_vals.size >= 5 and lo != DEFAULT_PWM_US[0] and np.percentile(armed_vals, 5) < lo - PWM_RANGE_TOLERANCE_US:
            text = (f"motor_output: {src}={lo:.0f}/{hi:.0f} us contradicts the outputs logged while armed "
                    f"(down to {np.min(armed_vals):.0f} us); used 1000-2000 us")
            if text not in out.warnings:
                out.warnings.append(text)
            lo, hi = DEFAULT_PWM_US
            src = "default 1000-2000 us (logged range parameters contradicted by the data)"
        used.add(re.sub(r"(MIN|MAX)\d+", r"\1n", src))
        norm[:, j] = np.clip((raw[:, j] - lo) / (hi - lo), 0.0, 1.0)
    out.assumptions.append(f"motor_output: PWM normalised with {'; '.join(sorted(used))}, clipped to [0, 1]")
    return norm


def motor_signals(topics: Topics, params: dict[str, float], out: Mapped) -> None:
    """Add motor_demand and motor_output to ``out``; sets out.rotor_count when the parameters did not."""
    am = get(topics, "actuator_motors")
    cands = _candidates(topics)
    ref = _collective(topics, out.rotor_count or 4)
    scored = []
    for c in cands:
        armed = _armed_mask(out, c.t_s)
        scored.append((c, armed, _scores(c, ref, armed)))
    n_motor_like = max((int((s > MOTOR_CORRELATION_MIN).sum()) for _, _, s in scored), default=0)
    if out.rotor_count is None and n_motor_like >= 3:
        out.rotor_count = n_motor_like
        out.assumptions.append(f"rotor count {n_motor_like} inferred from actuator_outputs channels that follow the thrust")
    n = out.rotor_count

    if am is not None and n:
        keys = [f"control[{i}]" for i in range(n)]
        if am.has(*keys):
            demand = np.nan_to_num(am.cols(*keys), nan=0.0)
            out.signals.append(Signal.make(SignalName.MOTOR_DEMAND, am.t_s, demand,
                                           f"{am.label} control[0..{n - 1}] (NaN = stopped -> 0)"))
    if not scored or not n:
        return

    def pick(c: _Candidate, s: np.ndarray) -> tuple[list[int] | None, str]:
        prefix = "UAVCAN_EC_FUNC" if c.raw_esc else "PWM_MAIN_FUNC"
        fmap = _function_map(params, prefix, c.values.shape[1])
        if fmap is not None and len(fmap) >= n and max(fmap[:n]) < c.values.shape[1]:
            return fmap[:n], f"{prefix}n motor functions"
        good = [k for k in np.argsort(-s, kind="stable") if s[k] > MOTOR_CORRELATION_MIN][:n]
        if len(good) == n:
            return sorted(int(k) for k in good), "channels following the collective thrust"
        return None, ""

    best = None
    for c, armed, s in scored:
        chans, why = pick(c, s)
        if chans is None:
            continue
        key = (float(np.sum(s[chans] > MOTOR_CORRELATION_MIN)), float(np.mean(s[chans])))
        if best is None or key > best[0]:
            best = (key, c, armed, chans, why)
    if best is None:
        c, armed, _ = scored[0]
        if c.values.shape[1] < n:
            out.warnings.append(f"motor_output: no actuator_outputs instance has {n} motor channels")
            return
        chans, why = list(range(n)), "no armed motor activity: assumed channels 1..n"
    else:
        _, c, armed, chans, why = best
    values = _normalise(c, chans, params, armed, out)
    ch_text = ",".join(str(k + 1) for k in chans)
    out.signals.append(Signal.make(SignalName.MOTOR_OUTPUT, c.t_s, values, f"{c.label} output channels {ch_text}"))
    out.assumptions.append(f"motor_output from {c.label} channels {ch_text} ({why}; {len(cands)} candidate outputs)")
    out.extra["motor_output_instance"] = c.instance
    out.extra["motor_output_channels"] = [k + 1 for k in chans]
