"""Dynamics of one FlightLog on a uniform grid: state arrays for the features and the desired wrench.

The grid runs at the rate of the fastest kinematic signal (capped), so derivatives are taken where the data is
dense; ``px4mix.models.dataset`` then samples these arrays at the target's own timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from px4mix.dynamics.smoothing import Smoother, smooth_derivative
from px4mix.dynamics.wrench import kinematic_wrench, setpoint_wrench, si_setpoint_wrench, specific_force_thrust_n
from px4mix.errors import InsufficientDataError
from px4mix.flightlog import FlightLog, SignalName as S, interpolate_signal
from px4mix.frames import euler_from_quat
from px4mix.mixing import STATE_FIELDS
from px4mix.vehicle import VehicleDescription

REQUIRED = (S.VELOCITY_NED, S.ATTITUDE_Q, S.ANGULAR_VELOCITY)
MAX_GRID_RATE_HZ = 250.0


@dataclass
class DynamicsGrid:
    """State arrays (keys STATE_FIELDS, each (N, k)) and wrenches (N, 4) on a uniform grid ``t_s``."""

    t_s: np.ndarray
    state: dict[str, np.ndarray]
    wrench: dict[str, np.ndarray]  # "kinematic" (lag undone), "kinematic_lagged", "accelerometer", "setpoint"
    rate_hz: float
    notes: list[str] = field(default_factory=list)

    def at(self, t_s: np.ndarray, max_gap_s: float) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Linear interpolation of every array onto ``t_s`` (NaN outside the grid or across NaN gaps)."""
        def interp(v):
            out, _ = interpolate_signal(self.t_s, v, t_s, "linear", max_gap_s)
            return out

        state = {k: interp(v) for k, v in self.state.items()}
        q = state["q_wxyz"]
        state["q_wxyz"] = q / np.linalg.norm(q, axis=1, keepdims=True)
        return state, {k: interp(v) for k, v in self.wrench.items()}


