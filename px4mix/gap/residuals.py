"""Residuals of the nominal model: one-step (measured minus predicted specific force and angular acceleration)
and open-loop replay (the rigid body driven by the logged ESC commands over short re-initialised windows).

Channels, in this order everywhere in px4mix.gap: specific force FRD x, y, z (m/s^2), angular acceleration
FRD x, y, z (rad/s^2).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.filters import butter2_lowpass, filtfilt
from px4mix.flightlog import FlightLog, SignalName
from px4mix.frames import GRAVITY_MPS2, R_frd2ned_from_quat, quat_normalize
from px4mix.gap.nominal import NominalModel
from px4mix.gap.segments import EDGE_GUARD_S, MIN_IN_AIR_S, GapMode, GapPlan, gap_plan
from px4mix.sim.rigid_body import RigidBody

log = logging.getLogger(__name__)

CHANNELS = ("f_x", "f_y", "f_z", "wdot_x", "wdot_y", "wdot_z")
CHANNEL_UNITS = ("m/s^2",) * 3 + ("rad/s^2",) * 3
REQUIRED = (SignalName.MOTOR_OUTPUT, SignalName.ANGULAR_VELOCITY, SignalName.ATTITUDE_Q, SignalName.VELOCITY_NED)
GROUND_CLEARANCE_M = 0.03  # rows closer than this to the resting height may be in ground contact
HEIGHT_LOWPASS_HZ = 2.0  # height changes slowly; logged height carries position noise
MODEL_TOLERANCE = 0.02  # of a channel's variation: the weight floor (see noise_scale)
BLOCK_S = 2.0  # residual blocks for blocked CV and bootstrap: longer than the residual autocorrelation


@dataclass
class GapData:
    """The log on one uniform grid, with nominal predictions and residuals. ``ok`` marks usable rows."""

    t_s: np.ndarray
    dt_s: float
    u: np.ndarray  # (N, n) ESC commands [0, 1]
    thrust_nom_n: np.ndarray  # (N, n) nominal rotor thrust
    q_wxyz: np.ndarray
    R_frd2ned: np.ndarray  # (N, 3, 3)
    w_frd_radps: np.ndarray
    vel_ned_mps: np.ndarray
    pos_ned_m: np.ndarray
    height_m: np.ndarray  # above ground, NaN if unknown
    battery_v: np.ndarray  # NaN if unknown
    meas: np.ndarray  # (N, 6) measured specific force and angular acceleration
    pred: np.ndarray  # (N, 6) nominal prediction
    ok: np.ndarray  # (N,) bool
    block: np.ndarray  # (N,) int block id, -1 where not ok
    t_flight_s: np.ndarray  # time since the first takeoff
    fc_hz: float  # zero-phase low-pass applied to residuals and regressors alike
    motor_rate_hz: float
    noise_sigma: np.ndarray  # (6,) per-channel noise scale used to weight channels (inf: channel left out)
    notes: list
    mode: GapMode = GapMode.FULL_RATE  # averaged: every row is a mean over its grid interval (default profile)
    channel_ok: np.ndarray = field(default_factory=lambda: np.ones(6, dtype=bool))
    not_testable: dict = field(default_factory=dict)  # effect name -> why this log cannot test it
    horizontal_velocity_known: bool = True  # False: vel_ned_mps[:, :2] are 0 placeholders (no position fix)
    alignment_s: float = 0.0  # u = the logged commands shifted this much later (timing_alignment_s)
    u_unaligned: np.ndarray | None = None  # the logged commands before that shift (None: no shift)

    @property
    def n(self) -> int:
        return self.t_s.shape[0]

    @property
    def resid_raw(self) -> np.ndarray:
        return self.meas - self.pred

    def lowpass(self, x: np.ndarray) -> np.ndarray:
        return lowpass(x, self.fc_hz, 1.0 / self.dt_s)

    @property
    def scored_rows(self) -> np.ndarray:
        """Indices of the rows every fit scores: usable and inside a block."""
        return np.flatnonzero(self.ok & (self.block >= 0))

    def white_noise_floor(self) -> float:
        """RMS the weighted, low-passed residual would have from white sensor noise alone (no model error):
        the level no added effect can go below."""
        d = np.diff(self.resid_raw[self.ok], axis=0)
        white = np.median(np.abs(d - np.median(d, axis=0)), axis=0) / 0.6745 / np.sqrt(2.0)
        rng = np.random.default_rng(0)
        gain = float(np.sqrt(np.mean(self.lowpass(rng.standard_normal((min(self.n, 20000), 1))) ** 2)))
        return float(gain * np.sqrt(np.mean((white / self.noise_sigma) ** 2)))

    @property
    def resid(self) -> np.ndarray:
        """Low-passed one-step residual (N, 6)."""
        if not hasattr(self, "_resid"):
            self._resid = self.lowpass(self.resid_raw)
        return self._resid


def lowpass(x: np.ndarray, fc_hz: float, fs_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth along axis 0 (phase-free, so delays stay where they are)."""
    x = np.asarray(x, dtype=float)
    if fc_hz >= 0.45 * fs_hz or x.shape[0] < 16:
        return x.copy()
    b, a = butter2_lowpass(fc_hz / (0.5 * fs_hz))
    return filtfilt(b, a, x, padlen=min(3 * max(len(a), len(b)), x.shape[0] - 1))


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """Linear fill of NaN rows (column-wise) so filters can run; callers keep those rows out of fits."""
    x = np.array(x, dtype=float)
    idx = np.arange(x.shape[0])
    for j in range(x.shape[1]):
        bad = ~np.isfinite(x[:, j])
        if bad.all():
            x[:, j] = 0.0
        elif bad.any():
            x[bad, j] = np.interp(idx[bad], idx[~bad], x[~bad, j])
    return x


