"""The desired wrench u = [F_z, M_x, M_y, M_z] two ways: from kinematics (paper eq. 5, eq. 3) and from setpoints.

F_z is the collective thrust along the thrust axis (-z of FRD, "up"), N; M are body FRD moments, N m.
"""

from __future__ import annotations

import numpy as np

from px4mix.errors import ConfigError
from px4mix.frames import GRAVITY_MPS2, R_frd2ned_from_quat
from px4mix.vehicle import VehicleDescription

E_DOWN_NED = np.array([0.0, 0.0, 1.0])


def kinematic_thrust_n(acc_ned_mps2: np.ndarray, q_wxyz: np.ndarray, mass_kg: float,
                       vel_ned_mps: np.ndarray | None = None, drag_n_per_mps: float = 0.0) -> np.ndarray:
    """Eq. 5: F_z = (m r_ddot + m g z_W) . z_B with z_W, z_B up. In NED: F_z = m (a - g e_down) . up_B.

    With a linear drag force -k v (SIH_KDV, world frame) the rotors also carry it: F_z = (m (a - g e_down) + k v) . up_B.
    """
    up_b_ned = -R_frd2ned_from_quat(q_wxyz)[..., :, 2]
    f = mass_kg * (acc_ned_mps2 - GRAVITY_MPS2 * E_DOWN_NED)
    if drag_n_per_mps and vel_ned_mps is not None:
        f = f + drag_n_per_mps * vel_ned_mps
    return np.einsum("ij,ij->i", f, up_b_ned)


def specific_force_thrust_n(specific_force_frd_mps2: np.ndarray, mass_kg: float) -> np.ndarray:
    """F_z from the accelerometer: the non-gravitational force along -z_FRD, F_z = -m f_z (same physics as eq. 5)."""
    return -mass_kg * specific_force_frd_mps2[:, 2]


def kinematic_moment_nm(omega_frd_radps: np.ndarray, omega_dot_frd_radps2: np.ndarray, inertia_kgm2: np.ndarray,
                        drag_nm_per_radps: float = 0.0):
    """Eq. 3 solved for M: M = I w_dot + w x (I w) (+ k_w w against a linear angular drag -k_w w, SIH_KDW)."""
    I = np.asarray(inertia_kgm2, dtype=float)
    Iw = omega_frd_radps @ I.T
    m = omega_dot_frd_radps2 @ I.T + np.cross(omega_frd_radps, Iw)
    return m + drag_nm_per_radps * omega_frd_radps if drag_nm_per_radps else m


def kinematic_wrench(
    acc_ned_mps2: np.ndarray,
    q_wxyz: np.ndarray,
    omega_frd_radps: np.ndarray,
    omega_dot_frd_radps2: np.ndarray,
    vehicle: VehicleDescription,
    vel_ned_mps: np.ndarray | None = None,
    drag: bool = False,
) -> np.ndarray:
    """(N, 4) [F_z N, M_x, M_y, M_z N m] from kinematics with the vehicle's mass and inertia.

    ``drag``: add back the linear drag the rotors had to overcome (SIH_KDV on ``vel_ned_mps``, SIH_KDW on the body
    rates), each only where it describes real drag (VehicleDescription.drag_stated)."""
    kdv = vehicle.drag_linear_n_per_mps if drag and vehicle.drag_stated("SIH_KDV") else 0.0
    kdw = vehicle.drag_angular_nm_per_radps if drag and vehicle.drag_stated("SIH_KDW") else 0.0
    fz = kinematic_thrust_n(acc_ned_mps2, q_wxyz, vehicle.mass_kg, vel_ned_mps, kdv)
    m = kinematic_moment_nm(omega_frd_radps, omega_dot_frd_radps2, vehicle.inertia_matrix, kdw)
    return np.column_stack([fz, m])


def si_setpoint_wrench(wrench_setpoint_frd: np.ndarray) -> np.ndarray:
    """[F_z up, M_x, M_y, M_z] from the canonical SI ``wrench_setpoint_frd`` (fz along +z FRD, down)."""
    w = np.asarray(wrench_setpoint_frd, dtype=float)
    return np.column_stack([-w[:, 0], w[:, 1:4]])


def effectiveness_matrix(vehicle: VehicleDescription) -> np.ndarray:
    """PX4 effectiveness E (6, n): rows [Mx, My, Mz, Fx, Fy, Fz] per unit actuator command, with CA_ROTORn_CT."""
    ct = np.array([r.ct for r in vehicle.rotors])
    p = vehicle.rotor_positions_frd_m
    a = vehicle.rotor_axes_frd
    moment = np.cross(p, a) - vehicle.km_m[:, None] * a
    return np.vstack([(moment * ct[:, None]).T, (a * ct[:, None]).T])


def px4_normalised_mix(vehicle: VehicleDescription) -> np.ndarray:
    """PX4's normalised allocation (n, 6) from [torque_sp xyz, thrust_sp xyz] to actuator_motors.

    After ControlAllocationPseudoInverse::updateControlAllocationMatrixScale (PX4 >= 1.14): pinv(E), roll and
    pitch columns share the scale max(sqrt(|col|^2 / (nz/2))), yaw is scaled by its column max, each thrust
    axis by the mean |entry| of the non-zero entries (so a collective of 1 gives a mean motor command of 1).
    """
    mix = np.linalg.pinv(effectiveness_matrix(vehicle))
    scale = np.ones(6)
    rp = []
    for j in (0, 1):
        nz = int(np.sum(np.abs(mix[:, j]) > 1e-3))
        rp.append(np.sqrt(np.sum(mix[:, j] ** 2) / (nz / 2.0)) if nz else 1.0)
    scale[0] = scale[1] = max(rp)
    scale[2] = float(np.max(mix[:, 2])) if np.max(mix[:, 2]) > 1e-9 else 1.0
    for j in (5, 4, 3):
        col = np.abs(mix[:, j])
        nz = int(np.sum(col > 1e-9))
        scale[j] = float(col.sum() / nz) if nz else scale[5]
    return mix / scale[None, :]


def setpoint_wrench(thrust_sp: np.ndarray, torque_sp: np.ndarray, vehicle: VehicleDescription) -> np.ndarray:
    """SI wrench the autopilot asked for: setpoints -> PX4 normalised mix -> per-rotor thrust ct*control -> wrench.

    This is what the thrust-linear ``actuator_motors`` demand means in newtons under the vehicle's CA_ROTORn_CT.
    Logged setpoints already include PX4's battery scaling when MC_BAT_SCALE_EN is set.
    """
    thrust_sp = np.atleast_2d(np.asarray(thrust_sp, dtype=float))
    torque_sp = np.atleast_2d(np.asarray(torque_sp, dtype=float))
    if thrust_sp.shape[1] != 3 or torque_sp.shape[1] != 3:
        raise ConfigError("setpoint_wrench: thrust and torque setpoints must be (N, 3)")
    control = np.column_stack([torque_sp, thrust_sp]) @ px4_normalised_mix(vehicle).T  # (N, n)
    ct = np.array([r.ct for r in vehicle.rotors])
    return (control * ct[None, :]) @ vehicle.wrench_matrix().T
