"""Stick-driven modes from MANUAL_CONTROL (PX4 manual_control_setpoint -> FlightTaskManual*, mc_att_control).

MANUAL_CONTROL: x pitch stick (forward +), y roll stick (right +), r yaw stick, each -1000..1000; z throttle
0..1000 (500 = centre). Deadzone MAN_DEADZONE (0.1) on each stick.

* POSCTL: horizontal velocity x,y * MPC_VEL_MANUAL in the heading frame, climb rate from the throttle
  (centre holds altitude, MPC_Z_VEL_MAX_UP / _DN at the ends), yaw rate r * MPC_MAN_Y_MAX; centred sticks hold
  the position where they were released.
* ALTCTL: the sticks command tilt (x,y * MPC_MAN_TILT_MAX), expressed as the horizontal acceleration
  g tan(tilt) on top of the current velocity (the velocity loop adds nothing), altitude as in POSCTL.
* STABILIZED / MANUAL (a multicopter's MANUAL is stabilised): attitude from the sticks, collective thrust
  from the throttle (MPC_THR_HOVER at centre, MPC_THR_CURVE 0).
* ACRO (mc_rate_control): body rates from the sticks, roll y, pitch -x, yaw r, each through PX4's superexpo
  (MC_ACRO_EXPO / _SUPEXPO, _Y for yaw) times MC_ACRO_R_MAX / _P_MAX / _Y_MAX; collective thrust = throttle;
  no deadzone and no self-levelling (centred sticks hold the attitude, not level).
On the ground the vehicle idles until the throttle rises above 65 % (POSCTL, ALTCTL) or 10 % (STABILIZED, ACRO).
"""

from __future__ import annotations

import math

import numpy as np

from px4mix.frames import quat_from_euler
from px4mix.mavlink.backend import AttitudeSetpoint, IdleSetpoint, PositionSetpoint, RatesSetpoint
from px4mix.mavlink.modes import FlightMode

GRAVITY = 9.80665


def _dz(v: float, dz: float) -> float:
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v)


def superexpo(v: float, expo: float, superexpo_: float) -> float:
    """PX4 math::superexpo on a stick value in [-1, 1]: expo (1 - e) v + e v^3, then / (1 - |v| g) (1 - g)."""
    v = min(max(v, -1.0), 1.0)
    e = min(max(expo, 0.0), 1.0)
    g = min(max(superexpo_, 0.0), 0.99)
    return ((1.0 - e) * v + e * v * v * v) * (1.0 - g) / (1.0 - abs(v) * g)


class ManualControl:
    def __init__(self, params):
        self.params = params
        self.sticks = (0.0, 0.0, 0.5, 0.0)  # x, y, throttle [0, 1], r
        self.last_s: float | None = None
        self.hold_ned = np.zeros(3)
        self.yaw = 0.0
        self._xy_held = True
        self._z_held = True

    @property
    def active(self) -> bool:
        return self.last_s is not None

    def on_message(self, m, t_s: float) -> None:
        vals = [m.x, m.y, m.z, m.r]
        if not all(math.isfinite(v) for v in vals):
            return
        x, y, z, r = (max(-1000, min(1000, int(v))) for v in vals)
        self.sticks = (x / 1000.0, y / 1000.0, max(0, z) / 1000.0, r / 1000.0)
        self.last_s = t_s

    def enter(self, mode: FlightMode, state) -> None:
        self.hold_ned = np.array(state.position_ned_m, dtype=float)
        w, qx, qy, qz = state.q_wxyz
        self.yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        self._xy_held = self._z_held = True

    def setpoint(self, mode: FlightMode, state, landed: bool, t_s: float, dt_s: float):
        p = self.params
        dz = p.get("MAN_DEADZONE", 0.1)
        x, y, thr, r = self.sticks
        if mode == FlightMode.ACRO:
            if landed and thr < 0.1:
                return IdleSetpoint()
            e, g = p.get("MC_ACRO_EXPO", 0.69), p.get("MC_ACRO_SUPEXPO", 0.7)
            rates = (math.radians(p.get("MC_ACRO_R_MAX", 720.0)) * superexpo(y, e, g),
                     math.radians(p.get("MC_ACRO_P_MAX", 720.0)) * superexpo(-x, e, g),
                     math.radians(p.get("MC_ACRO_Y_MAX", 540.0)) * superexpo(
                         r, p.get("MC_ACRO_EXPO_Y", 0.69), p.get("MC_ACRO_SUPEXPOY", 0.7)))
            return RatesSetpoint(rates, float(min(max(thr, 0.0), 1.0)))
        x, y, r = _dz(x, dz), _dz(y, dz), _dz(r, dz)
        climb = _dz(2.0 * thr - 1.0, dz)  # -1 .. 1, centre = hold
        takeoff_thr = 0.1 if mode in (FlightMode.STABILIZED, FlightMode.MANUAL) else 0.65
        if landed and thr < takeoff_thr:
            self.enter(mode, state)
            return IdleSetpoint()
        self.yaw = math.remainder(self.yaw + r * math.radians(p.get("MPC_MAN_Y_MAX", 150.0)) * dt_s, 2 * math.pi)
        pos = np.asarray(state.position_ned_m, dtype=float)
        vel = np.asarray(state.velocity_ned_mps, dtype=float)
        if mode in (FlightMode.STABILIZED, FlightMode.MANUAL):
            tilt = math.radians(p.get("MPC_MAN_TILT_MAX", 35.0))
            q = quat_from_euler(np.array([y * tilt, -x * tilt, self.yaw]))
            hover = p.get("MPC_THR_HOVER", 0.5)
            thrust = thr / 0.5 * hover if thr <= 0.5 else hover + (thr - 0.5) / 0.5 * (p.get("MPC_THR_MAX", 1.0) - hover)
            return AttitudeSetpoint(tuple(float(v) for v in q), float(thrust))
        # vertical: hold the altitude at centre throttle, else a climb/descent rate
        if climb == 0.0:
            if not self._z_held:
                self.hold_ned[2] = pos[2]
                self._z_held = True
            z_sp, vz = float(self.hold_ned[2]), 0.0
        else:
            self._z_held = False
            vz = -climb * (p.get("MPC_Z_VEL_MAX_UP", 3.0) if climb > 0 else p.get("MPC_Z_VEL_MAX_DN", 1.5))
            z_sp = math.nan
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        if mode == FlightMode.ALTCTL:
            tilt = math.radians(p.get("MPC_MAN_TILT_MAX", 35.0))
            a_body = np.array([x, y]) * GRAVITY * math.tan(tilt)
            acc = (c * a_body[0] - s * a_body[1], s * a_body[0] + c * a_body[1], 0.0)
            return PositionSetpoint((math.nan, math.nan, z_sp), (float(vel[0]), float(vel[1]), vz), self.yaw, acc)
        # POSCTL
        if x == 0.0 and y == 0.0:
            if not self._xy_held:
                self.hold_ned[:2] = pos[:2]
                self._xy_held = True
            return PositionSetpoint((float(self.hold_ned[0]), float(self.hold_ned[1]), z_sp), (0.0, 0.0, vz), self.yaw)
        self._xy_held = False
        vmax = p.get("MPC_VEL_MANUAL", 10.0)
        vn, ve = vmax * (c * x - s * y), vmax * (s * x + c * y)
        return PositionSetpoint((math.nan, math.nan, z_sp), (vn, ve, vz), self.yaw)
