"""Batched 6-DOF rigid body: RK4 on position, velocity, attitude quaternion and body rates; ground contact.

State arrays are batch-first: pos_ned_m (B, 3), vel_ned_mps (B, 3), q_wxyz (B, 4) FRD->NED, omega_frd_radps (B, 3).
Forces and moments are held over one step (zero-order hold at the physics rate, as PX4 SIH does); RK4 integrates
the rigid-body kinematics and Euler's equation within it. The bilinear maps (q q^T -> R, q x omega -> q_dot,
omega x I omega) are precomputed tensors so each RK stage is a handful of numpy calls. At B = 1 the cost of a numpy
call is its overhead whatever it computes, so one vehicle is stepped on Python floats instead (same equations).
"""

from __future__ import annotations

import math

import numpy as np

from px4mix.frames import GRAVITY_MPS2


def _rotation_tensor() -> np.ndarray:
    """C (16, 9): R_flat = (q q^T)_flat @ C for a unit quaternion (row-major R, FRD -> NED)."""
    C = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)

    def add(i, j, terms):
        for coef, a, b in terms:
            C[a, b, i, j] += coef

    add(0, 0, [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)])
    add(0, 1, [(2, x, y), (-2, w, z)])
    add(0, 2, [(2, x, z), (2, w, y)])
    add(1, 0, [(2, x, y), (2, w, z)])
    add(1, 1, [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)])
    add(1, 2, [(2, y, z), (-2, w, x)])
    add(2, 0, [(2, x, z), (-2, w, y)])
    add(2, 1, [(2, y, z), (2, w, x)])
    add(2, 2, [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)])
    return C.reshape(16, 9)


def _quat_rate_tensor() -> np.ndarray:
    """H (12, 4): q_dot = (q omega^T)_flat @ H = 0.5 q (x) [0, omega] (body rates)."""
    H = np.zeros((4, 3, 4))
    # q (x) [0, w]: w-comp -qx wx - qy wy - qz wz; x: qw wx + qy wz - qz wy; y: qw wy - qx wz + qz wx; z: qw wz + qx wy - qy wx
    H[1, 0, 0] = H[2, 1, 0] = H[3, 2, 0] = -0.5
    H[0, 0, 1] = 0.5; H[2, 2, 1] = 0.5; H[3, 1, 1] = -0.5
    H[0, 1, 2] = 0.5; H[1, 2, 2] = -0.5; H[3, 0, 2] = 0.5
    H[0, 2, 3] = 0.5; H[1, 1, 3] = 0.5; H[2, 0, 3] = -0.5
    return H.reshape(12, 4)


def _cross_tensor() -> np.ndarray:
    """X (9, 3): a x b = (a b^T)_flat @ X."""
    X = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        X[j, k, i] = 1.0
        X[k, j, i] = -1.0
    return X.reshape(9, 3)


R_TENSOR = _rotation_tensor()
QDOT_TENSOR = _quat_rate_tensor()
CROSS_TENSOR = _cross_tensor()
GRAVITY_NED = np.array([0.0, 0.0, GRAVITY_MPS2])
SMALL_BATCH = 8  # up to this many vehicles the per-vehicle tensor path is faster


def rotation_flat(q_wxyz: np.ndarray) -> np.ndarray:
    """(B, 9) row-major R_frd2ned for unit quaternions (B, 4)."""
    B = q_wxyz.shape[0]
    return (q_wxyz[:, :, None] * q_wxyz[:, None, :]).reshape(B, 16) @ R_TENSOR


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    B = a.shape[0]
    return (a[:, :, None] * b[:, None, :]).reshape(B, 9) @ CROSS_TENSOR


