"""Missions for the RotorPy generator: segments -> a dense reference (RotorPy flat outputs, ENU) on the control grid.

A mission is a list of segments (dicts); positions are given as [north_m, east_m, height_m] (height up):
  {"type": "takeoff", "height_m": 2.0, "speed_mps": 1.0}        climb from the ground (minimum snap)
  {"type": "hover", "duration_s": 5}                            hold the current point
  {"type": "waypoints", "points": [[n, e, h], ...], "speed_mps": 4, "pause_s": 0.5}   RotorPy MinSnap (peak speed)
  {"type": "climb", "dz_m": 3.0, "speed_mps": 1.5}              climb (dz > 0) or descent (dz < 0), minimum snap
                                                                (not below min_height_m, default 0.3 m)
  {"type": "circle", "radius_m": 4, "speed_mps": 4, "laps": 1}  horizontal circle through the current point
  {"type": "figure8", "size_m": 8, "speed_mps": 4, "laps": 1}   lemniscate-like Lissajous 1:2 through the point
  {"type": "yaw", "angle_deg": 90, "rate_dps": 45}              turn on the spot
  {"type": "land", "speed_mps": 0.7}                             descend to the ground and sit 2 s
Circles and figure-8s ramp their speed up and down smoothly (C2), so the reference is continuous in acceleration.
"""

from __future__ import annotations

import math

import numpy as np

from tools.rotorpy_gen.vehicle import ned_to_enu


MAX_ACCEL_MPS2 = 3.5  # peak reference acceleration of a minimum-snap leg (tilt ~20 deg)


def _smooth_phase(n: int, dt: float, total: float, ramp_s: float) -> np.ndarray:
    """Phase 0 -> total over n samples with a C2 speed ramp (smootherstep) up and down."""
    t = np.arange(n) * dt
    T = n * dt
    ramp = min(ramp_s, T / 3)
    s = np.ones(n)
    up = t < ramp
    x = t[up] / ramp
    s[up] = x ** 3 * (10 - 15 * x + 6 * x * x)
    dn = t > T - ramp
    x = (T - t[dn]) / ramp
    s[dn] = x ** 3 * (10 - 15 * x + 6 * x * x)
    phase = np.cumsum(s) * dt
    return phase * (total / phase[-1])


