"""The thin wrapper around RotorPy's Multirotor: nominal SIH drag terms and the effects RotorPy cannot express.

RotorPy computes the rigid body, rotor thrust k_eta w^2, reaction torque k_m w^2, its aerodynamics and the ground
contact (``Multirotor._s_dot_fn`` / ``compute_body_wrench``); this subclass adds on top of its body wrench
  - the nominal linear drag F = -SIH_KDV (v - wind) and angular damping M = -SIH_KDW w (PX4 SIH's terms),
  - per-rotor thrust factors (motor_weak eta, thrust_scale 1 + eps, battery (V/V_ref)^k, ground effect) as an
    extra force (f_i - 1) k_eta w_i^2 along the rotor axis at the rotor, and reaction-torque factors likewise,
and changes its parameters for CoM offset (rotor lever arms p_i - c, in FLU), mass (payload) and tau_m (motor lag).
All arrays here are in RotorPy's rotor order and frames (ENU world, FLU body).
"""

from __future__ import annotations

import numpy as np
from rotorpy.vehicles.multirotor import Multirotor, quat_dot


def rotation_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (body -> world) of a unit quaternion [x, y, z, w] (scipy's convention)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class EffectMultirotor(Multirotor):
    def __init__(self, quad_params: dict, kdv: float, kdw: float, **kw):
        super().__init__(quad_params, **kw)
        self.kdv = float(kdv)
        self.kdw = float(kdw)
        n = self.num_rotors
        self.thrust_factor = np.ones(n)
        self.torque_factor = np.ones(n)
        self.nominal_geometry = self.rotor_geometry.copy()
        self.nominal_mass = self.mass

    def set_com_offset_flu(self, c_flu: np.ndarray) -> None:
        self.rotor_geometry = self.nominal_geometry - np.asarray(c_flu, dtype=float)[None, :]

    def set_mass(self, mass_kg: float) -> None:
        self.mass = float(mass_kg)
        self.weight = np.array([0.0, 0.0, -self.mass * self.g])

    def compute_body_wrench(self, body_rates, rotor_speeds, body_airspeed_vector):
        F, M = super().compute_body_wrench(body_rates, rotor_speeds, body_airspeed_vector)
        F = F - self.kdv * body_airspeed_vector
        M = M - self.kdw * np.asarray(body_rates)
        w2 = rotor_speeds ** 2
        dT = (self.thrust_factor - 1.0) * self.k_eta * w2  # (n,) extra thrust along +z body
        if np.any(dT):
            F = F + np.array([0.0, 0.0, dT.sum()])
            # moment of a force (0, 0, dT) at r: r x F = (r_y dT, -r_x dT, 0)
            r = self.rotor_geometry
            M = M + np.array([np.dot(r[:, 1], dT), -np.dot(r[:, 0], dT), 0.0])
        dQ = (self.torque_factor - 1.0) * self.k_m * w2
        if np.any(dQ):
            M = M + np.array([0.0, 0.0, np.dot(self.rotor_dir, dQ)])
        return F, M

    def _s_dot_fn(self, t, s, cmd_rotor_speeds):
        """RotorPy's Multirotor._s_dot_fn (3.0.0) line for line, except that the rotation matrix comes from
        ``rotation_xyzw`` instead of scipy's Rotation (4x faster per call; same matrix to 1e-16)."""
        state = Multirotor._unpack_state(s)
        rotor_speeds = state["rotor_speeds"]
        R = rotation_xyzw(state["q"])
        rotor_accel = (1 / self.tau_m) * (cmd_rotor_speeds - rotor_speeds)
        x_dot = state["v"]
        q_dot = quat_dot(state["q"], state["w"])
        body_airspeed_vector = R.T @ (state["v"] - state["wind"])
        FtotB, MtotB = self.compute_body_wrench(state["w"], rotor_speeds, body_airspeed_vector)
        Ftot = R @ FtotB
        if self._enable_ground and self._on_ground(state):
            total_force_no_ground = self.weight + Ftot
            if total_force_no_ground[2] < 0:
                Ftot = Ftot + np.array([0, 0, -total_force_no_ground[2]])
        v_dot = (self.weight + Ftot) / self.mass
        w = state["w"]
        Jw = self.inertia @ w
        w_dot = self.inv_inertia @ (MtotB - np.array([w[1] * Jw[2] - w[2] * Jw[1], w[2] * Jw[0] - w[0] * Jw[2],
                                                       w[0] * Jw[1] - w[1] * Jw[0]]))
        s_dot = np.zeros((16 + self.num_rotors,))
        s_dot[0:3] = x_dot
        s_dot[3:6] = v_dot
        s_dot[6:10] = q_dot
        s_dot[10:13] = w_dot
        s_dot[16:] = rotor_accel
        return s_dot

    def rk4_step(self, state: dict, cmd_rotor_speeds: np.ndarray, dt: float) -> tuple[dict, np.ndarray]:
        """One classical RK4 step of RotorPy's state derivative with the command held (fixed step instead of
        RotorPy's adaptive solve_ivp, for speed), quaternion renormalised, RotorPy's ground handling after.
        Returns (new state, state derivative at the start of the step)."""
        cmd = np.clip(cmd_rotor_speeds, self.rotor_speed_min, self.rotor_speed_max)
        s = Multirotor._pack_state(state)
        k1 = self._s_dot_fn(0.0, s, cmd)
        k2 = self._s_dot_fn(0.0, s + 0.5 * dt * k1, cmd)
        k3 = self._s_dot_fn(0.0, s + 0.5 * dt * k2, cmd)
        k4 = self._s_dot_fn(0.0, s + dt * k3, cmd)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out = Multirotor._unpack_state(s)
        out["q"] = out["q"] / np.linalg.norm(out["q"])
        out["rotor_speeds"] = np.clip(out["rotor_speeds"], self.rotor_speed_min, self.rotor_speed_max)
        if self._enable_ground and self._on_ground(out):
            out = self._handle_vehicle_on_ground(out)
        return out, k1


def cheeseman_bennett_ratio(height_m: np.ndarray, rotor_radius_m: float, z_min_over_r: float = 0.5) -> np.ndarray:
    """T_IGE / T_OGE = 1 / (1 - (R / 4 z)^2) per rotor height z (Cheeseman & Bennett 1955), z >= z_min R."""
    z = np.maximum(np.asarray(height_m, dtype=float), z_min_over_r * rotor_radius_m)
    return 1.0 / (1.0 - (rotor_radius_m / (4.0 * z)) ** 2)


# Battery: LiPo resting voltage per cell vs state of charge (typical published table), own copy for this tool
_SOC = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
_OCV = np.array([3.30, 3.68, 3.74, 3.77, 3.80, 3.83, 3.87, 3.93, 3.99, 4.08, 4.20])


class BatteryModel:
    """n-cell pack: V = n OCV(SOC) - n R I, I = P / V (P = motor electrical power), SOC -= I dt / capacity."""

    def __init__(self, n_cells: int, r_cell_ohm: float, capacity_mah: float, soc0: float, v_ref: float):
        self.n, self.r, self.cap_as = n_cells, r_cell_ohm, capacity_mah * 3.6
        self.soc = soc0
        self.v_ref = v_ref
        self.voltage = n_cells * float(np.interp(soc0, _SOC, _OCV))
        self.current = 0.0

    def step(self, power_w: float, dt: float) -> None:
        voc = self.n * float(np.interp(self.soc, _SOC, _OCV))
        r = self.n * self.r
        disc = max(voc * voc - 4 * r * power_w, 0.0)
        self.voltage = 0.5 * (voc + np.sqrt(disc))
        self.current = power_w / max(self.voltage, 1e-3)
        self.soc = max(self.soc - self.current * dt / self.cap_as, 0.0)


def rotor_power_w(thrust_n: np.ndarray, rotor_radius_m: float, efficiency: float) -> float:
    """Momentum-theory electrical power sum T^1.5 / sqrt(2 rho A) / efficiency (rho 1.225 kg/m^3)."""
    area = np.pi * rotor_radius_m ** 2
    t = np.maximum(thrust_n, 0.0)
    return float(np.sum(t * np.sqrt(t)) / (np.sqrt(2 * 1.225 * area) * efficiency))
