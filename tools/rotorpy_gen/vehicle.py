"""The nominal vehicle of the RotorPy generator: RotorPy's PX4-SIH quad-X parameters, their PX4 names, frames.

RotorPy works in an ENU world and an FLU body frame (z up, thrust along +z body, quaternions x-y-z-w); PX4 logs NED
and FRD (quaternions w-first). Every conversion between the two lives here:
  v_ned = T v_enu with T = [[0,1,0],[1,0,0],[0,0,-1]];  v_frd = F v_flu with F = diag(1,-1,-1);
  R_frd2ned = T R_flu2enu F;  a moment or rate about FLU axes becomes F m in FRD.
Rotor numbering: PX4's CA_ROTORn order is found by matching each rotor's FRD position (``px4_rotor_order``);
for RotorPy's px4_sihsim preset it is the identity (r1 front-right CCW, r2 rear-left CCW, r3 front-left CW,
r4 rear-right CW, as PX4's quad X). RotorPy's rotor_directions are +1 CW / -1 CCW seen from above.

Thrust curve (PX4 THR_MDL_FAC = a): the ESC command x in [0, 1] gives a steady rotor speed w with
k_eta w^2 = T_max (a x^2 + (1 - a) x); PX4's thrust-linear demand u (actuator_motors) relates to x by
u = a x^2 + (1 - a) x. The nominal model is exactly what the logged parameters say: linear drag SIH_KDV (world,
on the air-relative velocity) and angular damping SIH_KDW are applied by the generator's wrapper; RotorPy's own
aerodynamic coefficients (c_D*, k_d, k_z, k_h, k_flap) are zero unless an effect turns them on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

T_ENU2NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
F_FLU2FRD = np.diag([1.0, -1.0, -1.0])
G_ROTORPY_MPS2 = 9.81  # RotorPy's gravity constant (Multirotor.g); PX4 uses 9.80665 (0.03 % apart)


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    v = np.asarray(v_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    return enu_to_ned(v_ned)  # the swap-and-negate is its own inverse


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    v = np.asarray(v_flu, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd


def q_wxyz_ned_frd_from_rotorpy(q_xyzw_enu_flu: np.ndarray) -> np.ndarray:
    """RotorPy attitude quaternions (..., 4) [x, y, z, w] (FLU -> ENU) -> PX4's q_wxyz (FRD -> NED), w >= 0."""
    from scipy.spatial.transform import Rotation

    q = np.atleast_2d(np.asarray(q_xyzw_enu_flu, dtype=float))
    R = Rotation.from_quat(q).as_matrix()
    R_ned = np.einsum("ij,njk,kl->nil", T_ENU2NED, R, F_FLU2FRD)
    xyzw = Rotation.from_matrix(R_ned).as_quat()
    out = np.concatenate([xyzw[:, 3:4], xyzw[:, :3]], axis=1)
    out[out[:, 0] < 0] *= -1.0
    return out.reshape(np.shape(q_xyzw_enu_flu))


def thrust_curve(x, thr_mdl_fac: float) -> np.ndarray:
    """rel_thrust = a x^2 + (1 - a) x for an ESC command x (clipped to [0, 1])."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return thr_mdl_fac * x * x + (1.0 - thr_mdl_fac) * x


def inverse_thrust_curve(u, thr_mdl_fac: float) -> np.ndarray:
    """ESC command x with thrust_curve(x) = u (u clipped to [0, 1]); solves a x^2 + (1 - a) x - u = 0."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    a = float(thr_mdl_fac)
    if a < 1e-9:
        return u
    b = 1.0 - a
    return (-b + np.sqrt(b * b + 4.0 * a * u)) / (2.0 * a)