def interval_mean(t_src: np.ndarray, x: np.ndarray, t_s: np.ndarray, half_s: float) -> np.ndarray:
    """Mean of the samples of x (n, c) in (t - half_s, t + half_s] for each t in t_s; NaN where none."""
    x = np.asarray(x, dtype=float)
    good = np.all(np.isfinite(x), axis=1)
    ts, xs = t_src[good], x[good]
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(xs, axis=0)])
    lo = np.searchsorted(ts, t_s - half_s, side="right")
    hi = np.searchsorted(ts, t_s + half_s, side="right")
    n = (hi - lo)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (c[hi] - c[lo]) / n
    out[n[:, 0] == 0] = np.nan
    return out


def interval_change(t_src: np.ndarray, x: np.ndarray, t_s: np.ndarray, half_s: float) -> np.ndarray:
    """(x(t + half_s) - x(t - half_s)) / (2 half_s), x linearly interpolated: the mean derivative over the interval."""
    out = np.empty((len(t_s), x.shape[1]))
    for j in range(x.shape[1]):
        xi = np.interp(np.r_[t_s - half_s, t_s + half_s], t_src, x[:, j], left=np.nan, right=np.nan)
        out[:, j] = (xi[len(t_s):] - xi[:len(t_s)]) / (2 * half_s)
    return out