class RigidBody:
    """Equations of motion for B vehicles sharing one inertia (body FRD about the centre of mass).

    With u = [q, omega] (7), every nonlinear term of the derivative is linear in u u^T (49): R(q) f_b in q q^T,
    q_dot = 0.5 q (x) [0, omega] in q omega^T, I^-1 (omega x I omega) in omega omega^T. One (49, 10) tensor per
    vehicle and step (f_b enters linearly) turns an RK stage into one outer product and one matmul.
    """

    def __init__(self, inertia_kgm2: np.ndarray):
        self.I = np.asarray(inertia_kgm2, dtype=float)
        self.I_inv = np.linalg.inv(self.I)
        K0 = np.zeros((7, 7, 10))  # [acc(3), q_dot(4), omega_dot(3)] from u_i u_j
        K0[0:4, 4:7, 3:7] = QDOT_TENSOR.reshape(4, 3, 4)
        # omega x (I omega) = sum_jl w_j w_l (e_j x I e_l)
        gyro = np.zeros((3, 3, 3))
        for j in range(3):
            for l in range(3):
                gyro[j, l] = np.cross(np.eye(3)[j], self.I[:, l])
        K0[4:7, 4:7, 7:10] = -gyro @ self.I_inv.T
        self.K0 = K0.reshape(49, 10)
        KF = np.zeros((3, 7, 7, 10))  # R(q) f_b: d acc / d f_b
        RT = R_TENSOR.reshape(4, 4, 3, 3)
        for c in range(3):
            KF[c, 0:4, 0:4, 0:3] = RT[:, :, :, c]
        self.KF = KF.reshape(3, 490)
        Kb = np.zeros((7, 7, 19))  # large batches: [acc slot, q_dot, omega_dot, R_flat] by one GEMM
        Kb[:, :, 3:10] = K0[:, :, 3:10]
        Kb[0:4, 0:4, 10:19] = R_TENSOR.reshape(4, 4, 9)
        self.Kb = Kb.reshape(49, 19)
        # u u^T is symmetric: its 28 upper-triangle products with K_ij + K_ji (i < j) give the same sums
        self._iu, self._ju = np.triu_indices(7)
        self._Kb_sym = np.array([Kb[i, j] + (Kb[j, i] if i != j else 0.0) for i, j in zip(self._iu, self._ju)])
        self._scaled_for, self._scaled_cache = None, None
        self._I_list, self._I_inv_list = self.I.tolist(), self.I_inv.tolist()

    def step(self, pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, dt_s: float):
        """One RK4 step; forces exclude gravity; ``inv_mass_kg`` (B, 1). Returns new (pos, vel, q, omega).

        One vehicle runs on Python floats, small batches use a per-vehicle (49, 10) tensor (fewest numpy calls),
        large batches one shared GEMM per stage plus an element-wise R f_b (best throughput). All compute the
        same RK4 step to rounding (tested)."""
        B = q.shape[0]
        if B == 1:
            return self._step_one(pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, dt_s)
        if B > SMALL_BATCH:
            return self._step_gemm(pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, dt_s)
        return self._step_small(pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, dt_s)

    def _step_small(self, pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, dt_s):
        B = q.shape[0]
        hh = 0.5 * dt_s  # stages carry (h/2) k directly: one call per stage update
        KFh, K0h = self._scaled(hh)
        K = ((force_frd_n * inv_mass_kg) @ KFh).reshape(B, 49, 10) + K0h
        c = np.concatenate([(force_ned_n * inv_mass_kg + GRAVITY_NED) * hh, np.zeros((B, 4)),
                            moment_frd_nm @ (hh * self.I_inv.T)], axis=1)[:, None, :]
        y1 = np.concatenate([vel, q, omega], axis=1)[:, None, :]  # (B, 1, 10): [vel, q, omega]

        def half_step(y):
            u = y[:, :, 3:10]
            return (u.transpose(0, 2, 1) * u).reshape(B, 1, 49) @ K + c

        d1 = half_step(y1)
        d2 = half_step(y1 + d1)
        d3 = half_step(y1 + d2)
        d4 = half_step(y1 + (d3 + d3))
        s = d2 + d3
        y = (y1 + (d1 + s + s + d4) * (1.0 / 3.0))[:, 0, :]
        # position: RK4 of p' = v with the stage velocities v1 + {0, d1, d2, 2 d3}: p + h v1 + (h/3)(d1 + d2 + d3)
        pos_new = pos + dt_s * vel + (dt_s / 3.0) * (d1 + s)[:, 0, 0:3]
        qn = y[:, 3:7]
        qn /= np.sqrt((qn * qn).sum(axis=1, keepdims=True))
        return pos_new, y[:, 0:3], qn, y[:, 7:10]

    def _step_one(self, pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, h):
        """B = 1 in Python floats: the same equations and RK4 as the tensor paths (the same quadratic forms of
        q and omega), 3x fewer interpreter-level operations than ~60 numpy calls on 1-element arrays. Agrees
        with them to rounding (tested)."""
        im = float(inv_mass_kg[0, 0])
        ax, ay, az = (f * im for f in force_frd_n[0].tolist())
        fx, fy, fz = force_ned_n[0].tolist()
        cx, cy, cz = fx * im + GRAVITY_NED[0], fy * im + GRAVITY_NED[1], fz * im + GRAVITY_NED[2]
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._I_list
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._I_inv_list
        mx, my, mz = moment_frd_nm[0].tolist()
        ex = j00 * mx + j01 * my + j02 * mz  # I^-1 M
        ey = j10 * mx + j11 * my + j12 * mz
        ez = j20 * mx + j21 * my + j22 * mz

        def deriv(w, x, y, z, p, q_, r):
            ww, xx, yy, zz = w * w, x * x, y * y, z * z
            xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
            dvx = (ww + xx - yy - zz) * ax + 2.0 * (xy - wz) * ay + 2.0 * (xz + wy) * az + cx
            dvy = 2.0 * (xy + wz) * ax + (ww - xx + yy - zz) * ay + 2.0 * (yz - wx) * az + cy
            dvz = 2.0 * (xz - wy) * ax + 2.0 * (yz + wx) * ay + (ww - xx - yy + zz) * az + cz
            dw = -0.5 * (x * p + y * q_ + z * r)
            dx = 0.5 * (w * p + y * r - z * q_)
            dy = 0.5 * (w * q_ - x * r + z * p)
            dz = 0.5 * (w * r + x * q_ - y * p)
            lx = i00 * p + i01 * q_ + i02 * r  # I omega
            ly = i10 * p + i11 * q_ + i12 * r
            lz = i20 * p + i21 * q_ + i22 * r
            gx, gy, gz = q_ * lz - r * ly, r * lx - p * lz, p * ly - q_ * lx  # omega x I omega
            dp = ex - (j00 * gx + j01 * gy + j02 * gz)
            dq = ey - (j10 * gx + j11 * gy + j12 * gz)
            dr = ez - (j20 * gx + j21 * gy + j22 * gz)
            return (dvx, dvy, dvz, dw, dx, dy, dz, dp, dq, dr)

        # the RK4 stages written out per component (the same operations, in the same order, as the former
        # list comprehensions over [vel, q, omega]: bit-identical, without building 8 lists a step)
        v0, v1, v2 = vel[0].tolist()
        w, x, y, z = q[0].tolist()
        p, q_, r = omega[0].tolist()
        hh = 0.5 * h
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9 = deriv(w, x, y, z, p, q_, r)
        s0, s1, s2 = v0 + hh * a0, v1 + hh * a1, v2 + hh * a2
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9 = deriv(w + hh * a3, x + hh * a4, y + hh * a5, z + hh * a6,
                                                       p + hh * a7, q_ + hh * a8, r + hh * a9)
        t0, t1, t2 = v0 + hh * b0, v1 + hh * b1, v2 + hh * b2
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = deriv(w + hh * b3, x + hh * b4, y + hh * b5, z + hh * b6,
                                                       p + hh * b7, q_ + hh * b8, r + hh * b9)
        u0, u1, u2 = v0 + h * c0, v1 + h * c1, v2 + h * c2
        d0, d1, d2, d3, d4, d5, d6, d7, d8, d9 = deriv(w + h * c3, x + h * c4, y + h * c5, z + h * c6,
                                                       p + h * c7, q_ + h * c8, r + h * c9)
        h6 = h / 6.0
        px, py, pz = pos[0].tolist()
        pos_new = np.array([[px + h6 * (v0 + 2.0 * (s0 + t0) + u0),
                             py + h6 * (v1 + 2.0 * (s1 + t1) + u1),
                             pz + h6 * (v2 + 2.0 * (s2 + t2) + u2)]])
        vel_new = np.array([[v0 + h6 * (a0 + 2.0 * (b0 + c0) + d0), v1 + h6 * (a1 + 2.0 * (b1 + c1) + d1),
                             v2 + h6 * (a2 + 2.0 * (b2 + c2) + d2)]])
        w = w + h6 * (a3 + 2.0 * (b3 + c3) + d3)
        x = x + h6 * (a4 + 2.0 * (b4 + c4) + d4)
        y = y + h6 * (a5 + 2.0 * (b5 + c5) + d5)
        z = z + h6 * (a6 + 2.0 * (b6 + c6) + d6)
        omega_new = np.array([[p + h6 * (a7 + 2.0 * (b7 + c7) + d7), q_ + h6 * (a8 + 2.0 * (b8 + c8) + d8),
                               r + h6 * (a9 + 2.0 * (b9 + c9) + d9)]])
        inv_n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        return pos_new, vel_new, np.array([[w * inv_n, x * inv_n, y * inv_n, z * inv_n]]), omega_new

    def _scaled(self, hh: float):
        if self._scaled_for != hh:
            self._scaled_cache = (self.KF * hh, self.K0 * hh)
            self._scaled_for = hh
        return self._scaled_cache

    def _step_gemm(self, pos, vel, q, omega, force_frd_n, force_ned_n, moment_frd_nm, inv_mass_kg, h):
        B = q.shape[0]
        f3 = (force_frd_n * inv_mass_kg)[:, None, :]
        c = np.concatenate([force_ned_n * inv_mass_kg + GRAVITY_NED, np.zeros((B, 4)),
                            moment_frd_nm @ self.I_inv.T], axis=1)
        Kb, iu, ju = self._Kb_sym, self._iu, self._ju
        f0, f1, f2 = f3[:, 0, 0:1], f3[:, 0, 1:2], f3[:, 0, 2:3]

        def deriv(y):
            u = y[:, 3:10]
            d = (u[:, iu] * u[:, ju]) @ Kb  # (B, 19): [0 (acc slot), q_dot, omega_dot, R_flat]
            d[:, 0:3] = d[:, 10:19:3] * f0 + d[:, 11:19:3] * f1 + d[:, 12:19:3] * f2  # R f_b
            return d[:, :10] + c

        y1 = np.concatenate([vel, q, omega], axis=1)
        k1 = deriv(y1)
        y2 = y1 + (0.5 * h) * k1
        k2 = deriv(y2)
        y3 = y1 + (0.5 * h) * k2
        k3 = deriv(y3)
        y4 = y1 + h * k3
        k4 = deriv(y4)
        y = y1 + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        pos_new = pos + (h / 6.0) * (y1 + 2.0 * (y2 + y3) + y4)[:, 0:3]
        qn = y[:, 3:7]
        qn /= np.sqrt((qn * qn).sum(axis=1, keepdims=True))
        return pos_new, y[:, 0:3], qn, y[:, 7:10]


