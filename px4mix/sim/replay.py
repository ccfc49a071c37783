"""`sim --replay LOG`: fly a log's own mission in px4mix's simulator, configured from the log, on the log's clock.

Mission: the log's position setpoints (ULog vehicle_local_position_setpoint x/y/z/yaw) where they are valid, else
the flown position itself (manual or stabilised flights have no position setpoint: the simulator then follows the
real path), smoothed by a zero-phase 2 Hz low-pass so the feed-forward velocity and acceleration are usable; yaw
from the setpoint, else the flown yaw. Time: simulator time = log time; the simulator arms when the log arms, stays
at idle on the ground until the log's take-off, and lands and disarms after the log's last landing. Positions are
relative to the log's take-off point (north/east) and ground height. Flight modes (ULog vehicle_status nav_state):
each mode interval is replayed the way PX4 controls it: position modes (POSCTL, AUTO_*, OFFBOARD, ORBIT) follow
the position setpoint, ALTCTL the altitude setpoint with the flown north/east (the sticks moved it), manual modes
(MANUAL, STAB, ACRO) the flown path (the pilot's attitude; px4mix's position controller tracks what they flew);
the replay's ULog carries the same nav_state changes at the same log times. Not replayed: RC sticks. Rate excitation: the log's body rates above
``EXCITE_HZ`` (zero-phase high-pass, in the air only) are added to the simulator's rate setpoint, so the simulated
rate plant is excited like the real one (the position track alone barely excites it, and identifying the replay
needs excitation). The vehicle is the log's parameters (or ``--vehicle``): a real log's unknown inertia and motor
constants are PX4 defaults unless its params set them.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from px4mix.errors import InsufficientDataError
from px4mix.flightlog import FlightLog, SignalName as S

log = logging.getLogger(__name__)

SMOOTH_HZ = 2.0  # Hz, low-pass of the replayed position track (zero phase)
EXCITE_HZ = 0.5  # Hz, high-pass of the log's body rates replayed as rate excitation
MAX_REPLAY_S = 3600.0


POSITION_MODES = frozenset({2, 3, 4, 5, 14, 17, 18, 19, 20, 21, 22})  # POSCTL, AUTO_*, OFFBOARD, ORBIT, VTOL takeoff
ALTITUDE_MODES = frozenset({1})  # ALTCTL: altitude held, north/east from the sticks
NAV_STATE_NAMES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
                   10: "ACRO", 14: "OFFBOARD", 15: "STAB", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND",
                   19: "AUTO_FOLLOW_TARGET", 20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF"}


def _ulog_nav_states(path: str) -> list[tuple[float, int]] | None:
    """vehicle_status nav_state changes as (t_s, nav_state), t_s on the reader's clock (>= 0)."""
    from pyulog import ULog

    try:
        u = ULog(path, ["vehicle_status"])
    except Exception:  # noqa: BLE001 - the reader accepted the file; an unreadable status topic is absent
        return None
    d = [x for x in u.data_list if x.name == "vehicle_status"]
    if not d or "nav_state" not in d[0].data or not len(d[0].data["timestamp"]):
        return None
    ts = d[0].data["timestamp"].astype(np.int64) - int(u.start_timestamp)
    t = np.maximum(ts, 0) * 1e-6  # a status published before the log's start holds from t = 0
    ns = d[0].data["nav_state"].astype(int)
    ch = np.r_[0, np.flatnonzero(np.diff(ns)) + 1]
    return [(float(t[i]), int(ns[i])) for i in ch]


def mode_intervals(changes: list[tuple[float, int]], t_end_s: float) -> list[dict]:
    """[{start_s, end_s, nav_state, name, replayed_as}] from (t_s, nav_state) changes."""
    out = []
    for i, (t0, ns) in enumerate(changes):
        t1 = changes[i + 1][0] if i + 1 < len(changes) else t_end_s
        if t1 <= t0:
            continue
        how = ("position_setpoint" if ns in POSITION_MODES else
               "altitude_setpoint_and_flown_north_east" if ns in ALTITUDE_MODES else "flown_path")
        out.append({"start_s": round(t0, 3), "end_s": round(t1, 3), "nav_state": ns,
                    "name": NAV_STATE_NAMES.get(ns, f"nav_state {ns}"), "replayed_as": how})
    return out