def prepare(flog: FlightLog, model: NominalModel, *, rate_hz: float | None = None, fc_hz: float = 15.0,
            plan: GapPlan | None = None) -> GapData:
    """Resample the log as ``plan`` (default: segments.gap_plan) says, predict with the nominal model, compute
    one-step residuals (full rate) or residuals of interval means (averaged)."""
    plan = plan or gap_plan(flog)
    if not plan.supported:
        raise InsufficientDataError(f"{flog.meta.path}: " + "; ".join(plan.reasons))
    motor = flog[SignalName.MOTOR_OUTPUT]
    if motor.values.shape[1] != model.n_motors:
        raise InsufficientDataError(
            f"{flog.meta.path}: motor_output has {motor.values.shape[1]} motors, vehicle has {model.n_motors}")
    motor_rate = plan.motor_rate_hz
    averaged = plan.mode == GapMode.AVERAGED
    intervals = list(plan.intervals)
    rate = float(rate_hz or plan.grid_rate_hz)
    dt = 1.0 / rate
    t0, t1 = intervals[0][0], intervals[-1][1]
    t = t0 + np.arange(int((t1 - t0) * rate) + 1) / rate
    names = list(REQUIRED)
    optional = [SignalName.POSITION_NED, SignalName.BATTERY_VOLTAGE, SignalName.DISTANCE_TO_GROUND,
                SignalName.ANGULAR_ACCELERATION, SignalName.SPECIFIC_FORCE]
    names += [n for n in optional if flog.has(n)]
    slowest = min(flog[n].rate_hz for n in REQUIRED)  # a slow signal is interpolated across its own sample gaps
    rs = flog.resample(names, t_s=t, max_gap_s=max(0.25, 3.0 / motor_rate, 1.5 / max(slowest, 1e-3)))
    ok = np.zeros(t.shape, dtype=bool)
    for a, b in intervals:
        ok |= (t >= a) & (t <= b)
    ok &= rs.valid_rows([n for n in REQUIRED if n != SignalName.VELOCITY_NED])
    vel_raw = rs.data[SignalName.VELOCITY_NED]
    horizontal_known = "wind" not in plan.not_testable or "horizontal velocity" not in plan.not_testable["wind"]
    if horizontal_known:
        ok &= np.all(np.isfinite(vel_raw), axis=1)
    else:
        vel_raw = vel_raw.copy()
        vel_raw[:, :2] = 0.0
        ok &= np.isfinite(vel_raw[:, 2])
    notes = list(plan.notes)
    u = _fill_nan(rs.data[SignalName.MOTOR_OUTPUT])
    q = quat_normalize(_fill_nan(rs.data[SignalName.ATTITUDE_Q]))
    R = R_frd2ned_from_quat(q)
    w = _fill_nan(rs.data[SignalName.ANGULAR_VELOCITY])
    vel = _fill_nan(vel_raw)
    if plan.force_source == "imu":
        if averaged:
            s = flog[SignalName.SPECIFIC_FORCE]
            f_raw = interval_mean(s.t_s, s.values, t, 0.5 * dt)
            notes.append("specific force: mean of the IMU samples in each grid interval")
        else:
            f_raw = rs.data[SignalName.SPECIFIC_FORCE]
    else:  # no IMU: f = R^T (dv/dt - g), the mean over the grid interval from the velocity
        s = flog[SignalName.VELOCITY_NED]
        a_ned = interval_change(s.t_s, s.values, t, 0.5 * dt)
        f_raw = np.einsum("nji,nj->ni", R, a_ned - np.array([0.0, 0.0, GRAVITY_MPS2]))
        notes.append("specific force: derivative of the logged velocity over each grid interval (no IMU)")
    ok &= np.all(np.isfinite(f_raw), axis=1)
    f_meas = _fill_nan(f_raw)
    if averaged and flog.has(SignalName.ANGULAR_ACCELERATION):
        s = flog[SignalName.ANGULAR_ACCELERATION]
        wdot_raw = interval_mean(s.t_s, s.values, t, 0.5 * dt)
        ok &= np.all(np.isfinite(wdot_raw), axis=1)
        wdot = _fill_nan(wdot_raw)
        notes.append("angular acceleration: mean of the logged angular acceleration in each grid interval")
    elif averaged:
        s = flog[SignalName.ANGULAR_VELOCITY]
        wdot = _fill_nan(interval_change(s.t_s, s.values, t, 0.5 * dt))
        notes.append("angular acceleration: change of the body rates over each grid interval")
    elif SignalName.ANGULAR_ACCELERATION in rs.data and rs.valid_rows([SignalName.ANGULAR_ACCELERATION])[ok].mean() > 0.9:
        wdot = _fill_nan(rs.data[SignalName.ANGULAR_ACCELERATION])
        notes.append("angular acceleration: logged signal")
    else:
        wdot = np.gradient(w, 1.0 / rate, axis=0)
        notes.append("angular acceleration: central difference of the body rates")
    pos = _fill_nan(rs.data[SignalName.POSITION_NED]) if SignalName.POSITION_NED in rs.data else np.full((len(t), 3), np.nan)
    if SignalName.DISTANCE_TO_GROUND in rs.data:
        height = rs.data[SignalName.DISTANCE_TO_GROUND][:, 0]
        notes.append("height: distance_to_ground")
    elif SignalName.POSITION_NED in rs.data:
        ground_d = _ground_down_m(flog)
        height = ground_d - pos[:, 2]
        notes.append("height: local position relative to the takeoff point (flat ground assumed)")
    else:
        height = np.full(len(t), np.nan)
        notes.append("height unknown: ground effect cannot be tested")
    rest = _rest_height_m(flog, height_source="dist" if SignalName.DISTANCE_TO_GROUND in rs.data else "pos")
    if np.isfinite(rest):
        touch = np.isfinite(height) & (height < rest + GROUND_CLEARANCE_M)
        if touch.any():  # brief ground contacts the land detector does not flag (ground reaction, not aerodynamics)
            k = max(1, int(round(0.3 * rate)))
            touch = np.convolve(touch.astype(float), np.ones(2 * k + 1), mode="same") > 0
            notes.append(f"{touch[ok].sum() / rate:.1f} s near ground contact (< {GROUND_CLEARANCE_M * 100:.0f} cm above "
                         f"the resting height) excluded")
            ok &= ~touch
    if np.isfinite(height).any():  # position noise would attenuate height regressors (errors in variables)
        bad = ~np.isfinite(height)
        height = lowpass(_fill_nan(height[:, None]), HEIGHT_LOWPASS_HZ, rate)[:, 0]
        height[bad] = np.nan
    vb = rs.data[SignalName.BATTERY_VOLTAGE][:, 0] if SignalName.BATTERY_VOLTAGE in rs.data else np.full(len(t), np.nan)
    if averaged and model.interval_average:  # rows are centred interval means already, not end-of-interval values
        model = replace(model, interval_average=False)
    meas = np.hstack([f_meas, wdot])
    fc = min(fc_hz, 0.4 * rate / 2)
    u_logged, shift_s = None, 0.0
    if not averaged:  # the logger's stamping of commands against states, fitted as part of the nominal
        shift_s = timing_alignment_s(u, model, vel, R, w, meas, ok, rate, fc)
        if shift_s > 0:
            u_logged, u = u, shift_later(u, shift_s * rate)
            notes.append(f"timing: motor commands aligned {1000 * shift_s:.1f} ms later against the states (the "
                         f"log's stamping convention, <= {MAX_ALIGN_SAMPLES:g} samples and {1000 * MAX_ALIGN_S:g} ms; "
                         f"actuator delays are reported including it)")
    thrust = model.rotor_thrust_n(u, 1.0 / rate)
    pred = model.predict(thrust, vel, R, w)
    noise = noise_scale(meas - pred, ok, lowpass(meas, fc, rate))
    channel_ok = np.array(plan.channel_ok, dtype=bool)
    noise[~channel_ok] = np.inf  # weight 0 in every fit and score
    if ok.sum() / rate < MIN_IN_AIR_S - 1e-6:
        raise InsufficientDataError(f"{flog.meta.path}: only {ok.sum() / rate:.1f} s of the {plan.in_air_s:.1f} s in "
                                    f"the air have every signal gap diagnosis needs; need >= {MIN_IN_AIR_S:.0f} s")
    block = make_blocks(t, ok, BLOCK_S)
    takeoff = flog.segments.in_air[0][0] if flog.segments.in_air else t0 - EDGE_GUARD_S
    return GapData(t, 1.0 / rate, u, thrust, q, R, w, vel, pos, height, vb, meas, pred, ok, block, t - takeoff,
                   fc, motor_rate, noise, notes, mode=plan.mode, channel_ok=channel_ok,
                   not_testable=dict(plan.not_testable), horizontal_velocity_known=horizontal_known,
                   alignment_s=shift_s, u_unaligned=u_logged)


