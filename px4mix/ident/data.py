"""Identification data: one input -> one output per axis, on a uniform grid, cut into blocks with split roles.

Two loops (``Loop``):
  rate      torque setpoint (normalised, PX4 vehicle_torque_setpoint) -> body rate (rad/s, FRD): the open-loop
            rate plant (motors, inertia, delay). Logs without a torque setpoint (ArduPilot DataFlash) use the
            motor commands through the allocation of the log's parameters (thrust-linear commands x effectiveness,
            in the same normalised units). The data is recorded under the rate controller, so it is CLOSED-LOOP
            data: the input correlates with the output noise through the feedback (the direct method is then
            consistent only if the noise model is right; input-residual correlations at negative lags are expected).
  attitude  attitude setpoint (vehicle_attitude_setpoint q_d, ZYX Euler) -> attitude (rad): the closed attitude
            loop, a stable system; ULog only (other formats do not carry the setpoint here).

Resampling: linear interpolation onto ``rate_hz * k`` (k = round(source rate / rate_hz) >= 1), a zero-phase
4th-order Butterworth low-pass at 0.8 x the new Nyquist applied identically to input and output when k > 1 (the
same linear filter on both sides leaves the input-output relation unchanged), then every k-th sample.
Only in-air samples, ``trim_s`` away from take-off and landing, and no interpolation across gaps > ``max_gap_s``.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from px4mix.errors import ConfigError, InsufficientDataError
from px4mix.flightlog import FlightLog, SignalName as S

log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")
ROLES = ("train", "val", "test")
# block roles cycle through this pattern: 3 of 5 train, 1 validation (order selection), 1 held-out test
SEGMENT_PATTERN = ("train", "val", "test", "train", "train")


class Loop(str, enum.Enum):
    RATE = "rate"
    ATTITUDE = "attitude"

    def __str__(self) -> str:
        return self.value


class Split(str, enum.Enum):
    SEGMENT = "segment"  # blocks of every flight, roles cycling through SEGMENT_PATTERN
    FLIGHT = "flight"  # whole flights: last = test, second last = validation (2 flights: validation from the first)

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class PrepConfig:
    rate_hz: float | None = None  # None: the source rate, capped at MAX_DEFAULT_RATE_HZ
    block_s: float = 10.0  # s, length of one split block
    min_block_s: float = 3.0  # s, shorter contiguous pieces are dropped
    trim_s: float = 1.0  # s kept away from take-off and landing (ground contact is not the flying plant)
    max_gap_s: float = 0.1  # s, no interpolation across longer gaps
    drop_saturated: bool = True  # drop samples where a motor command is at 0 or 1 (the setpoint is not applied)
    saturation_margin_s: float = 0.05  # s dropped around each saturated motor sample
    split: Split = Split.SEGMENT


MAX_DEFAULT_RATE_HZ = 250.0


@dataclass
class Block:
    flight: int  # index of the log in the input list
    t0_s: float
    u: np.ndarray  # (N,) input
    y: np.ndarray  # (N,) output
    role: str = "train"
    aux: np.ndarray | None = None  # (N,) collective thrust setpoint (rate loop), for the CoM-offset coupling
    gyro: np.ndarray | None = None  # (N,) product of the other two body rates (rate loop; roll q r, pitch p r,
    # yaw p q, rad^2/s^2): the gyroscopic moment -w x I w that no torque setpoint of PX4 carries


@dataclass
class AxisData:
    axis: str
    loop: Loop
    rate_hz: float
    source_rate_hz: float
    blocks: list[Block]
    input_desc: str
    output_desc: str
    closed_loop: bool
    notes: list[str] = field(default_factory=list)

    def role(self, role: str) -> list[Block]:
        return [b for b in self.blocks if b.role == role]

    def n_samples(self, role: str) -> int:
        return int(sum(b.u.size for b in self.role(role)))

    def split_summary(self) -> dict:
        return {r: {"blocks": len(self.role(r)), "samples": self.n_samples(r),
                    "seconds": round(self.n_samples(r) / self.rate_hz, 2)} for r in ROLES}


def _unwrap(x: np.ndarray) -> np.ndarray:
    return np.unwrap(x) if x.size else x


def _attitude_setpoint_euler(path: str):
    """(t_s, euler (N, 3)) of vehicle_attitude_setpoint q_d in a ULog, on the FlightLog's time base, or None."""
    from pyulog import ULog

    from px4mix.frames import euler_from_quat

    try:
        u = ULog(path, ["vehicle_attitude_setpoint", "vehicle_attitude"])
    except Exception:  # noqa: BLE001 - the reader already accepted the file; a setpoint we cannot read is absent
        return None
    sp = [d for d in u.data_list if d.name == "vehicle_attitude_setpoint" and d.multi_id == 0]
    if not sp or "q_d[0]" not in sp[0].data or len(sp[0].data["timestamp"]) < 10:
        return None
    d = sp[0].data
    q = np.stack([d[f"q_d[{i}]"] for i in range(4)], axis=1).astype(float)
    ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    t_s = (d["timestamp"].astype(np.int64) - int(u.start_timestamp)) * 1e-6
    return t_s[ok], euler_from_quat(q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True))