def euler_rates_radps(euler_rad: np.ndarray, omega_frd_radps: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates from body rates (exact kinematics, singular at pitch = +-90 deg)."""
    phi, theta = euler_rad[:, 0], euler_rad[:, 1]
    p, q, r = omega_frd_radps.T
    s, c = np.sin(phi), np.cos(phi)
    return np.column_stack([p + (q * s + r * c) * np.tan(theta), q * c - r * s, (q * s + r * c) / np.cos(theta)])


def undo_motor_lag(u: np.ndarray, a: float) -> np.ndarray:
    """Commanded wrench from the (smoothed) kinematic wrench under a first-order motor lag.

    Rotor thrust follows the command with T[k] = a T[k-1] + (1 - a) T_cmd[k], a = exp(-dt / tau), and the wrench
    is linear in thrust, so u_cmd[k] = (u[k] - a u[k-1]) / (1 - a): the continuous u + tau du/dt, exact for a
    command held over each grid step and logged with the state it produced (the simulator's convention).
    """
    out = np.full_like(u, np.nan)
    out[1:] = (u[1:] - a * u[:-1]) / (1.0 - a)
    return out


def _ground_down_m(log: FlightLog, t_s: np.ndarray, pos_d: np.ndarray) -> tuple[np.ndarray, str]:
    """Ground level (NED down, m) per grid time: the position at each takeoff, held over that in-air interval."""
    finite = np.isfinite(pos_d)
    if not finite.any():
        return np.full_like(pos_d, np.nan), "no position"
    ground = np.full(t_s.shape, np.nanmax(pos_d))
    src = "lowest point of the flight (no takeoff detected)"
    for a, b in log.segments.in_air:
        sel = (t_s >= a) & (t_s <= b)
        near = finite & (t_s >= a - 1.0) & (t_s <= a + 0.5)
        if sel.any() and near.any():
            ground[sel] = np.max(pos_d[near])
            src = "position at takeoff"
    return ground, src


def build_dynamics(
    log: FlightLog,
    vehicle: VehicleDescription,
    smoother: Smoother = Smoother(),
    rate_hz: float | None = None,
    motor_tau_s: float = 0.0,
) -> DynamicsGrid:
    """Resample the kinematic signals onto a uniform grid, differentiate (centred) and compute the wrenches.

    ``motor_tau_s`` > 0 undoes a first-order motor lag (SIH_T_TAU), see ``undo_motor_lag``. Setpoint wrenches
    are left as logged (they are what was commanded).
    """
    missing = [s.value for s in REQUIRED if not log.has(s)]
    if missing:
        raise InsufficientDataError(f"{log.meta.path}: cannot reconstruct the wrench: missing {', '.join(missing)}")
    notes: list[str] = []
    rates = [log[s].rate_hz for s in REQUIRED]
    if min(rates) <= 0:
        raise InsufficientDataError(f"{log.meta.path}: kinematic signals have fewer than 2 samples")
    if rate_hz is None:
        rate_hz = min(max(rates), MAX_GRID_RATE_HZ)
    max_gap_s = max(0.25, 3.0 / min(rates))
    names = list(REQUIRED) + [s for s in (S.POSITION_NED, S.ACCELERATION_NED, S.ANGULAR_ACCELERATION) if log.has(s)]
    t0 = max(log[s].t_s[0] for s in REQUIRED)
    t1 = min(log[s].t_s[-1] for s in REQUIRED)
    if t1 - t0 < 1.0:
        raise InsufficientDataError(f"{log.meta.path}: kinematic signals overlap for only {max(t1 - t0, 0):.2f} s")
    rs = log.resample(names, rate_hz=rate_hz, max_gap_s=max_gap_s, t_range_s=(t0, t1))
    t = rs.t_s
    vel = rs.data[S.VELOCITY_NED]
    q = rs.data[S.ATTITUDE_Q]
    omega = rs.data[S.ANGULAR_VELOCITY]
    if S.ACCELERATION_NED in rs.data:
        acc = smooth_derivative(t, rs.data[S.ACCELERATION_NED], smoother, deriv_max=0)[0]
        notes.append(f"acceleration_ned: logged, centred {smoother.kind.value} smoothing")
    else:
        acc = smooth_derivative(t, vel, smoother)[1]
        notes.append(f"acceleration_ned: centred {smoother.kind.value} derivative of velocity ({smoother.window_s} s)")
    if S.ANGULAR_ACCELERATION in rs.data:
        omega_dot = smooth_derivative(t, rs.data[S.ANGULAR_ACCELERATION], smoother, deriv_max=0)[0]
        notes.append(f"angular_acceleration_frd: logged, centred {smoother.kind.value} smoothing")
    else:
        omega_dot = smooth_derivative(t, omega, smoother)[1]
        notes.append(f"angular_acceleration_frd: centred {smoother.kind.value} derivative of body rates")
    pos = rs.data.get(S.POSITION_NED, np.full_like(vel, np.nan))
    if S.POSITION_NED not in rs.data:
        notes.append("position_ned: not logged (position features are NaN)")
    euler = euler_from_quat(q)
    ground, src = _ground_down_m(log, t, pos[:, 2])
    height = (ground - pos[:, 2])[:, None]
    height_note = f"height_agl_m: ground level from {src}"
    if log.has(S.DISTANCE_TO_GROUND):
        dist, _ = interpolate_signal(log[S.DISTANCE_TO_GROUND].t_s, log[S.DISTANCE_TO_GROUND].values, t, "linear", 1.0)
        cover = float(np.isfinite(dist[:, 0]).mean())
        if cover >= 0.9 or not np.isfinite(height).any():
            height = np.where(np.isfinite(dist), dist, height)
            height_note = f"height_agl_m: distance_to_ground ({100 * cover:.0f} % of samples; rest from position)"
        else:
            height_note += f" (distance_to_ground covers only {100 * cover:.0f} %)"
    notes.append(height_note)
    if log.has(S.BATTERY_VOLTAGE):
        bat = log[S.BATTERY_VOLTAGE]
        volt, _ = interpolate_signal(bat.t_s, bat.values, t, "linear", max(2.0, 3.0 / max(bat.rate_hz, 1e-3)))
    else:
        volt = np.full((t.size, 1), np.nan)
    state = {
        "t_s": t[:, None],
        "position_ned_m": pos,
        "velocity_ned_mps": vel,
        "acceleration_ned_mps2": acc,
        "q_wxyz": q,
        "euler_rad": euler,
        "euler_rate_radps": euler_rates_radps(euler, omega),
        "angular_velocity_frd_radps": omega,
        "angular_acceleration_frd_radps2": omega_dot,
        "height_agl_m": height,
        "battery_voltage_v": volt,
    }
    assert set(state) == set(STATE_FIELDS), "state arrays out of sync with px4mix.mixing.MixerState"
    wrench = {"kinematic": kinematic_wrench(acc, q, omega, omega_dot, vehicle, vel, drag=True)}
    drag = [k for k in ("SIH_KDV", "SIH_KDW") if vehicle.drag_stated(k)]
    if drag:
        notes.append(f"kinematic wrench: logged drag {', '.join(drag)} added back (the rotors carried it)")
    if log.has(S.SPECIFIC_FORCE):
        sf = log[S.SPECIFIC_FORCE]
        f, _ = interpolate_signal(sf.t_s, sf.values, t, "linear", max_gap_s)
        f = smooth_derivative(t, f, smoother, deriv_max=0)[0]
        wrench["accelerometer"] = np.column_stack([specific_force_thrust_n(f, vehicle.mass_kg), wrench["kinematic"][:, 1:]])
    if log.has(S.WRENCH_SETPOINT):
        ws = log[S.WRENCH_SETPOINT]
        gap = max(0.25, 3.0 / max(ws.rate_hz, 1e-3))
        w_v, _ = interpolate_signal(ws.t_s, ws.values, t, "linear", gap)
        wrench["setpoint"] = si_setpoint_wrench(w_v)
        notes.append(f"setpoint wrench: logged SI {S.WRENCH_SETPOINT.value} ({ws.source})")
    elif log.has(S.THRUST_SETPOINT) and log.has(S.TORQUE_SETPOINT):
        th, to = log[S.THRUST_SETPOINT], log[S.TORQUE_SETPOINT]
        gap = max(0.25, 3.0 / max(min(th.rate_hz, to.rate_hz), 1e-3))
        th_v, _ = interpolate_signal(th.t_s, th.values, t, "linear", gap)
        to_v, _ = interpolate_signal(to.t_s, to.values, t, "linear", gap)
        wrench["setpoint"] = setpoint_wrench(th_v, to_v, vehicle)
        ct = "stated" if any(k.startswith("CA_ROTOR") and k.endswith("_CT") for k in vehicle.params) else "default"
        notes.append(f"setpoint wrench: PX4 normalised thrust/torque setpoints through the allocation and the {ct} "
                     "CA_ROTORn_CT")
    wrench["kinematic_lagged"] = wrench["kinematic"]  # as the rotors produced it (the thrust-curve fit lags the command)
    if motor_tau_s > 0:
        a = float(np.exp(-(t[1] - t[0]) / motor_tau_s))
        for key in [k for k in wrench if k not in ("setpoint", "kinematic_lagged")]:
            wrench[key] = undo_motor_lag(wrench[key], a)
        notes.append(f"wrench: motor lag {motor_tau_s * 1000:.0f} ms undone (exact discrete first-order inverse)")
    return DynamicsGrid(t, state, wrench, float(rate_hz), notes)