MAX_ALIGN_SAMPLES = 2.5  # = effects.MIN_DELAY_SAMPLES: a longer delay is an effect (actuator_delay), not stamping
MAX_ALIGN_S = 0.010  # ... and never more than this (2.5 samples of a 100 Hz grid would be 25 ms)


def shift_later(u: np.ndarray, samples: float) -> np.ndarray:
    """u(t - samples dt) by linear interpolation (the first rows hold the first value)."""
    idx = np.arange(u.shape[0], dtype=float)
    out = np.empty_like(u, dtype=float)
    for j in range(u.shape[1]):
        out[:, j] = np.interp(idx - samples, idx, u[:, j])
    return out


def timing_alignment_s(u, model, vel, R, w, meas, ok, rate, fc) -> float:
    """The shift (0 .. MAX_ALIGN_SAMPLES samples) of the motor commands against the states that best fits the
    nominal model: how the log stamps a command against the state it acts on (a command logged when computed,
    applied a step later; an IMU interval mean against an instantaneous state). RotorPy flights with nothing
    withheld need 5-6 ms at 250 Hz, and that misalignment held 80-87 % of their weighted residual: every small
    effect was judged against it (translational lift cut 4 % of it, a spurious 12 ms actuator delay 2-14 %).
    Coarse grid of half samples, then a parabola through the best point and its neighbours."""
    if ok.sum() < 32:
        return 0.0
    grid = np.arange(0.0, min(MAX_ALIGN_SAMPLES, MAX_ALIGN_S * rate) + 1e-9, 0.5)
    if len(grid) < 2:
        return 0.0
    lp = lowpass(meas, fc, rate)
    sigma = None
    sse = []
    for k in grid:
        pred = model.predict(model.rotor_thrust_n(shift_later(u, k) if k else u, 1.0 / rate), vel, R, w)
        r = meas - pred
        if sigma is None:
            sigma = noise_scale(r, ok, lp)
        e = lowpass(r, fc, rate)[ok] / sigma
        sse.append(float(np.sum(e * e)))
    sse = np.array(sse)
    j = int(np.argmin(sse))
    best = float(grid[j])
    if 0 < j < len(grid) - 1:
        a, b, _ = np.polyfit(grid[j - 1:j + 2], sse[j - 1:j + 2], 2)
        if a > 0:
            best = float(np.clip(-b / (2 * a), grid[j - 1], grid[j + 1]))
    return best / rate