@dataclass(frozen=True)
class NominalVehicle:
    """What the log's parameters describe. Defaults: RotorPy's px4_sihsim_quadx preset (PX4 SIH quad X)."""

    preset: str = "px4_sihsim_quadx"
    thr_mdl_fac: float = 0.3  # 1, THR_MDL_FAC of the ESC/motor chain this generator simulates
    kdv_n_per_mps: float = 0.1  # N/(m/s), SIH_KDV linear drag (PX4 SIH default)
    kdw_nm_per_radps: float = 0.005  # N m/(rad/s), SIH_KDW angular damping
    rotor_radius_m: float = 0.1  # m, not a PX4 parameter (ground effect, battery power); truth sidecar only
    n_cells: int = 4  # BAT1_N_CELLS
    v_charged_cell_v: float = 4.05  # BAT1_V_CHARGED
    v_empty_cell_v: float = 3.6  # BAT1_V_EMPTY
    r_internal_cell_ohm: float = 0.005  # BAT1_R_INTERNAL
    capacity_mah: float = 5000.0  # BAT1_CAPACITY
    overrides: dict = field(default_factory=dict)  # RotorPy quad_params entries replacing the preset's

    def rotorpy_params(self) -> dict:
        """RotorPy quad_params with every aerodynamic coefficient zeroed (effects turn them on)."""
        if self.preset == "px4_sihsim_quadx":
            from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params
        elif self.preset == "hummingbird":
            from rotorpy.vehicles.hummingbird_params import quad_params
        else:
            raise ValueError(f"unknown RotorPy vehicle preset '{self.preset}' (px4_sihsim_quadx, hummingbird)")
        p = {k: (dict(v) if isinstance(v, dict) else np.array(v, copy=True) if isinstance(v, np.ndarray) else v)
             for k, v in quad_params.items()}
        p.update({"c_Dx": 0.0, "c_Dy": 0.0, "c_Dz": 0.0, "k_d": 0.0, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
                  "motor_noise_std": 0.0, "rotor_speed_min": 0.0})
        p.update(self.overrides)
        return p

    def max_thrust_n(self, p: dict | None = None) -> float:
        p = p or self.rotorpy_params()
        return float(p["k_eta"] * p["rotor_speed_max"] ** 2)

    def px4_params(self) -> dict[str, float]:
        """The PX4 parameters of the nominal vehicle (SIH_*, CA_ROTORn_*, THR_MDL_FAC, BAT1_*, MPC_THR_HOVER)."""
        p = self.rotorpy_params()
        t_max = self.max_thrust_n(p)
        q_max = float(p["k_m"] * p["rotor_speed_max"] ** 2)
        km = float(p["k_m"] / p["k_eta"])
        pos_frd, spin = rotors_px4_order(p)
        n = len(spin)
        out = {
            "SIH_MASS": float(p["mass"]), "SIH_IXX": float(p["Ixx"]), "SIH_IYY": float(p["Iyy"]),
            "SIH_IZZ": float(p["Izz"]),
            # products of inertia: FLU -> FRD flips the sign of Ixy and Ixz (y and z axes reversed), keeps Iyz
            "SIH_IXY": -float(p["Ixy"]), "SIH_IXZ": -float(p["Ixz"]), "SIH_IYZ": float(p["Iyz"]),
            "SIH_T_MAX": t_max, "SIH_Q_MAX": q_max, "SIH_T_TAU": float(p["tau_m"]),
            "SIH_L_ROLL": float(np.mean(np.abs(pos_frd[:, 1]))), "SIH_L_PITCH": float(np.mean(np.abs(pos_frd[:, 0]))),
            "SIH_KDV": self.kdv_n_per_mps, "SIH_KDW": self.kdw_nm_per_radps,
            "THR_MDL_FAC": self.thr_mdl_fac,
            "MPC_THR_HOVER": float(p["mass"] * G_ROTORPY_MPS2 / (n * t_max)),
            "CA_ROTOR_COUNT": n, "CA_AIRFRAME": 0, "MC_AIRMODE": 0, "MC_BAT_SCALE_EN": 0,
            "BAT1_N_CELLS": self.n_cells, "BAT1_V_CHARGED": self.v_charged_cell_v, "BAT1_V_EMPTY": self.v_empty_cell_v,
            "BAT1_R_INTERNAL": self.r_internal_cell_ohm, "BAT1_CAPACITY": self.capacity_mah,
            "SYS_HITL": 2,  # PX4: 2 = SIH; the SIH_* values describe the simulated physics
        }
        for i in range(n):
            out.update({f"CA_ROTOR{i}_PX": float(pos_frd[i, 0]), f"CA_ROTOR{i}_PY": float(pos_frd[i, 1]),
                        f"CA_ROTOR{i}_PZ": float(pos_frd[i, 2]), f"CA_ROTOR{i}_AX": 0.0, f"CA_ROTOR{i}_AY": 0.0,
                        f"CA_ROTOR{i}_AZ": -1.0, f"CA_ROTOR{i}_CT": t_max,
                        f"CA_ROTOR{i}_KM": km * (1.0 if spin[i] < 0 else -1.0)})  # PX4: KM > 0 for a CCW rotor
        return out


