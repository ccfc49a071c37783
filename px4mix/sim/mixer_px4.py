"""PX4 control allocation (>= 1.14) as a ``px4mix.mixing.Mixer``: the simulator's baseline mixer.

Pipeline (REFERENCE.md section 3; PX4 ControlAllocationPseudoInverse / ControlAllocationSequentialDesaturation):
1. effectiveness E (4, n) from CA_ROTORn_*: thrust row ct (-a_z), moment rows ct (p x a) - ct km a;
2. mix = pinv(E), columns normalised: roll and pitch share sqrt(|col|^2 / (nnz/2)) (the larger), yaw by its max,
   thrust by the mean |col| so a collective of 1 gives a mean motor command of 1;
3. normalised setpoints s = scale * wrench (this is what vehicle_thrust/torque_setpoint carry), motor demand
   u = mix_n s, sequential desaturation per MC_AIRMODE (0: thrust reduce-only, roll, pitch, then yaw with 15 %
   headroom; 1: thrust both ways, then yaw; 2: all axes mixed, thrust, then yaw), clipped to [0, 1];
4. THR_MDL_FAC linearisation in the output driver: x = -b/(2a) + sqrt(b^2/(4a^2) + u/a) (the sqrt baseline).
Column order here is [thrust_up, roll, pitch, yaw] like the wrench [F_z, M_x, M_y, M_z].
"""

from __future__ import annotations

import numpy as np

from px4mix.mixing import MixerState
from px4mix.sim.motors import linearize_thrust
from px4mix.vehicle import VehicleDescription

MINIMUM_YAW_MARGIN = 0.15  # PX4 ControlAllocationSequentialDesaturation.hpp


def effectiveness_matrix(vehicle: VehicleDescription) -> np.ndarray:
    """E (4, n): [thrust_up N, M_x, M_y, M_z N m] for unit normalised motor commands, from CA_ROTORn_CT."""
    ct = np.array([r.ct for r in vehicle.rotors])
    return vehicle.wrench_matrix() * ct[None, :]


def normalised_mix(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mix_n (n, 4), scale (4,)): mix_n = pinv(E) / scale column-wise, as PX4 normalises it."""
    mix = np.linalg.pinv(E)
    scale = np.ones(4)
    nnz = [max(int(np.sum(np.abs(mix[:, j]) > 1e-3)), 1) for j in (1, 2)]
    rp = [np.sqrt(np.sum(mix[:, j] ** 2) / (k / 2.0)) for j, k in zip((1, 2), nnz)]
    scale[1] = scale[2] = max(rp)
    scale[3] = max(float(np.max(mix[:, 3])), 1e-9)
    nz = np.abs(mix[:, 0]) > 1e-9
    scale[0] = float(np.sum(np.abs(mix[:, 0])) / max(int(nz.sum()), 1))
    mix_n = mix / scale[None, :]
    mix_n[np.abs(mix_n) < 1e-3] = 0.0
    return mix_n, scale


def _gain(vec: np.ndarray, sp: np.ndarray, hi: float) -> np.ndarray:
    """PX4 computeDesaturationGain per vehicle: k_min + k_max over actuators outside [0, hi]."""
    vec = np.broadcast_to(vec, sp.shape)
    ok = np.abs(vec) > 1e-7
    safe = np.where(ok, vec, 1.0)
    k = np.where(ok & (sp < 0.0), -sp / safe, 0.0) + np.where(ok & (sp > hi), (hi - sp) / safe, 0.0)
    return np.minimum(k.min(axis=-1), 0.0) + np.maximum(k.max(axis=-1), 0.0)


def _desaturate(sp: np.ndarray, vec: np.ndarray, hi: float = 1.0, reduce_only: bool = False) -> np.ndarray:
    if sp.min() >= 0.0 and sp.max() <= hi:  # nothing saturated: every gain is zero
        return sp
    for factor in (1.0, 0.5):  # PX4 repeats with half the gain in case the first pass did not fully desaturate
        g = factor * _gain(vec, sp, hi)
        if reduce_only:
            g = np.minimum(g, 0.0)
        sp = sp + g[:, None] * vec
    return sp


class Px4Mixer:
    """PX4's allocator + output linearisation for one vehicle description; vectorised ``mix_batch`` for B."""

    def __init__(self, vehicle: VehicleDescription, airmode: int | None = None, thr_mdl_fac: float | None = None):
        self.vehicle = vehicle
        self.n_motors = vehicle.rotor_count
        self.airmode = int(vehicle.airmode if airmode is None else airmode)
        self.thr_mdl_fac = float(vehicle.thr_mdl_fac if thr_mdl_fac is None else thr_mdl_fac)
        self.name = f"px4_airmode{self.airmode}"
        self.E = effectiveness_matrix(vehicle)
        self.mix_n, self.scale = normalised_mix(self.E)
        self.last_demand: np.ndarray | None = None

    def reset(self) -> None:
        self.last_demand = None

    def normalise(self, wrench_sp: np.ndarray) -> np.ndarray:
        """Normalised setpoints [thrust_up, roll, pitch, yaw] PX4's allocator receives for physical wrenches."""
        return np.asarray(wrench_sp, dtype=float) * self.scale

    def allocate(self, wrench_sp: np.ndarray) -> np.ndarray:
        """Thrust-linear motor demand u (B, n) in [0, 1] (actuator_motors) for wrenches (B, 4)."""
        s = self.normalise(np.atleast_2d(wrench_sp))
        col = self.mix_n
        full = s @ col.T
        # nothing saturates: every desaturation step is a no-op (one vehicle: min/max on Python floats)
        vals = full[0].tolist() if full.shape[0] == 1 else None
        if (min(vals) >= 0.0 and max(vals) <= 1.0) if vals is not None else (full.min() >= 0.0 and full.max() <= 1.0):
            return full
        t_vec, r_vec, p_vec, y_vec = col[:, 0], col[:, 1], col[:, 2], col[:, 3]
        if self.airmode == 2:
            sp = s @ col.T
            sp = _desaturate(sp, t_vec)
            sp = _desaturate(sp, y_vec)
        else:
            sp = s[:, :3] @ col[:, :3].T
            if self.airmode == 1:
                sp = _desaturate(sp, t_vec)
            else:
                sp = _desaturate(sp, t_vec, reduce_only=True)
                sp = _desaturate(sp, r_vec)
                sp = _desaturate(sp, p_vec)
            sp = sp + s[:, 3:4] * y_vec  # mixYaw
            sp = _desaturate(sp, y_vec, hi=1.0 + MINIMUM_YAW_MARGIN)
            sp = _desaturate(sp, t_vec, reduce_only=True)
        return np.clip(sp, 0.0, 1.0)

    def mix_batch(self, wrench_sp: np.ndarray, states=None) -> np.ndarray:
        u = self.allocate(wrench_sp)
        self.last_demand = u
        return linearize_thrust(u, self.thr_mdl_fac)

    def mix(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        return self.mix_batch(np.asarray(wrench_sp, dtype=float)[None, :])[0]