def _allocation_torque(flog: FlightLog, ax: int):
    """Normalised torque about axis ``ax`` from motor commands through the allocation of the log's parameters."""
    from px4mix.sim.mixer_px4 import effectiveness_matrix, normalised_mix
    from px4mix.vehicle import vehicle_from_params

    p = flog.meta.params
    v = vehicle_from_params(p, name="log", origin=flog.meta.path)
    if flog.has(S.MOTOR_DEMAND):
        sig, lin = flog[S.MOTOR_DEMAND], "thrust-linear actuator_motors"
        u_lin = sig.values
    else:
        sig = flog[S.MOTOR_OUTPUT]
        f = float(p.get("MOT_THST_EXPO", p.get("THR_MDL_FAC", 0.0)))
        x = sig.values
        u_lin = f * x * x + (1 - f) * x
        lin = f"ESC commands linearised with thrust model factor {f:g} (MOT_THST_EXPO / THR_MDL_FAC)"
    n = min(u_lin.shape[1], v.rotor_count)
    E = effectiveness_matrix(v)[:, :n]
    _, scale = normalised_mix(effectiveness_matrix(v))
    torque = (u_lin[:, :n] @ E[1 + ax]) * scale[1 + ax]  # PX4: s = scale * (E u)
    desc = (f"motor commands through the allocation ({v.sources.get('rotors', 'rotors')}; {lin}), normalised like "
            "vehicle_torque_setpoint")
    return sig.t_s, torque, desc


def axis_series(flog: FlightLog, axis: str, loop: Loop):
    """(t_u, u, t_y, y, input description, output description) of one axis, raw (source sample times)."""
    ax = AXES.index(axis)
    if loop == Loop.RATE:
        if not flog.has(S.ANGULAR_VELOCITY):
            raise InsufficientDataError(f"{flog.meta.path}: no body rates (angular_velocity_frd) for the rate loop")
        y_sig = flog[S.ANGULAR_VELOCITY]
        if flog.has(S.TORQUE_SETPOINT):
            u_sig = flog[S.TORQUE_SETPOINT]
            t_u, u, desc = u_sig.t_s, u_sig.values[:, ax], f"torque setpoint {axis} ({u_sig.source}), normalised"
        elif flog.has(S.WRENCH_SETPOINT):  # commanded moments in N m (e.g. the ACSL flight stack)
            u_sig = flog[S.WRENCH_SETPOINT]
            t_u, u, desc = u_sig.t_s, u_sig.values[:, 1 + ax], f"commanded moment {axis} ({u_sig.source}), N m"
        elif flog.has(S.MOTOR_DEMAND) or flog.has(S.MOTOR_OUTPUT):
            t_u, u, desc = _allocation_torque(flog, ax)
        else:
            raise InsufficientDataError(f"{flog.meta.path}: no torque setpoint or motor commands for the rate loop")
        return t_u, u, y_sig.t_s, y_sig.values[:, ax], desc, f"body rate {axis} ({y_sig.source}), rad/s"
    if flog.meta.source_format != "ulog":
        raise InsufficientDataError(f"{flog.meta.path}: the attitude loop needs vehicle_attitude_setpoint (ULog only)")
    sp = _attitude_setpoint_euler(flog.meta.path)
    if sp is None:
        raise InsufficientDataError(f"{flog.meta.path}: no vehicle_attitude_setpoint q_d for the attitude loop")
    t_u, e_u = sp
    e_y = flog[S.EULER]
    u, y = e_u[:, ax], e_y.values[:, ax]
    if ax == 2:
        u, y = _unwrap(u), _unwrap(y)
    return t_u, u, e_y.t_s, y, f"attitude setpoint {axis} (vehicle_attitude_setpoint q_d, ZYX), rad", \
        f"attitude {axis} ({e_y.source}), rad"