def rotors_px4_order(p: dict) -> tuple[np.ndarray, np.ndarray]:
    """(positions FRD (n, 3) in PX4 CA_ROTORn order, RotorPy spin signs in that order)."""
    order = px4_rotor_order(p)
    pos = np.array([p["rotor_pos"][k] for k in p["rotor_pos"]], dtype=float)
    return flu_to_frd(pos)[order], np.asarray(p["rotor_directions"], dtype=float)[order]


def px4_rotor_order(p: dict) -> np.ndarray:
    """Index array ``order`` with PX4 rotor i = RotorPy rotor order[i] (quad X: FR CCW, RL CCW, FL CW, RR CW).

    RotorPy arrays (rotor speeds, in ``rotor_pos`` key order) become PX4 order by ``x[..., order]``."""
    pos = flu_to_frd(np.array([p["rotor_pos"][k] for k in p["rotor_pos"]], dtype=float))
    spin = np.asarray(p["rotor_directions"], dtype=float)
    if len(spin) != 4:
        raise ValueError(f"only quad X vehicles are mapped to PX4 order, got {len(spin)} rotors")
    # PX4 quad X (CA_AIRFRAME 0): quadrant signs (x, y) and spin (-1 CCW) of rotors 1..4
    want = [((1, 1), -1), ((-1, -1), -1), ((1, -1), 1), ((-1, 1), 1)]
    order = []
    for (sx, sy), s in want:
        hits = [j for j in range(4) if np.sign(pos[j, 0]) == sx and np.sign(pos[j, 1]) == sy]
        if len(hits) != 1 or spin[hits[0]] != s:
            raise ValueError(f"RotorPy rotor layout is not a PX4 quad X (no unique rotor at x{sx:+d} y{sy:+d} "
                             f"spinning {'CCW' if s < 0 else 'CW'})")
        order.append(hits[0])
    return np.array(order)


def normalised_setpoint_scale(px4: dict[str, float]) -> np.ndarray:
    """PX4's allocator normalisation (ControlAllocationPseudoInverse::normalizeControlAllocationMatrix): the
    factors s (4,) with normalised setpoints [thrust_up, roll, pitch, yaw] = s * [F_up N, M_x, M_y, M_z N m] (FRD).

    Effectiveness E (4, n) per unit command: thrust row CT, moment rows CT (p x a) - CT KM a with a = (0, 0, -1).
    mix = pinv(E); roll/pitch: the larger of |col| / sqrt(nnz / 2); yaw: max(col); thrust: mean |col| over nonzeros.
    """
    n = int(px4["CA_ROTOR_COUNT"])
    E = np.zeros((4, n))
    for i in range(n):
        p = np.array([px4[f"CA_ROTOR{i}_P{c}"] for c in "XYZ"])
        a = np.array([px4[f"CA_ROTOR{i}_A{c}"] for c in "XYZ"])
        ct, km = px4[f"CA_ROTOR{i}_CT"], px4[f"CA_ROTOR{i}_KM"]
        E[0, i] = -ct * a[2]
        E[1:, i] = ct * np.cross(p, a) - ct * km * a
    mix = np.linalg.pinv(E)
    s = np.ones(4)
    rp = []
    for j in (1, 2):
        nnz = max(int(np.sum(np.abs(mix[:, j]) > 1e-3)), 1)
        rp.append(np.sqrt(np.sum(mix[:, j] ** 2) / (nnz / 2.0)))
    s[1] = s[2] = max(rp)
    s[3] = float(np.max(mix[:, 3]))
    nz = np.abs(mix[:, 0]) > 1e-9
    s[0] = float(np.sum(np.abs(mix[:, 0])) / max(int(nz.sum()), 1))
    return s
