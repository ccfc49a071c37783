"""Setpoint generators for the automatic modes: a straight leg, yaw slewing, the landing speed profile, an orbit.

PX4's multicopter auto modes feed the position controller a jerk-limited trajectory towards the next target
(FlightTaskAuto). Here a leg is a point moving along the straight line from start to target, accelerating at
MPC_ACC_HOR up to the cruise speed and braking so it stops on the target (v = sqrt(2 a d)); the position
controller tracks it with the leg's velocity as feed-forward. The point waits for the vehicle when it falls
more than ``MAX_LAG_M`` behind, so a slow vehicle is never pulled by a far-away setpoint.
"""

from __future__ import annotations

import math

import numpy as np

MAX_LAG_M = 3.0
GRAVITY = 9.80665


class Leg:
    """A straight 3-D leg; ``speed_mps`` along the line, vertical part limited to ``vz_up`` / ``vz_down``."""

    def __init__(self, start_ned, target_ned, speed_mps: float, acc_mps2: float = 3.0, vz_up: float = 3.0,
                 vz_down: float = 1.0, velocity_ned=None):
        self.start = np.array(start_ned, dtype=float)
        self.target = np.array(target_ned, dtype=float)
        d = self.target - self.start
        self.length = float(np.linalg.norm(d))
        self.dir = d / self.length if self.length > 1e-6 else np.zeros(3)
        vz_lim = vz_down if self.dir[2] > 0 else vz_up
        self.speed = float(speed_mps)
        if abs(self.dir[2]) > 1e-6:
            self.speed = min(self.speed, vz_lim / abs(self.dir[2]))
        self.acc = max(float(acc_mps2), 0.1)
        self.s = 0.0
        # start at the vehicle's speed along the leg (no velocity step when a leg follows a moving vehicle)
        v0 = float(np.dot(np.asarray(velocity_ned, dtype=float), self.dir)) if velocity_ned is not None else 0.0
        self.v = min(max(v0, 0.0), self.speed)

    @property
    def done(self) -> bool:
        return self.s >= self.length - 1e-6

    def horizontal_length(self) -> float:
        return float(np.hypot(*(self.target - self.start)[:2]))

    def set_speed(self, speed_mps: float) -> None:
        self.speed = float(speed_mps)

    def step(self, position_ned, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by dt_s; (position setpoint, velocity and acceleration feed-forward)."""
        remaining = self.length - self.s
        v_brake = math.sqrt(2.0 * self.acc * max(remaining, 0.0))
        v = min(self.speed, v_brake, self.v + self.acc * dt_s)
        d, p0 = self.dir, self.start  # plain floats: this runs every control tick
        along = ((position_ned[0] - p0[0]) * d[0] + (position_ned[1] - p0[1]) * d[1]
                 + (position_ned[2] - p0[2]) * d[2])
        if self.s - along > MAX_LAG_M:  # the vehicle is lagging: let it catch up
            v = min(v, max(0.0, self.v - self.acc * dt_s))
        acc = (v - self.v) / dt_s if dt_s > 0 else 0.0
        self.v = v
        self.s = min(self.length, self.s + v * dt_s)
        vel = self.dir * (v if not self.done else 0.0)
        return self.start + self.dir * self.s, vel, self.dir * acc


class YawSlew:
    """Yaw setpoint moving towards a target at a limited rate (MPC_YAWRAUTO_MAX)."""

    def __init__(self, yaw_rad: float):
        self.yaw = float(yaw_rad)

    def step(self, target_rad: float, rate_radps: float, dt_s: float) -> float:
        if math.isfinite(target_rad):
            err = math.remainder(target_rad - self.yaw, 2.0 * math.pi)
            step = max(-rate_radps * dt_s, min(rate_radps * dt_s, err))
            self.yaw = math.remainder(self.yaw + step, 2.0 * math.pi)
        return self.yaw


def land_speed_mps(params, height_m: float) -> float:
    """PX4 descent speed: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2, linear between."""
    slow = max(0.1, params.get("MPC_LAND_SPEED", 0.7))
    fast = max(slow, params.get("MPC_Z_V_AUTO_DN", 1.5))
    alt1, alt2 = params.get("MPC_LAND_ALT1", 10.0), params.get("MPC_LAND_ALT2", 5.0)
    if height_m <= alt2:
        return slow
    if height_m >= alt1 or alt1 <= alt2:
        return fast
    return slow + (fast - slow) * (height_m - alt2) / (alt1 - alt2)


class Orbit:
    """DO_ORBIT: circle ``radius_m`` (> 0 clockwise seen from above) about a NED centre at ``speed_mps``, nose to
    the centre; the radius is approached at 1 m/s from wherever the vehicle starts."""

    def __init__(self, center_ned, radius_m: float, speed_mps: float, position_ned):
        self.center = np.array(center_ned, dtype=float)
        self.radius = abs(float(radius_m))
        self.direction = 1.0 if radius_m > 0 else -1.0
        self.speed = abs(float(speed_mps))
        rel = np.asarray(position_ned, dtype=float)[:2] - self.center[:2]
        self.r_now = float(np.hypot(*rel))
        self.theta = math.atan2(rel[1], rel[0]) if self.r_now > 0.1 else 0.0

    def step(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(position sp, velocity ff, acceleration ff, yaw sp)."""
        dr = self.radius - self.r_now
        self.r_now += max(-dt_s, min(dt_s, dr))  # 1 m/s radial approach
        r = max(self.r_now, 0.1)
        w = self.direction * self.speed / r
        self.theta += w * dt_s
        c, s = math.cos(self.theta), math.sin(self.theta)
        pos = self.center + np.array([r * c, r * s, 0.0])
        vel = np.array([-r * w * s, r * w * c, 0.0])
        acc = np.array([-r * w * w * c, -r * w * w * s, 0.0])
        yaw = math.atan2(-s, -c)  # facing the centre
        return pos, vel, acc, yaw