class Reference:
    """Dense reference: pos/vel/acc (ENU, m, m/s, m/s^2) and yaw/yaw rate (ENU yaw, rad) at t = k dt."""

    def __init__(self, dt: float):
        self.dt = dt
        self.pos = [np.zeros((1, 3))]
        self.yaw = [np.zeros(1)]
        self.airborne_from_s = None

    @property
    def here(self) -> np.ndarray:
        return self.pos[-1][-1].copy()

    @property
    def yaw_here(self) -> float:
        return float(self.yaw[-1][-1])

    def extend(self, pos: np.ndarray, yaw: np.ndarray | None = None) -> None:
        self.pos.append(np.asarray(pos, dtype=float))
        self.yaw.append(np.full(len(pos), self.yaw_here) if yaw is None else np.asarray(yaw, dtype=float))

    def hold(self, duration_s: float) -> None:
        n = max(int(round(duration_s / self.dt)), 1)
        self.extend(np.repeat(self.here[None, :], n, axis=0))

    def minsnap(self, points_enu: np.ndarray, speed_mps: float) -> None:
        from rotorpy.trajectories.minsnap import MinSnap

        pts = np.vstack([self.here[None, :], points_enu])
        # a rest-to-rest minimum-snap segment peaks at ~1.9x its average speed (speed_mps is the peak speed) and
        # at ~7.5 d / T^2 in acceleration: short legs get the time that keeps it <= MAX_ACCEL_MPS2
        d = float(np.min(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        if len(pts) == 2 and d <= 0.15:  # RotorPy's MinSnap drops legs <= 0.1 m (a low hover, its landing)
            self.short_leg(pts[1], speed_mps)
            return
        v_avg = min(speed_mps / 1.9, math.sqrt(MAX_ACCEL_MPS2 * max(d, 1e-3) / 7.5))
        traj = MinSnap(pts, yaw_angles=np.full(len(pts), self.yaw_here), v_avg=v_avg,
                       v_max=max(3.0 * speed_mps, 3.0), verbose=False)
        if traj.null:
            return
        T = float(traj.t_keyframes[-1])
        t = np.arange(1, int(math.ceil(T / self.dt)) + 1) * self.dt
        self.extend(np.array([traj.update(min(tt, T))["x"] for tt in t]))

    def short_leg(self, target_enu: np.ndarray, speed_mps: float) -> None:
        """Rest-to-rest leg along the septic smoothstep 35x^4 - 84x^5 + 70x^6 - 20x^7 (velocity, acceleration and
        jerk zero at both ends, like a minimum-snap leg): peak speed 2.19 d/T <= speed_mps, peak acceleration
        7.5 d/T^2 <= MAX_ACCEL_MPS2."""
        p0 = self.here
        d = float(np.linalg.norm(target_enu - p0))
        if d <= 1e-6:
            return
        T = max(2.19 * d / max(speed_mps, 1e-3), math.sqrt(7.5 * d / MAX_ACCEL_MPS2), 1.0)
        x = np.arange(1, int(math.ceil(T / self.dt)) + 1) * self.dt / T
        x = np.minimum(x, 1.0)
        s = x ** 4 * (35 - 84 * x + 70 * x ** 2 - 20 * x ** 3)
        self.extend(p0[None, :] + s[:, None] * (target_enu - p0)[None, :])

    def finish(self) -> dict:
        pos = np.concatenate(self.pos)
        yaw = np.unwrap(np.concatenate(self.yaw))
        vel = np.gradient(pos, self.dt, axis=0)
        acc = np.gradient(vel, self.dt, axis=0)
        yaw_rate = np.gradient(yaw, self.dt)
        return {"t_s": np.arange(len(pos)) * self.dt, "pos_enu": pos, "vel_enu": vel, "acc_enu": acc, "yaw": yaw,
                "yaw_rate": yaw_rate}


def build_reference(mission: list[dict], dt: float, start_ned: tuple = (0.0, 0.0)) -> dict:
    ref = Reference(dt)
    ref.pos = [ned_to_enu(np.array([[start_ned[0], start_ned[1], 0.0]]))]
    ref.hold(1.0)  # sit on the ground, armed, for a second
    for i, seg in enumerate(mission):
        kind = seg.get("type")
        here = ref.here
        if kind == "takeoff":
            ref.minsnap(np.array([[here[0], here[1], float(seg.get("height_m", 2.0))]]), float(seg.get("speed_mps", 1.0)))
            ref.hold(1.0)
        elif kind == "hover":
            ref.hold(float(seg.get("duration_s", 3.0)))
        elif kind == "climb":
            ref.minsnap(np.array([[here[0], here[1], max(here[2] + float(seg["dz_m"]), float(seg.get("min_height_m", 0.3)))]]),
                        float(seg.get("speed_mps", 1.5)))
            ref.hold(float(seg.get("pause_s", 0.5)))
        elif kind == "waypoints":
            for p in seg["points"]:  # [north, east, height]
                ref.minsnap(np.array([[float(p[1]), float(p[0]), float(p[2])]]), float(seg.get("speed_mps", 3.0)))
                ref.hold(float(seg.get("pause_s", 0.5)))
        elif kind in ("circle", "figure8"):
            speed = float(seg.get("speed_mps", 3.0))
            laps = float(seg.get("laps", 1.0))
            if kind == "circle":
                r = float(seg.get("radius_m", 4.0))
                length = 2 * math.pi * r * laps
            else:
                a = float(seg.get("size_m", 8.0)) / 2
                length = 6.1 * a * laps  # one lap of (a sin p, a/2 sin 2p) is ~6.1 a long
            T = length / speed + 2.0  # the ramps cost about a second each
            n = int(math.ceil(T / dt))
            phase = _smooth_phase(n, dt, 2 * math.pi * laps, 2.0)
            heading = ref.yaw_here
            c, s = math.cos(heading), math.sin(heading)
            if kind == "circle":  # centre to the left of the heading; starts at the current point
                lx, ly = r * np.sin(phase), r * (1 - np.cos(phase))
            else:
                lx, ly = a * np.sin(phase), 0.5 * a * np.sin(2 * phase)
            pos = np.stack([here[0] + c * lx - s * ly, here[1] + s * lx + c * ly, np.full(n, here[2])], axis=1)
            ref.extend(pos)
            ref.hold(float(seg.get("pause_s", 0.5)))
        elif kind == "yaw":
            ang = math.radians(float(seg.get("angle_deg", 90.0)))
            rate = math.radians(float(seg.get("rate_dps", 45.0)))
            n = int(math.ceil((abs(ang) / rate + 1.0) / dt))
            ref.extend(np.repeat(here[None, :], n, axis=0), ref.yaw_here + _smooth_phase(n, dt, ang, 1.0))
            ref.hold(0.5)
        elif kind == "land":
            ref.minsnap(np.array([[here[0], here[1], 0.0]]), float(seg.get("speed_mps", 0.7)))
            ref.hold(2.0)
        else:
            raise ValueError(f"mission segment {i}: unknown type {kind!r}")
    return ref.finish()


LOW_HOVER_M = 0.25  # body-origin height of the default low hover after takeoff (rotors ~3.5 R up: ~0.5 % thrust)


def random_mission(rng: np.random.Generator, duration_s: float = 60.0, low_hover_m: float | None = None) -> list[dict]:
    """Takeoff, a low hover, then a random order of waypoint legs, a circle, a figure-8, climbs and descents, yaw
    turns and hovers until about ``duration_s``, then back home low and land.

    ``low_hover_m`` (body-origin height, m): None flies the default low hover at 0.25 m, where the rotors sit ~3.5
    rotor radii up and ground effect adds ~0.5 % thrust (at the noise). A value makes the flight hover where ground
    effect exists, as a user's take-off and landing do: 3 s longer after a takeoff to 0.3 m and a descent, and again
    5 s before landing, at
    that height (0.06-0.16 m puts the rotors of the default vehicle at 0.8-1.3 rotor diameters, +2.5 % to +0.9 %
    thrust). The random draws are the same either way, so the rest of the mission does not change."""
    u = rng.uniform
    h0 = round(u(1.5, 2.5), 2)
    low = LOW_HOVER_M if low_hover_m is None else float(low_hover_m)
    hover0 = round(u(3, 5), 1) + (0.0 if low_hover_m is None else 3.0)
    if low_hover_m is None:
        m = [{"type": "takeoff", "height_m": low, "speed_mps": 0.5}]
    else:  # from the ground straight to a few cm the controller's integrator (off until 5 cm) lifts off late
        m = [{"type": "takeoff", "height_m": 0.3, "speed_mps": 0.5},
             {"type": "climb", "dz_m": low - 0.3, "speed_mps": 0.3, "min_height_m": low, "pause_s": 0.0}]
    m += [{"type": "hover", "duration_s": hover0},
          {"type": "climb", "dz_m": h0 - low, "speed_mps": 1.0}, {"type": "hover", "duration_s": 2.0}]
    pool = [
        lambda: {"type": "waypoints", "points": [[round(u(-8, 8), 1), round(u(-8, 8), 1), round(u(1.5, 4), 1)]
                                                 for _ in range(2)], "speed_mps": round(u(2.5, 5), 1), "pause_s": 0.5},
        lambda: _circle(u(3, 5), u(2.5, 4.5)),
        lambda: _figure8(u(6, 10), u(2.5, 4.5)),
        lambda: {"type": "climb", "dz_m": round(u(1.5, 3), 1), "speed_mps": round(u(1, 2), 1)},
        lambda: {"type": "climb", "dz_m": -round(u(1, 2), 1), "speed_mps": round(u(0.8, 1.5), 1)},
        lambda: {"type": "yaw", "angle_deg": float(rng.choice([-120, 90, 180])), "rate_dps": 60},
        lambda: {"type": "hover", "duration_s": round(u(3, 5), 1)},
    ]
    est = 12.0
    order = list(rng.permutation(len(pool)))
    k = 0
    while est < duration_s - 12.0:
        seg = pool[order[k % len(pool)]]()
        k += 1
        if k % len(pool) == 0:
            order = list(rng.permutation(len(pool)))
        m.append(seg)
        est += _estimate_s(seg)
    m += [{"type": "waypoints", "points": [[0.0, 0.0, 1.5]], "speed_mps": 2.0},
          {"type": "climb", "dz_m": -1.2, "speed_mps": 0.8}, {"type": "hover", "duration_s": 3.0}]
    if low_hover_m is not None:
        m += [{"type": "climb", "dz_m": low - 0.3, "speed_mps": 0.3, "min_height_m": low}, {"type": "hover", "duration_s": 5.0}]
    m += [{"type": "land", "speed_mps": 0.5}]
    return m


def _circle(r: float, v: float) -> dict:
    """A circle whose centripetal acceleration stays <= 4 m/s^2 (tilt <= 22 deg)."""
    return {"type": "circle", "radius_m": round(r, 1), "speed_mps": round(min(v, math.sqrt(4.0 * r)), 1), "laps": 1}


def _figure8(size: float, v: float) -> dict:
    """A figure-8 (half-width a = size/2, lobes a/2) with peak acceleration ~ 4 v^2 / a <= 5 m/s^2."""
    return {"type": "figure8", "size_m": round(size, 1), "speed_mps": round(min(v, math.sqrt(5.0 * size / 8)), 1),
            "laps": 1}


def _estimate_s(seg: dict) -> float:
    kind = seg["type"]
    if kind == "waypoints":
        return (10.0 * 1.9 / seg["speed_mps"] + 0.5) * len(seg["points"])
    if kind == "circle":
        return 2 * math.pi * seg["radius_m"] / seg["speed_mps"] + 2.5
    if kind == "figure8":
        return 3.05 * seg["size_m"] / seg["speed_mps"] + 2.5
    if kind == "climb":
        return abs(seg["dz_m"]) / seg["speed_mps"] * 1.9 + 0.5  # minimum snap: average = peak / 1.9
    if kind == "yaw":
        return abs(seg["angle_deg"]) / seg["rate_dps"] + 1.5
    return float(seg.get("duration_s", 3.0))
