"""Synthetic flight logs with a known thrust curve and controllable unmodelled effects.

Used by the tests and the fitting benchmark so the whole pipeline (dynamics -> dataset -> models) is checked
against known parameters. Kinematics are analytic (sums of sinusoids); the wrench follows from eq. 5 / eq. 3;
per-rotor thrust from ``vehicle.allocation_matrix()``; the ESC command inverts the PX4 thrust curve
f x^2 + (1 - f) x = T / (gain * T_max) (REFERENCE.md section 3), with ``gain`` the product of the effects below.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from px4mix.dynamics.wrench import kinematic_wrench, px4_normalised_mix
from px4mix.flightlog import FlightLog, FlightSegments, LogMetadata, Signal, SignalName as S
from px4mix.frames import quat_from_euler
from px4mix.vehicle import VehicleDescription


@dataclass(frozen=True)
class SyntheticEffects:
    ground_effect: bool = False  # Cheeseman-Bennett T_IGE/T_OGE = 1/(1-(R/4z)^2), z clamped >= 0.5 R
    battery_sag: bool = False  # thrust at fixed command ~ V / V_full (REFERENCE.md section 6)
    axial_inflow_per_mps: float = 0.0  # thrust gain 1 - k V_a (climb reduces thrust), 1/(m/s)
    noise_std: float = 0.0  # white noise on logged kinematics (m/s, rad/s) and on commands (normalised)


@dataclass(frozen=True)
class SyntheticTruth:
    thr_mdl_fac: float
    t_max_n: tuple[float, ...]


@dataclass
class SyntheticFlight:
    log: FlightLog
    truth: SyntheticTruth
    extra: dict = field(default_factory=dict)


def _sines(rng, t, n_terms, f_lo, f_hi):
    """sum_k a_k sin(w_k t + p_k) normalised to unit peak bound, with its first and second derivatives."""
    a = rng.uniform(0.3, 1.0, n_terms)
    a /= a.sum()
    w = 2 * np.pi * rng.uniform(f_lo, f_hi, n_terms)
    p = rng.uniform(0, 2 * np.pi, n_terms)
    arg = np.outer(t, w) + p
    return (np.sin(arg) @ a, (np.cos(arg) * w) @ a, (-np.sin(arg) * w**2) @ a)


def _euler(rng_state, t):
    rng = np.random.default_rng(rng_state)
    out = []
    for amp, lo, hi in ((0.25, 0.1, 1.2), (0.25, 0.1, 1.2), (1.5, 0.02, 0.1)):
        s, ds, _ = _sines(rng, t, 3, lo, hi)
        out.append((amp * s, amp * ds))
    return np.column_stack([o[0] for o in out]), np.column_stack([o[1] for o in out])


def _body_rates(euler, euler_rate):
    phi, theta = euler[:, 0], euler[:, 1]
    dphi, dtheta, dpsi = euler_rate.T
    return np.column_stack([
        dphi - dpsi * np.sin(theta),
        dtheta * np.cos(phi) + dpsi * np.sin(phi) * np.cos(theta),
        -dtheta * np.sin(phi) + dpsi * np.cos(phi) * np.cos(theta),
    ])


def invert_thrust_curve(rel_thrust: np.ndarray, f: float) -> np.ndarray:
    """x with f x^2 + (1-f) x = rel_thrust (PX4 THR_MDL_FAC inversion); linear for f = 0."""
    rel = np.maximum(rel_thrust, 0.0)
    if f < 1e-9:
        return rel
    b = 1.0 - f
    return -b / (2 * f) + np.sqrt(b * b / (4 * f * f) + rel / f)


def synthetic_flight(
    vehicle: VehicleDescription,
    *,
    duration_s: float = 60.0,
    rate_hz: float = 100.0,
    output_rate_hz: float | None = None,
    thr_mdl_fac: float = 0.5,
    t_max_n: tuple[float, ...] | None = None,
    effects: SyntheticEffects = SyntheticEffects(),
    logged_thr_mdl_fac: float = 0.0,
    log_acceleration: bool = False,
    height_range_m: tuple[float, float] = (0.8, 3.0),
    seed: int = 0,
    name: str = "synthetic",
    motor_tau_s: float | None = None,
) -> SyntheticFlight:
    """``motor_tau_s`` (default the vehicle's SIH_T_TAU): thrust lags the command, T[k] = a T[k-1] + (1-a) T_cmd[k]."""
    rng = np.random.default_rng(seed)
    n = vehicle.rotor_count
    t_max = np.asarray(t_max_n if t_max_n is not None else [r.ct for r in vehicle.rotors], dtype=float)
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    # position: north/east wander, height inside height_range_m
    pn, vn, an = (3.0 * v for v in _sines(rng, t, 3, 0.02, 0.3))
    pe, ve, ae = (3.0 * v for v in _sines(rng, t, 3, 0.02, 0.3))
    lo, hi = height_range_m
    s, ds, dds = _sines(rng, t, 3, 0.03, 0.4)
    h, dh, ddh = lo + (hi - lo) * (s + 1) / 2, (hi - lo) * ds / 2, (hi - lo) * dds / 2
    pos = np.column_stack([pn, pe, -h])
    vel = np.column_stack([vn, ve, -dh])
    acc = np.column_stack([an, ae, -ddh])
    state_seed = int(rng.integers(1 << 31))
    euler, euler_rate = _euler(state_seed, t)
    q = quat_from_euler(euler)
    omega = _body_rates(euler, euler_rate)
    eps = 1e-4
    om_p = _body_rates(*_euler(state_seed, t + eps))
    om_m = _body_rates(*_euler(state_seed, t - eps))
    omega_dot = (om_p - om_m) / (2 * eps)
    wrench = kinematic_wrench(acc, q, omega, omega_dot, vehicle)
    thrust_n = wrench @ vehicle.allocation_matrix().T  # (N, n) per-rotor thrust the vehicle needs
    gain = np.ones_like(thrust_n)
    v_full = vehicle.battery.v_full_v
    volt = np.full(t.shape, v_full)
    if effects.ground_effect:
        z = np.maximum(h, 0.5 * vehicle.rotor_radius_m)
        gain *= (1.0 / (1.0 - (vehicle.rotor_radius_m / (4 * z)) ** 2))[:, None]
    if effects.battery_sag:
        # open-circuit voltage falls linearly over the flight; sag with load (current ~ total thrust^1.5)
        v_ocv = v_full - (v_full - vehicle.battery.v_empty_v) * 0.6 * t / max(duration_s, 1e-9) * (0.5 + 0.5 * rng.uniform())
        current_a = 8.0 * (thrust_n.sum(axis=1) / (vehicle.mass_kg * 9.80665)) ** 1.5
        volt = v_ocv - 4 * vehicle.battery.r_internal_ohm * current_a
        gain *= (volt / v_full)[:, None]
    if effects.axial_inflow_per_mps:
        up_ned = -np.stack([2 * (q[:, 1] * q[:, 3] + q[:, 0] * q[:, 2]), 2 * (q[:, 2] * q[:, 3] - q[:, 0] * q[:, 1]),
                            1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)], axis=1)
        v_axial = np.einsum("ij,ij->i", vel, up_ned)
        gain *= (1.0 - effects.axial_inflow_per_mps * v_axial)[:, None]
    tau = vehicle.motor_tau_s if motor_tau_s is None else motor_tau_s
    thrust_cmd = thrust_n.copy()
    if tau > 0:
        a = np.exp(-1.0 / (rate_hz * tau))
        thrust_cmd[1:] = (thrust_n[1:] - a * thrust_n[:-1]) / (1 - a)
    rel = thrust_cmd / (gain * t_max[None, :])
    cmd = invert_thrust_curve(rel, thr_mdl_fac)
    demand = thrust_cmd / np.array([r.ct for r in vehicle.rotors])[None, :]
    ns = effects.noise_std
    if ns:
        vel = vel + rng.normal(0, ns, vel.shape)
        omega = omega + rng.normal(0, ns, omega.shape)
        cmd = cmd + rng.normal(0, ns * 0.05, cmd.shape)
    cmd = np.clip(cmd, 0.0, 1.0)
    src = f"synthetic:{name}"
    sig = [
        Signal.make(S.POSITION_NED, t, pos, src),
        Signal.make(S.VELOCITY_NED, t, vel, src),
        Signal.make(S.ATTITUDE_Q, t, q, src),
        Signal.make(S.ANGULAR_VELOCITY, t, omega, src),
        Signal.make(S.BATTERY_VOLTAGE, t[::10], volt[::10], src),
        Signal.make(S.DISTANCE_TO_GROUND, t, h, src),
    ]
    if log_acceleration:
        sig.append(Signal.make(S.ACCELERATION_NED, t, acc, src))
    step = max(1, int(round(rate_hz / output_rate_hz))) if output_rate_hz else 1
    sig.append(Signal.make(S.MOTOR_OUTPUT, t[::step], cmd[::step], src))
    sig.append(Signal.make(S.MOTOR_DEMAND, t[::step], demand[::step], src))
    sp = np.linalg.lstsq(px4_normalised_mix(vehicle), demand.T, rcond=None)[0].T  # (N, 6) torque xyz, thrust xyz
    sig.append(Signal.make(S.TORQUE_SETPOINT, t, sp[:, :3], src))
    sig.append(Signal.make(S.THRUST_SETPOINT, t, sp[:, 3:], src))
    params = dict(vehicle.params)
    params["THR_MDL_FAC"] = logged_thr_mdl_fac
    meta = LogMetadata(path=f"<{name}>", source_format="synthetic", autopilot="px4", vehicle_type="multicopter",
                       rotor_count=n, params=params)
    log = FlightLog({s_.name: s_ for s_ in sig}, meta, FlightSegments(in_air=[(float(t[0]), float(t[-1]))],
                                                                      in_air_source="inferred"))
    truth = SyntheticTruth(float(thr_mdl_fac), tuple(float(v) for v in t_max))
    return SyntheticFlight(log, truth, {"wrench": wrench, "thrust_n": thrust_n, "gain": gain, "acc": acc,
                                        "omega_dot": omega_dot, "t_s": t, "command": cmd, "thrust_cmd_n": thrust_cmd})