def ground_contact(pos, vel, q, omega, ground_down_m: np.ndarray, friction: float = 0.5):
    """Resolve contact with flat ground at NED down = ``ground_down_m`` (B,) for the centre of mass (landing gear
    height included in it). Vehicles below it are put back on it, lose downward velocity (no tunnelling), and
    while resting are levelled with yaw kept and horizontal velocity damped by ``friction`` per step.
    Returns the in-contact mask (B,). Arrays are modified in place."""
    contact = pos[:, 2] >= ground_down_m - 1e-9
    if contact.shape[0] == 1:  # one vehicle: the same operations on Python floats
        if contact[0]:
            _ground_contact_one(pos, vel, q, omega, float(ground_down_m[0]), friction)
        return contact
    if not contact.any():
        return contact
    idx = np.flatnonzero(contact)
    pos[idx, 2] = ground_down_m[idx]
    vel[idx, 2] = np.minimum(vel[idx, 2], 0.0)
    vel[idx, :2] *= 1.0 - friction
    # level the vehicle, keeping yaw: q = [cos(psi/2), 0, 0, sin(psi/2)]
    qi = q[idx]
    yaw = np.arctan2(2 * (qi[:, 0] * qi[:, 3] + qi[:, 1] * qi[:, 2]), 1 - 2 * (qi[:, 2] ** 2 + qi[:, 3] ** 2))
    q[idx] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    omega[idx, :2] = 0.0
    omega[idx, 2] *= 1.0 - friction
    return contact


def _ground_contact_one(pos, vel, q, omega, ground_down_m: float, friction: float) -> None:
    pos[0, 2] = ground_down_m
    v = vel[0].tolist()
    keep = 1.0 - friction
    vel[0] = (v[0] * keep, v[1] * keep, min(v[2], 0.0))
    w, x, y, z = q[0].tolist()
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y ** 2 + z ** 2))
    q[0] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    omega[0] = (0.0, 0.0, float(omega[0, 2]) * keep)