def _rest_height_m(flog: FlightLog, height_source: str) -> float:
    """Height of the body origin while resting on the ground (landing gear), from samples outside the in-air
    intervals; NaN if the log has none."""
    if height_source == "dist":
        s = flog[SignalName.DISTANCE_TO_GROUND]
        h = s.values[:, 0]
    else:
        s = flog[SignalName.POSITION_NED]
        h = _ground_down_m(flog) - s.values[:, 2]
    if not flog.segments.in_air:
        return float("nan")
    air = flog.segments.in_air_mask(s.t_s)
    if (~air).sum() < 5:
        return float("nan")
    return float(np.nanmedian(h[~air]))


def _ground_down_m(flog: FlightLog) -> float:
    pos = flog[SignalName.POSITION_NED]
    if flog.segments.in_air:
        t_to = flog.segments.in_air[0][0]
        before = pos.t_s <= t_to
        if before.any():
            return float(np.median(pos.values[before, 2][-50:]))
    return float(np.nanmax(pos.values[:, 2]))


def noise_scale(resid: np.ndarray, ok: np.ndarray, meas: np.ndarray | None = None) -> np.ndarray:
    """Per-channel noise scale: white-noise level from first differences (robust), floored at 2 % of the
    measured channel's own variation (a model tolerance): a noise-free channel, such as a simulator's exact
    angular acceleration, must not let tiny discretisation mismatches dominate the weighted fit."""
    r = resid[ok]
    d = np.diff(r, axis=0)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0) / 0.6745 / np.sqrt(2.0)
    spread = np.std(meas[ok], axis=0) if meas is not None else np.std(r, axis=0)
    floor = np.maximum(MODEL_TOLERANCE * spread, 1e-6)
    return np.maximum(mad, floor)