@dataclass
class ReplayPlan:
    scenario: object  # px4mix.sim.scenario.Scenario
    track: object  # px4mix.sim.scenario.MissionTrack
    source: str  # "position_setpoint" or "flown_position"
    takeoff_s: float
    landing_s: float
    notes: list
    nav_states: list | None = None  # (t_s, nav_state) changes of the log (None: the log has no vehicle_status)
    modes: list | None = None  # mode_intervals(nav_states): how each interval is replayed


def _ulog_position_setpoint(path: str):
    from pyulog import ULog

    try:
        u = ULog(path, ["vehicle_local_position_setpoint"])
    except Exception:  # noqa: BLE001 - the reader accepted the file; an unreadable setpoint topic is absent
        return None
    d = [x for x in u.data_list if x.name == "vehicle_local_position_setpoint"]
    if not d or len(d[0].data["timestamp"]) < 20:
        return None
    d = d[0].data
    t = (d["timestamp"].astype(np.int64) - int(u.start_timestamp)) * 1e-6
    p = np.stack([d["x"], d["y"], d["z"]], axis=1).astype(float)
    yaw = d["yaw"].astype(float) if "yaw" in d else np.full(t.size, np.nan)
    return t, p, yaw


def _smooth(x: np.ndarray, rate_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    if x.shape[0] < 30:
        return x
    sos = butter(2, SMOOTH_HZ / (rate_hz / 2), output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _rate_excitation(flog: FlightLog, t: np.ndarray, takeoff: float, landing: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    from px4mix.flightlog import interpolate_signal

    exc = np.zeros((t.size, 3))
    if not flog.has(S.ANGULAR_VELOCITY):
        return exc
    w = flog[S.ANGULAR_VELOCITY]
    wi, _ = interpolate_signal(w.t_s, w.values, t, "linear", 0.5)
    air = (t >= takeoff + 0.5) & (t <= landing - 0.5) & np.isfinite(wi).all(axis=1)
    if air.sum() < 100:
        return exc
    x = np.where(air[:, None], np.nan_to_num(wi), 0.0)
    sos = butter(2, EXCITE_HZ / (0.5 / (t[1] - t[0])), btype="highpass", output="sos")
    exc = sosfiltfilt(sos, x, axis=0)
    return np.where(air[:, None], exc, 0.0)


def plan_replay(flog: FlightLog, vehicle=None, *, excite: bool = True) -> ReplayPlan:
    """Scenario (vehicle, physics) and MissionTrack that replay ``flog``."""
    from px4mix.flightlog import interpolate_signal
    from px4mix.sim.scenario import MissionTrack, PhysicsConfig, Scenario
    from px4mix.vehicle import vehicle_from_params

    if vehicle is None:
        vehicle = vehicle_from_params(flog.meta.params, name=Path(flog.meta.path).stem, origin=flog.meta.path)
    if not flog.segments.in_air:
        raise InsufficientDataError(f"{flog.meta.path}: no in-air interval to replay")
    if not flog.has(S.POSITION_NED):
        raise InsufficientDataError(f"{flog.meta.path}: no position_ned to replay")
    phys = PhysicsConfig()
    dt = 1.0 / phys.controller_rate_hz
    duration = min(flog.duration_s, MAX_REPLAY_S)
    t = np.arange(int(math.floor(duration / dt))) * dt
    takeoff, landing = flog.segments.in_air[0][0], flog.segments.in_air[-1][1]
    pos_sig = flog[S.POSITION_NED]
    pos, _ = interpolate_signal(pos_sig.t_s, pos_sig.values, t, "linear", 1.0)
    notes = []
    source = "flown_position"
    is_ulog = flog.meta.source_format == "ulog"
    sp = _ulog_position_setpoint(flog.meta.path) if is_ulog else None
    nav_states = _ulog_nav_states(flog.meta.path) if is_ulog else None
    # per control-step mode class: 2 position, 1 altitude, 0 manual (no nav_state: position wherever valid)
    mode_class = np.full(len(t), 2)
    if nav_states:
        change_t = np.array([c[0] for c in nav_states])
        ns_t = np.array([c[1] for c in nav_states])[np.clip(np.searchsorted(change_t, t, side="right") - 1, 0, None)]
        mode_class = np.where(np.isin(ns_t, list(POSITION_MODES)), 2, np.where(np.isin(ns_t, list(ALTITUDE_MODES)),
                                                                              1, 0))
    yaw_sp = None
    from_sp = np.zeros(len(t), dtype=int)  # what each step follows: 2 position setpoint, 1 its z only, 0 flown path
    if sp is not None:
        st, sv, sy = sp
        ok = np.isfinite(sv).all(axis=1)
        air = (st >= takeoff) & (st <= landing)
        ok_z = np.isfinite(sv[:, 2])
        full_ok = bool(air.any()) and ok[air].mean() > 0.8
        alt_ok = bool(air.any()) and (mode_class == 1).any() and ok_z[air].mean() > 0.8
        if full_ok or alt_ok:
            if ok.sum() >= 2:
                spi, _ = interpolate_signal(st[ok], sv[ok], t, "previous", 2.0)
                fill = np.isfinite(spi).all(axis=1) & (mode_class == 2)
                pos = np.where(fill[:, None], spi, pos)
                from_sp[fill] = 2
            if (mode_class == 1).any() and ok_z.sum() >= 2:
                zi, _ = interpolate_signal(st[ok_z], sv[ok_z, 2:3], t, "previous", 2.0)
                alt = np.isfinite(zi[:, 0]) & (mode_class == 1)
                pos[alt, 2] = zi[alt, 0]
                from_sp[alt] = 1
            source = "position_setpoint" if (mode_class == 2).all() else "per_mode"
            if ok.any() and np.isfinite(sy[ok]).mean() > 0.8:
                yi, _ = interpolate_signal(st[ok], np.unwrap(np.nan_to_num(sy[ok]))[:, None], t, "previous", 2.0)
                yaw_sp = yi[:, 0]
    if source == "flown_position":
        notes.append("no usable position setpoints: the simulator follows the flown (logged) position")
    # fill the edges (no extrapolation in interpolate_signal), then reference to the take-off point
    good = np.isfinite(pos).all(axis=1)
    if not good.any():
        raise InsufficientDataError(f"{flog.meta.path}: position_ned has no finite samples in the log's time span")
    first, last = np.flatnonzero(good)[[0, -1]]
    pos[:first] = pos[first]
    pos[last + 1:] = pos[last]
    for j in range(3):
        bad = ~np.isfinite(pos[:, j])
        if bad.any():
            pos[bad, j] = np.interp(t[bad], t[~bad], pos[~bad, j])
    k_to = min(int(takeoff / dt), len(t) - 1)
    ground = pos[max(k_to - int(0.5 / dt), 0): k_to + 1].mean(axis=0)
    rel = pos - ground
    rel[:, 2] -= phys.gear_height_m
    rel = _smooth(rel, 1.0 / dt)
    before, after = t < takeoff, t > landing
    rel[before] = [0.0, 0.0, -phys.gear_height_m]
    rel[after, 2] = np.maximum(rel[after, 2], -phys.gear_height_m)  # descend to the ground after the landing
    rel[:, 2] = np.minimum(rel[:, 2], -phys.gear_height_m)  # never below the ground
    if yaw_sp is None and flog.has(S.EULER):
        e = flog[S.EULER]
        yi, _ = interpolate_signal(e.t_s, np.unwrap(e.values[:, 2])[:, None], t, "linear", 1.0)
        yaw_sp = yi[:, 0]
    if yaw_sp is None:
        yaw_sp = np.zeros(len(t))
    yaw_sp = np.where(np.isfinite(yaw_sp), yaw_sp, np.nan)
    fin = np.isfinite(yaw_sp)
    yaw_sp = np.interp(t, t[fin], yaw_sp[fin]) if fin.any() else np.zeros(len(t))
    yaw0 = float(yaw_sp[min(k_to, len(t) - 1)])
    yaw_sp[before] = yaw0
    vel = np.gradient(rel, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    vel[before] = acc[before] = 0.0
    landing_flag = t >= landing
    n = len(t)
    exc = _rate_excitation(flog, t, takeoff, landing) if excite else np.zeros((n, 3))
    track = MissionTrack(dt, rel, vel, acc, yaw_sp, exc, np.zeros(n), landing_flag,
                         [("idle", 0.0, takeoff), ("replay", takeoff, landing), ("land", landing, n * dt)])
    armed_at = flog.segments.armed[0][0] if flog.segments.armed else max(takeoff - 1.0, 0.0)
    phys = replace(phys, idle_s=max(2.0 * min(armed_at, takeoff), 0.0))
    sc = Scenario(name=f"replay_{Path(flog.meta.path).stem}", vehicle=vehicle, mission=({"type": "hover",
                  "duration_s": 1.0},), physics=phys, initial_yaw_rad=yaw0,
                  description=f"replay of {flog.meta.path} ({source})", source=flog.meta.path)
    modes = mode_intervals(nav_states, float(n * dt)) if nav_states else None
    for m in modes or []:  # what the replay actually followed there (a mode's setpoint may be missing)
        sel = (t >= m["start_s"]) & (t < m["end_s"]) & (t >= takeoff) & (t <= landing)
        if sel.any():
            used = np.bincount(from_sp[sel], minlength=3) / sel.sum()
            m["followed"] = {"position_setpoint": round(float(used[2]), 3),
                             "altitude_setpoint": round(float(used[1]), 3), "flown_path": round(float(used[0]), 3)}
            if used[0] > 0.5:
                m["replayed_as"] = "flown_path"
    if modes and len(modes) > 1:
        notes.append("flight modes replayed per interval: " + ", ".join(
            f"{m['name']} {m['start_s']:.1f}-{m['end_s']:.1f} s ({m['replayed_as']})" for m in modes))
    notes.append("RC sticks are not replayed" + (
        f"; the log's body rates above {EXCITE_HZ} Hz are replayed as rate excitation" if excite else ""))
    return ReplayPlan(sc, track, source, float(takeoff), float(landing), notes, nav_states, modes)


def replay(flog: FlightLog, vehicle=None, *, seed: int = 0, effects=None, progress=None, excite: bool = True):
    """(SimResult, ReplayPlan): the simulator flying ``flog``'s mission; ``result.flightlog`` is on the log's clock."""
    from px4mix.sim.simulator import simulate

    plan = plan_replay(flog, vehicle, excite=excite)
    res = simulate(plan.scenario, seed=seed, effects=list(effects or []), track=plan.track, progress=progress)
    res.truth["replay_of"] = flog.meta.path
    res.truth["replay_source"] = plan.source
    if plan.nav_states:
        res.truth["replay_nav_states"] = [list(c) for c in plan.nav_states]  # the ULog writer repeats them
        res.truth["replay_modes"] = plan.modes
    return res, plan


def overlay(real: FlightLog, sim: FlightLog, rate_hz: float = 50.0) -> dict:
    """Real vs sim on a common grid over the real log's in-air time: per-axis attitude/rate RMS differences."""
    t0, t1 = real.segments.in_air[0][0], real.segments.in_air[-1][1]
    t = np.arange(t0, t1, 1.0 / rate_hz)
    out = {"t_s": t}
    from px4mix.frames import euler_from_quat

    for name, key in ((S.ATTITUDE_Q, "euler"), (S.ANGULAR_VELOCITY, "rates"), (S.POSITION_NED, "position"),
                      (S.BATTERY_VOLTAGE, "battery_v")):
        if real.has(name) and sim.has(name):
            r = real.resample([name], t_s=t, max_gap_s=0.5).data[name]
            s = sim.resample([name], t_s=t, max_gap_s=0.5).data[name]
            if key == "euler":  # ZYX Euler angles from the quaternions, yaw unwrapped
                pair = []
                for q in (r, s):
                    e = np.full((q.shape[0], 3), np.nan)
                    ok = np.isfinite(q).all(axis=1)
                    e[ok] = euler_from_quat(q[ok])
                    e[ok, 2] = np.unwrap(e[ok, 2])
                    pair.append(e)
                r, s = pair
            out[key] = (r, s)
    motors = S.MOTOR_DEMAND if real.has(S.MOTOR_DEMAND) and sim.has(S.MOTOR_DEMAND) else None
    if motors is not None:
        r = real.resample([motors], t_s=t, max_gap_s=0.5).data[motors]
        s = sim.resample([motors], t_s=t, max_gap_s=0.5).data[motors]
        out["motor_mean"] = (np.nanmean(r, axis=1, keepdims=True), np.nanmean(s, axis=1, keepdims=True))
    return out


def overlay_stats(ov: dict) -> dict:
    stats = {}
    for key, cols in (("euler", ("roll", "pitch", "yaw")), ("rates", ("roll", "pitch", "yaw")),
                      ("position", ("north", "east", "down")), ("battery_v", ("v",)), ("motor_mean", ("mean",))):
        if key not in ov:
            continue
        r, s = ov[key]
        st = {}
        for j, c in enumerate(cols):
            d = r[:, j] - s[:, j]
            d = d[np.isfinite(d)]
            st[c] = float(np.sqrt(np.mean(d ** 2))) if d.size else None
        stats[key] = st
    return stats


def write_replay_report(real: FlightLog, sim: FlightLog, out_dir: str | Path, info: dict) -> Path:
    """PNG overlays (attitude, rates, position, motors, battery) and replay.html."""
    import html

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from px4mix.io import atomic_write_bytes, atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ov = overlay(real, sim)
    t = ov["t_s"]
    imgs = []
    for key, cols, unit in (("euler", ("roll", "pitch", "yaw"), "rad"), ("rates", ("roll", "pitch", "yaw"), "rad/s"),
                            ("position", ("north", "east", "down"), "m"), ("motor_mean", ("mean motor",), "1"),
                            ("battery_v", ("battery",), "V")):
        if key not in ov:
            continue
        r, s = ov[key]
        fig, axs = plt.subplots(len(cols), 1, figsize=(9, 1.8 * len(cols) + 0.6), sharex=True, squeeze=False)
        for j, c in enumerate(cols):
            a = axs[j, 0]
            a.plot(t, r[:, j], "k", lw=0.8, label="real")
            a.plot(t, s[:, j], "tab:red", lw=0.8, label="sim replay")
            a.set_ylabel(f"{c} [{unit}]", fontsize=8)
            a.grid(alpha=0.3)
        axs[0, 0].legend(fontsize=7)
        axs[-1, 0].set_xlabel("log time s")
        fig.tight_layout()
        import io

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        atomic_write_bytes(out / f"replay_{key}.png", buf.getvalue())
        imgs.append(f"replay_{key}.png")
    stats = overlay_stats(ov)
    rows = "".join(f"<tr><td>{k}</td><td>"
                   + html.escape(", ".join(f"{c} {v:.3g}" for c, v in d.items() if v is not None)) + "</td></tr>"
                   for k, d in stats.items())
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>px4mix sim --replay</title></head><body>"
            f"<h1>replay of {html.escape(real.meta.path)}</h1><p>{html.escape(json_line(info))}</p>"
            f"<table border=1 cellpadding=3><tr><th>signal</th><th>RMS real - sim</th></tr>{rows}</table>"
            + "".join(f'<img src="{i}"><br>' for i in imgs) + "</body></html>")
    atomic_write_text(out / "replay.html", page)
    return out / "replay.html"


def json_line(info: dict) -> str:
    return "; ".join(f"{k}: {v}" for k, v in info.items())