def _saturated(flog: FlightLog, t: np.ndarray, margin_s: float) -> np.ndarray:
    """True where a motor command (actuator_motors, else ESC outputs) is within 1 % of 0 or 1, +- margin_s."""
    name = S.MOTOR_DEMAND if flog.has(S.MOTOR_DEMAND) else S.MOTOR_OUTPUT if flog.has(S.MOTOR_OUTPUT) else None
    if name is None:
        return np.zeros(t.shape, dtype=bool)
    sig = flog[name]
    v = np.nan_to_num(sig.values, nan=0.0)
    sat_t = sig.t_s[((v >= 0.99) | (v <= 0.01)).any(axis=1)]
    if sat_t.size == 0:
        return np.zeros(t.shape, dtype=bool)
    i = np.searchsorted(sat_t, t)
    d_next = np.abs(sat_t[np.clip(i, 0, sat_t.size - 1)] - t)
    d_prev = np.abs(t - sat_t[np.clip(i - 1, 0, sat_t.size - 1)])
    return np.minimum(d_next, d_prev) <= margin_s + 0.5 / max(sig.rate_hz, 1e-9)


def _source_rate(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if dt.size else 0.0


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of consecutive True."""
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def flight_pieces(flog: FlightLog, axis: str, loop: Loop, cfg: PrepConfig, rate_hz: float | None):
    """Contiguous in-air pieces [(t0_s, u, y)] at the chosen rate, plus (rate_hz, source_rate_hz, descriptions)."""
    from scipy.signal import butter, sosfiltfilt

    from px4mix.flightlog import interpolate_signal

    t_u, u, t_y, y, din, dout = axis_series(flog, axis, loop)
    src = min(_source_rate(t_u), _source_rate(t_y))
    if src <= 0:
        raise InsufficientDataError(f"{flog.meta.path}: {axis}: too few samples to identify")
    rate = float(rate_hz) if rate_hz else min(src, MAX_DEFAULT_RATE_HZ)
    if rate > src * 1.05:
        log.warning("%s: %s: %.0f Hz asked but the data has %.0f Hz: interpolated samples add no information",
                    flog.meta.path, axis, rate, src)
    k = max(int(round(src / rate)), 1)
    fine = rate * k
    in_air = flog.segments.in_air or ([(float(t_y[0]), float(t_y[-1]))] if not flog.has(S.IN_AIR) else [])
    pieces = []
    for a, b in in_air:
        a, b = a + cfg.trim_s, b - cfg.trim_s
        if b - a < cfg.min_block_s:
            continue
        t = a + np.arange(int(math.floor((b - a) * fine)) + 1) / fine
        uu, _ = interpolate_signal(t_u, u[:, None], t, "linear", cfg.max_gap_s)
        yy, _ = interpolate_signal(t_y, y[:, None], t, "linear", cfg.max_gap_s)
        ok = np.isfinite(uu[:, 0]) & np.isfinite(yy[:, 0])
        ff = None
        if loop == Loop.RATE and flog.has(S.THRUST_SETPOINT):
            th = flog[S.THRUST_SETPOINT]
            gap = max(cfg.max_gap_s, 2.5 / max(th.rate_hz, 1e-9))  # slow thrust logs (ArduPilot CTUN ~10 Hz)
            ff, _ = interpolate_signal(th.t_s, -th.values[:, 2:3], t, "linear", gap)
            ok &= np.isfinite(ff[:, 0])
        gg = None
        if loop == Loop.RATE and flog.has(S.ANGULAR_VELOCITY):
            w = flog[S.ANGULAR_VELOCITY]
            ww, _ = interpolate_signal(w.t_s, w.values[:, :3], t, "linear", cfg.max_gap_s)
            i, j = [c for c in range(3) if c != AXES.index(axis)]
            gg = ww[:, i:i + 1] * ww[:, j:j + 1]
            ok &= np.isfinite(gg[:, 0])
        if cfg.drop_saturated and loop == Loop.RATE:
            ok &= ~_saturated(flog, t, cfg.saturation_margin_s)
        for i0, i1 in _runs(ok):
            if (i1 - i0) / fine < cfg.min_block_s:
                continue
            pu, py = uu[i0:i1, 0], yy[i0:i1, 0]
            pf = None if ff is None else ff[i0:i1, 0]
            pg = None if gg is None else gg[i0:i1, 0]
            if k > 1:
                sos = butter(4, 0.8 * (rate / 2) / (fine / 2), output="sos")
                pu, py = sosfiltfilt(sos, pu), sosfiltfilt(sos, py)
                pf = None if pf is None else sosfiltfilt(sos, pf)
                pg = None if pg is None else sosfiltfilt(sos, pg)
            pieces.append((float(t[i0]), pu[::k].copy(), py[::k].copy(), None if pf is None else pf[::k].copy(),
                           None if pg is None else pg[::k].copy()))
    return pieces, rate, src, din, dout


def _cut(pieces, flight: int, rate: float, cfg: PrepConfig, block_s: float) -> list[Block]:
    out = []
    n_block = max(int(round(block_s * rate)), 2)
    n_min = int(round(cfg.min_block_s * rate))
    for t0, u, y, f, g in pieces:
        n = u.size
        starts = list(range(0, n, n_block))
        for j, s in enumerate(starts):
            e = min(s + n_block, n)
            if e - s < n_min:  # a short tail joins the previous block
                if out and out[-1].flight == flight and j > 0:
                    prev = out[-1]
                    prev.u, prev.y = np.concatenate([prev.u, u[s:e]]), np.concatenate([prev.y, y[s:e]])
                    if prev.aux is not None and f is not None:
                        prev.aux = np.concatenate([prev.aux, f[s:e]])
                    if prev.gyro is not None and g is not None:
                        prev.gyro = np.concatenate([prev.gyro, g[s:e]])
                continue
            out.append(Block(flight, t0 + s / rate, u[s:e], y[s:e], aux=None if f is None else f[s:e],
                             gyro=None if g is None else g[s:e]))
    return out


def prepare_axis(logs: list[FlightLog], axis: str, loop: Loop = Loop.RATE, cfg: PrepConfig | None = None) -> AxisData:
    """Identification data of one axis from one or more flights, with train/val/test roles assigned."""
    cfg = cfg or PrepConfig()
    if axis not in AXES:
        raise ConfigError(f"axis '{axis}' not one of {', '.join(AXES)}")
    if cfg.split == Split.FLIGHT and len(logs) < 2:
        raise ConfigError("--split flight needs at least 2 logs (one is held out); use --split segment for one log")
    rate, src, din, dout, all_pieces = cfg.rate_hz, None, "", "", []
    for i, flog in enumerate(logs):
        pieces, r, s, din, dout = flight_pieces(flog, axis, loop, cfg, rate)
        rate = r  # the first log fixes the rate for all
        src = s if src is None else min(src, s)
        all_pieces.append(pieces)
    total_s = sum(p[1].size for ps in all_pieces for p in ps) / rate
    if total_s < 3 * cfg.min_block_s:
        raise InsufficientDataError(f"{logs[0].meta.path}: {axis}: only {total_s:.1f} s of usable in-air data "
                                    f"(need >= {3 * cfg.min_block_s:.0f} s for train, validation and test)")
    notes = []
    if cfg.split == Split.SEGMENT:
        block_s = min(cfg.block_s, max(total_s / 5.0, cfg.min_block_s))
        blocks = [b for i, ps in enumerate(all_pieces) for b in _cut(ps, i, rate, cfg, block_s)]
        if len(blocks) < 3:
            raise InsufficientDataError(f"{logs[0].meta.path}: {axis}: {len(blocks)} usable blocks, need 3")
        for j, b in enumerate(blocks):
            b.role = SEGMENT_PATTERN[j % len(SEGMENT_PATTERN)]
    else:
        blocks = []
        n = len(logs)
        for i, ps in enumerate(all_pieces):
            bs = _cut(ps, i, rate, cfg, cfg.block_s)
            if i == n - 1:
                role = "test"
            elif i == n - 2 and n >= 3:
                role = "val"
            else:
                role = "train"
            for j, b in enumerate(bs):
                b.role = role
                if n == 2 and i == 0 and j % 4 == 3:
                    b.role = "val"
            blocks.extend(bs)
        if n == 2:
            notes.append("2 flights: validation blocks are every 4th block of the first flight")
    for r in ROLES:
        if not any(b.role == r for b in blocks):
            raise InsufficientDataError(f"{logs[0].meta.path}: {axis}: no {r} data after the split")
    if src is not None and src < 100:
        notes.append(f"source rate {src:.0f} Hz: dynamics above {src / 2:.0f} Hz (motor lag, delay below "
                     f"{1000 / src:.0f} ms) are not observable")
    closed = True
    notes.append("closed-loop data (recorded under the autopilot's feedback): inputs correlate with output noise")
    return AxisData(axis, loop, float(rate), float(src or rate), blocks, din, dout, closed, notes)