def make_blocks(t_s: np.ndarray, ok: np.ndarray, block_s: float) -> np.ndarray:
    """Contiguous blocks of about block_s seconds inside runs of usable rows; -1 elsewhere."""
    block = np.full(t_s.shape, -1, dtype=int)
    bid = 0
    i, n = 0, len(t_s)
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j < n and ok[j]:
            j += 1
        run = np.arange(i, j)
        nb = max(1, int(round((t_s[j - 1] - t_s[i]) / block_s)))
        for chunk in np.array_split(run, nb):
            block[chunk] = bid
            bid += 1
        i = j
    return block


# --- open-loop replay -------------------------------------------------------------------------------------------

def replay_error(data: GapData, model: NominalModel, correction: np.ndarray | None = None, *, window_s: float = 1.0,
                 rows: np.ndarray | None = None) -> dict:
    """Drive the rigid body open loop with the logged ESC commands over windows of ``window_s``, each
    re-initialised from the logged velocity, attitude and rates (px4mix.sim.rigid_body RK4, the simulator's own
    integrator); return velocity and rate RMSE at window end.

    ``correction`` (N, 6) is an effect's extra specific force / angular acceleration evaluated on the logged
    state (the effect added to the model). ``rows`` limits the windows to those starting in these rows.
    """
    if data.mode == GapMode.AVERAGED:  # 10 Hz point samples of the commands cannot drive the rigid body open loop
        return {"windows": 0, "vel_rmse_mps": float("nan"), "rate_rmse_radps": float("nan"), "window_s": window_s,
                "note": "no open-loop replay on interval means: the attitude dynamics need motor commands at >= "
                        "20 Hz (a high-rate log)"}
    n_win = max(2, int(round(window_s / data.dt_s)))
    dt = data.dt_s
    starts = []
    i = 0
    usable = data.ok if rows is None else (data.ok & rows)
    while i + n_win < data.n:
        seg = slice(i, i + n_win + 1)
        if usable[i] and data.ok[seg].all() and (data.block[i] == data.block[i + n_win]):
            starts.append(i)
            i += n_win
        else:
            i += 1
    if not starts:
        return {"windows": 0, "vel_rmse_mps": float("nan"), "rate_rmse_radps": float("nan"), "window_s": window_s}
    starts = np.array(starts)
    B = len(starts)
    pos = np.zeros((B, 3))
    v = data.vel_ned_mps[starts].copy()
    q = data.q_wxyz[starts].copy()
    w = data.w_frd_radps[starts].copy()
    body = RigidBody(model.inertia_kgm2)  # px4mix.sim's integrator: RK4, forces held over the step
    J = model.thrust_jacobian
    inv_mass = np.full((B, 1), 1.0 / model.mass_kg)
    zero = np.zeros((B, 3))
    for k in range(n_win):
        idx = starts + k
        T = data.thrust_nom_n[idx]
        acc = T @ J.T  # rotor specific force and angular acceleration
        drag_ned = -model.drag_linear_n_per_mps * v
        moment = (acc[:, 3:] @ model.inertia_kgm2.T) - model.drag_angular_nm_per_radps * w
        force = acc[:, :3] * model.mass_kg
        if correction is not None:
            force = force + correction[idx, :3] * model.mass_kg
            moment = moment + correction[idx, 3:] @ model.inertia_kgm2.T
        pos, v, q, w = body.step(pos, v, q, w, force, drag_ned if model.drag_linear_n_per_mps else zero, moment,
                                 inv_mass, dt)
    end = starts + n_win
    ev = v - data.vel_ned_mps[end]
    ew = w - data.w_frd_radps[end]
    return {
        "windows": int(len(starts)),
        "window_s": window_s,
        "vel_rmse_mps": float(np.sqrt(np.mean(np.sum(ev ** 2, axis=1)))),
        "rate_rmse_radps": float(np.sqrt(np.mean(np.sum(ew ** 2, axis=1)))),
    }
