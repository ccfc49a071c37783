"""PX4-like multicopter cascade, batched over B vehicles: position -> velocity -> acceleration/attitude -> body
rates -> desired wrench [F_z N (up), M_x, M_y, M_z N m].

Structure after PX4 mc_pos_control (PositionControl: P on position, PID on velocity with anti-windup, tilt limit)
and mc_att_control / mc_rate_control (attitude P on the SO(3) error, rate PID, rate limits). Gains are in
physical units (1/s, 1/s^2): the rate loop outputs angular acceleration, multiplied by the nominal inertia, so one
tuning flies every preset. The controller uses the vehicle's nominal mass and inertia, never the active effects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from px4mix.frames import GRAVITY_MPS2
from px4mix.sim.rigid_body import cross
from px4mix.vehicle import VehicleDescription


@dataclass(frozen=True)
class ControllerGains:
    pos_p_xy: float = 0.95  # 1/s, MPC_XY_P
    pos_p_z: float = 1.0  # 1/s, MPC_Z_P
    vel_p_xy: float = 1.8  # 1/s, MPC_XY_VEL_P_ACC
    vel_i_xy: float = 0.4  # 1/s^2, MPC_XY_VEL_I_ACC
    vel_p_z: float = 4.0  # 1/s, MPC_Z_VEL_P_ACC
    vel_i_z: float = 2.0  # 1/s^2, MPC_Z_VEL_I_ACC
    vel_max_xy: float = 12.0  # m/s, MPC_XY_VEL_MAX
    vel_max_up: float = 3.0  # m/s, MPC_Z_VEL_MAX_UP
    vel_max_down: float = 1.5  # m/s, MPC_Z_VEL_MAX_DN
    acc_int_max: float = 3.0  # m/s^2, velocity integrator limit (anti-windup)
    tilt_max_rad: float = math.radians(40.0)  # MPC_TILTMAX_AIR
    thrust_min: float = 0.08  # collective floor, fraction of max (MPC_THR_MIN 0.12 in PX4)
    thrust_max: float = 0.95  # collective ceiling, fraction of max
    att_p: tuple[float, float, float] = (6.0, 6.0, 3.0)  # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    rate_max: tuple[float, float, float] = (3.8, 3.8, 3.5)  # rad/s, MC_ROLLRATE_MAX 220 deg/s, yaw 200 deg/s
    rate_p: tuple[float, float, float] = (16.0, 16.0, 8.0)  # 1/s
    rate_i: tuple[float, float, float] = (8.0, 8.0, 4.0)  # 1/s^2
    rate_d: tuple[float, float, float] = (0.25, 0.25, 0.0)  # 1, on measured angular acceleration
    rate_int_max: float = 10.0  # rad/s^2, rate integrator limit (anti-windup)
    outer_rate_hz: float = 50.0  # Hz, position/velocity loop rate


class CascadeController:
    """State lives in arrays (B, ...); ``update`` is called at the controller rate."""

    def __init__(self, vehicle: VehicleDescription, batch: int, dt_s: float, gains: ControllerGains | None = None):
        self.g = gains or ControllerGains()
        self.dt = dt_s
        self.B = batch
        self.mass = vehicle.mass_kg
        self.I = vehicle.inertia_matrix
        self.f_max = vehicle.max_thrust_n * float(np.sum(-vehicle.rotor_axes_frd[:, 2]))
        g = self.g
        self.kp_pos = np.array([g.pos_p_xy, g.pos_p_xy, g.pos_p_z])
        self.kp_vel = np.array([g.vel_p_xy, g.vel_p_xy, g.vel_p_z])
        self.ki_vel = np.array([g.vel_i_xy, g.vel_i_xy, g.vel_i_z])
        self.att_p, self.rate_max = np.array(g.att_p), np.array(g.rate_max)
        self.rate_p, self.rate_i, self.rate_d = np.array(g.rate_p), np.array(g.rate_i), np.array(g.rate_d)
        self.tan_tilt = math.tan(g.tilt_max_rad)
        self._neg_att_p, self._neg_rate_max, self._inv_dt = -self.att_p, -self.rate_max, 1.0 / dt_s
        self._att_p_list, self._rate_max_list = list(map(float, g.att_p)), list(map(float, g.rate_max))
        self._rate_p_list, self._rate_i_list, self._rate_d_list = (list(map(float, x)) for x in (g.rate_p, g.rate_i, g.rate_d))
        self._I_list = np.asarray(self.I, dtype=float).tolist()
        self.I_T = self.I.T.copy()
        self.f_lo, self.f_hi = g.thrust_min * self.f_max, g.thrust_max * self.f_max
        self.outer_every = max(int(round(1.0 / (g.outer_rate_hz * dt_s))), 1)
        self.reset()

    def reset(self) -> None:
        B = self.B
        self.vel_int = np.zeros((B, 3))
        self.rate_int = np.zeros((B, 3))
        self.omega_prev = np.zeros((B, 3))
        self.saturated = np.zeros(B, dtype=bool)
        self.f_ned = np.tile([0.0, 0.0, -self.mass * GRAVITY_MPS2], (B, 1))
        self.R_sp = np.tile(np.eye(3), (B, 1, 1))
        self._calls = 0

    def update(self, pos, vel, R_flat, omega, pos_sp, vel_ff, acc_ff, yaw_sp, rate_exc, thrust_exc, landed):
        """Desired wrench (B, 4) for the current state and setpoints (all NED / FRD, SI).

        The position/velocity loop runs every ``outer_every`` calls (PX4's position controller runs at the
        local-position rate, ~50 Hz), the attitude and rate loops on every call."""
        g, dt = self.g, self.dt
        if self._calls % self.outer_every == 0:
            self._outer(pos, vel, pos_sp, vel_ff, acc_ff, yaw_sp, landed)
        self._calls += 1
        if self.B == 1:
            return self._inner_one(R_flat, omega, rate_exc, thrust_exc, landed)
        R = R_flat.reshape(-1, 3, 3)
        f_up = (self.f_ned * -R[:, :, 2]).sum(axis=1)  # projection on the current thrust axis
        f_up = np.minimum(np.maximum(f_up, self.f_lo), self.f_hi) + thrust_exc * self.f_max
        # SO(3) attitude error e_R = 0.5 vee(R_sp^T R - R^T R_sp) -> rate setpoint
        e = (self.R_sp.transpose(0, 2, 1) @ R).reshape(-1, 9) @ VEE
        rate_sp = np.minimum(np.maximum(self._neg_att_p * e, self._neg_rate_max), self.rate_max) + rate_exc
        # rate PID -> angular acceleration -> moment (with gyroscopic feed-forward); conditional integration
        rerr = rate_sp - omega
        omega_dot = (omega - self.omega_prev) * self._inv_dt
        self.omega_prev = omega
        alpha = self.rate_p * rerr + self.rate_i * self.rate_int - self.rate_d * omega_dot
        ri = self.rate_int + rerr * dt
        if self.saturated.any() or landed.any():
            ri = np.where((self.saturated | landed)[:, None], self.rate_int, ri)
        self.rate_int = np.minimum(np.maximum(ri, -g.rate_int_max), g.rate_int_max)
        Iw = omega @ self.I_T
        out = np.empty((omega.shape[0], 4))
        out[:, 0] = f_up
        out[:, 1:4] = alpha @ self.I_T + cross(omega, Iw)
        return out

    def _inner_one(self, R_flat, omega, rate_exc, thrust_exc, landed):
        """The attitude and rate loops of ``update`` for one vehicle on Python floats (the same equations; a
        third of the cost of ~35 numpy calls on 1-element arrays). State stays in the (1, k) arrays."""
        g, dt = self.g, self.dt
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_flat[0].tolist()
        fx, fy, fz = self.f_ned[0].tolist()
        f_up = -(fx * r02 + fy * r12 + fz * r22)  # projection on the current thrust axis
        f_up = min(max(f_up, self.f_lo), self.f_hi) + float(np.reshape(thrust_exc, -1)[0]) * self.f_max
        (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = self.R_sp[0].tolist()
        # e_R = 0.5 vee(M - M^T), M = R_sp^T R: only the off-diagonal entries of M are needed
        m01 = s00 * r01 + s10 * r11 + s20 * r21
        m02 = s00 * r02 + s10 * r12 + s20 * r22
        m10 = s01 * r00 + s11 * r10 + s21 * r20
        m12 = s01 * r02 + s11 * r12 + s21 * r22
        m20 = s02 * r00 + s12 * r10 + s22 * r20
        m21 = s02 * r01 + s12 * r11 + s22 * r21
        e = (0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))
        w = omega[0].tolist()
        w_prev = self.omega_prev[0].tolist()
        ri_old = self.rate_int[0].tolist()
        exc = np.reshape(rate_exc, -1).tolist()
        frozen = bool(self.saturated[0]) or bool(landed[0])
        lim = g.rate_int_max
        alpha, ri_new = [], []
        for k in range(3):
            rate_sp = min(max(self._att_p_list[k] * -e[k], -self._rate_max_list[k]), self._rate_max_list[k]) + exc[k]
            rerr = rate_sp - w[k]
            omega_dot = (w[k] - w_prev[k]) * self._inv_dt
            alpha.append(self._rate_p_list[k] * rerr + self._rate_i_list[k] * ri_old[k] - self._rate_d_list[k] * omega_dot)
            ri = ri_old[k] if frozen else ri_old[k] + rerr * dt
            ri_new.append(min(max(ri, -lim), lim))
        self.omega_prev = omega
        self.rate_int = np.array([ri_new])
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._I_list
        wx, wy, wz = w
        ax, ay, az = alpha
        lx, ly, lz = i00 * wx + i01 * wy + i02 * wz, i10 * wx + i11 * wy + i12 * wz, i20 * wx + i21 * wy + i22 * wz
        return np.array([[f_up, i00 * ax + i01 * ay + i02 * az + (wy * lz - wz * ly),
                          i10 * ax + i11 * ay + i12 * az + (wz * lx - wx * lz),
                          i20 * ax + i21 * ay + i22 * az + (wx * ly - wy * lx)]])

    def _outer(self, pos, vel, pos_sp, vel_ff, acc_ff, yaw_sp, landed):
        g, dt = self.g, self.dt * self.outer_every
        vel_sp = self.kp_pos * (pos_sp - pos) + vel_ff
        h = np.sqrt(vel_sp[:, 0] ** 2 + vel_sp[:, 1] ** 2)
        vel_sp[:, :2] *= np.minimum(1.0, g.vel_max_xy / np.maximum(h, 1e-9))[:, None]
        vel_sp[:, 2] = np.minimum(np.maximum(vel_sp[:, 2], -g.vel_max_up), g.vel_max_down)  # clip, minus its overhead
        err = vel_sp - vel
        acc_sp = self.kp_vel * err + self.ki_vel * self.vel_int + acc_ff
        frozen = (self.saturated | landed)[:, None]
        vi = np.where(frozen, self.vel_int, self.vel_int + err * dt)
        self.vel_int = np.minimum(np.maximum(vi, -g.acc_int_max), g.acc_int_max)
        # acceleration -> thrust vector (NED force the rotors must supply), tilt limited
        f = self.mass * (acc_sp - _GRAVITY_NED)
        f[:, 2] = np.minimum(f[:, 2], -g.thrust_min * self.f_max)
        fh = np.sqrt(f[:, 0] ** 2 + f[:, 1] ** 2)
        f[:, :2] *= np.minimum(1.0, -f[:, 2] * self.tan_tilt / np.maximum(fh, 1e-9))[:, None]
        self.f_ned = f
        # desired attitude from body z and yaw (PX4 bodyzToAttitude)
        b3 = -f / _norm(f)
        c1 = np.stack([np.cos(yaw_sp), np.sin(yaw_sp), np.zeros_like(yaw_sp)], axis=1)
        b2 = cross(b3, c1)
        b2 /= _norm(b2)
        self.R_sp = np.stack([cross(b2, b3), b2, b3], axis=2)


_GRAVITY_NED = np.array([0.0, 0.0, GRAVITY_MPS2])


def _norm(a: np.ndarray) -> np.ndarray:
    """Row norms (B, 1): what np.linalg.norm(a, axis=1, keepdims=True) computes, without its call overhead."""
    return np.sqrt((a * a).sum(axis=1, keepdims=True))


def _vee_matrix() -> np.ndarray:
    """V (9, 3): 0.5 vee(E - E^T) = E_flat @ V."""
    V = np.zeros((3, 3, 3))
    for i, j, k in ((2, 1, 0), (0, 2, 1), (1, 0, 2)):
        V[i, j, k] = 0.5
        V[j, i, k] = -0.5
    return V.reshape(9, 3)


VEE = _vee_matrix()
