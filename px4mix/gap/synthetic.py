"""A small open-loop generator of logs with injected effects of known magnitude (one, or a list of
``(name, params)`` for several at once; ``start`` / ``drop_s`` make a motor fault or a payload drop
mid-flight), for unit tests of the residual, regressor and selection machinery. States are smooth random
trajectories (kinematically consistent: rates from the attitude, position from the velocity); measured specific
force and angular acceleration come from the nominal equations plus the effect (formulas from px4mix.sim.effects)
plus white sensor noise. It is not a
flight simulator: the acceptance runs on px4mix.sim (tools/gap_benchmark.py).
"""

from __future__ import annotations

import numpy as np

from px4mix.filters import first_order_lag
from px4mix.flightlog import FlightLog, FlightSegments, LogMetadata, Signal, SignalName
from px4mix.frames import euler_from_quat, quat_conjugate, quat_from_euler, quat_multiply
from px4mix.gap.nominal import interval_average, nominal_from_vehicle
from px4mix.sim.effects import (blade_flapping_moment, frame_drag_force, ground_effect_cheeseman_bennett, ground_effect_sanchez_cuevas,
                                rotor_geometry_for_ground_effect, translational_lift)
from px4mix.vehicle import VehicleDescription, preset

OMEGA_MAX_RADPS = 1000.0


def _smooth(rng, n, dt, tc_s, scale, k=1):
    """Three cascaded first-order filters of white noise (smooth to the 2nd derivative), unit-variance scaled."""
    m = int(10 * tc_s / dt)  # burn-in: the filters start at rest, not at a white-noise sample
    y = rng.standard_normal((n + m, k))
    y[0] = 0.0
    for _ in range(3):
        y = first_order_lag(y, dt, tc_s)
    y = y[m:]
    return scale * y / max(float(np.std(y)), 1e-12)


def _effect_list(effect, params) -> list[tuple[str, dict]]:
    if effect is None:
        return []
    if isinstance(effect, str):
        return [(effect, dict(params or {}))]
    return [(e, dict(q or {})) for e, q in effect]


def synthetic_flight(effect: str | list | None = None, params: dict | None = None, *, vehicle: VehicleDescription | None = None,
                     duration_s: float = 90.0, rate_hz: float = 200.0, seed: int = 0, accel_noise: float = 0.05,
                     gyro_noise: float = 0.003, fast_excitation: bool = True,
                     logged_voltage_v: tuple[float, float] | None = None) -> FlightLog:
    """``logged_voltage_v`` (start, end): the logged battery voltage drains linearly between them while the
    thrust does not follow it (PX4's voltage compensation at work); without battery_sag only."""
    v = vehicle or preset("sih_quadx")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    t = np.arange(n) * dt
    # height: alternate low and high hovers with smooth transitions
    R = v.rotor_radius_m
    levels = np.array([0.12, 2.5, 0.25, 4.0, 0.4, 3.0, 1.0, 5.0])
    seg = np.minimum((t / (duration_s / len(levels))).astype(int), len(levels) - 1)
    height = first_order_lag(levels[seg][:, None], dt, 1.5)[:, 0]
    vel_h = _smooth(rng, n, dt, 3.0, 3.0, 2)
    vel = np.column_stack([vel_h, -np.gradient(height, dt)])
    pos = np.cumsum(vel, axis=0) * dt
    pos[:, 2] = -height
    euler = np.column_stack([_smooth(rng, n, dt, 0.4, 0.12, 2), np.cumsum(_smooth(rng, n, dt, 2.0, 0.3))[:, None] * dt])
    q = quat_from_euler(euler)
    qd = np.gradient(q, dt, axis=0)
    w = 2 * quat_multiply(quat_conjugate(q), qd)[:, 1:]
    w[:, 2] += 0.0
    model = nominal_from_vehicle(v, "synthetic")
    hover = float(np.sqrt(v.hover_thrust_per_rotor_n() / v.max_thrust_n)) if v.thr_mdl_fac > 0.5 else \
        v.hover_thrust_per_rotor_n() / v.max_thrust_n
    # collective excitation (slow + fast, so lag and delay are observable) and small differential commands, as
    # a closed loop that balances the moments would produce
    fast = _smooth(rng, n, dt, 0.03, 0.03) if fast_excitation else 0.0
    u = np.clip(hover + _smooth(rng, n, dt, 0.3, 0.06) + fast + _smooth(rng, n, dt, 0.1, 0.006, v.rotor_count),
                0.02, 1.0)
    volt = np.full(n, v.battery.v_full_v) if logged_voltage_v is None else np.linspace(*logged_voltage_v, n)
    effs = _effect_list(effect, params)
    names = [e for e, _ in effs]
    P = {e: dict(q) for e, q in effs}
    rel_cmd = u
    if "actuator_delay" in P:
        d = int(round(P["actuator_delay"].get("delay_s", 0.03) / dt))
        rel_cmd = np.vstack([np.repeat(u[:1], d, axis=0), u[:-d]]) if d else u
    tau = P["motor_lag"].get("tau_s", model.motor_tau_s) if "motor_lag" in P else model.motor_tau_s
    ta = v.max_thrust_n * first_order_lag(model.rel_thrust(rel_cmd), dt, tau)
    if "battery_sag" in P:
        ocv = np.linspace(4.2, 3.75, n) * v.battery.n_cells
        current = ta.sum(axis=1) * 1.2
        volt = ocv - current * v.battery.r_internal_ohm * P["battery_sag"].get("r_scale", 4.0)
        ta = ta * (volt / v.battery.v_full_v)[:, None]
    T = ta.copy()
    if "thrust_scale" in P:  # "start" (s): the thrust changes then (a thrust loss mid-flight)
        pp = P["thrust_scale"]
        T *= np.where(t >= pp.get("start", 0.0), 1.0 + pp.get("eps", -0.08), 1.0)[:, None]
    if "motor_weak" in P:  # PX4's 1-based Motor N; "start" (s): the efficiency drops then (a fault mid-flight)
        pp = P["motor_weak"]
        T[:, pp.get("motor", 3) - 1] *= np.where(t >= pp.get("start", 0.0), pp.get("eta", 0.8), 1.0)
    if "ground_effect" in P:
        if P["ground_effect"].get("model", "sanchez_cuevas") == "cheeseman_bennett":
            ratio = ground_effect_cheeseman_bennett(height, R)
        else:
            d_m, b_m = rotor_geometry_for_ground_effect(v.rotor_positions_frd_m)
            ratio = ground_effect_sanchez_cuevas(height, R, d_m, b_m)
        T *= ratio[:, None]
    Rm = np.einsum("nij->nij", _rot(q))
    if "translational_lift" in P:  # every rotor's thrust + k_h |v_perp|^2 (no wind: air velocity = ground velocity)
        vb0 = np.einsum("nji,nj->ni", Rm, vel)
        T = T + translational_lift(vb0[:, :2], P["translational_lift"].get("k_h", 3e-3))[:, None]
    T = interval_average(T)  # measured accelerations are interval means (the recorder's and PX4's semantics)
    ta = interval_average(ta)
    meas = model.predict(T, vel, Rm, w)
    vb = np.einsum("nji,nj->ni", Rm, vel)
    omega = OMEGA_MAX_RADPS * np.sqrt(ta / v.max_thrust_n)
    if "mass_change" in P:  # payload mass_kg carried until drop_s (inf: throughout); moments unchanged
        pp = P["mass_change"]
        m_true = v.mass_kg + np.where(t < pp.get("drop_s", np.inf), pp.get("mass_kg", 0.2), 0.0)
        meas[:, :3] = (meas[:, :3] - np.einsum("nji,nj->ni", Rm, -model.drag_linear_n_per_mps * vel) / v.mass_kg) \
            * (v.mass_kg / m_true)[:, None]
    if "rotor_drag" in P and P["rotor_drag"].get("hub"):  # RotorPy's form: at each hub, on the hub's airspeed
        pp, pos_r, ax = P["rotor_drag"], v.rotor_positions_frd_m, v.rotor_axes_frd
        va = vb[:, None, :] + np.cross(w[:, None, :], pos_r[None])
        axial = np.sum(va * ax[None], axis=2, keepdims=True) * ax[None]
        H = -omega[:, :, None] * (pp.get("c", 1.5e-4) * (va - axial) + pp.get("c_z", 0.0) * axial)
        meas[:, :3] += H.sum(axis=1) / v.mass_kg
        meas[:, 3:] += np.linalg.solve(v.inertia_matrix, np.cross(pos_r[None], H).sum(axis=1).T).T
    elif "rotor_drag" in P:
        vp = vb.copy()
        vp[:, 2] = 0.0
        meas[:, :3] += -P["rotor_drag"].get("c", 1.5e-4) * omega.sum(axis=1)[:, None] * vp / v.mass_kg
    if "frame_drag" in P:
        meas[:, :3] += frame_drag_force(vb, P["frame_drag"].get("c", 0.03)) / v.mass_kg
    wind_ned = np.zeros_like(vel)
    if "wind" in P:
        pp = P["wind"]
        hd = np.radians(pp.get("heading_deg", 60.0))
        wind_ned = pp.get("speed", 4.0) * np.array([np.cos(hd), np.sin(hd), 0.0])
        wind_ned = wind_ned + _smooth(rng, n, dt, 5.0, pp.get("gust_sigma", 0.3), 3)
    if "blade_flapping" in P:  # on the air velocity (with a wind, its gusts move the moment too)
        v_air_b = np.einsum("nji,nj->ni", Rm, vel - wind_ned)
        M = blade_flapping_moment(omega, v_air_b, P["blade_flapping"].get("k_flap", 2e-5), v.rotor_axes_frd.mean(axis=0))
        meas[:, 3:] += np.linalg.solve(v.inertia_matrix, M.T).T
    if "wind" in P:
        f_ned = frame_drag_force(vel - wind_ned, P["wind"].get("drag_c", 0.03))
        meas[:, :3] += np.einsum("nji,nj->ni", Rm, f_ned) / v.mass_kg
    if "com_offset" in P:
        F = T @ v.rotor_axes_frd
        com = np.array([P["com_offset"].get("x", 0.02), P["com_offset"].get("y", 0.0), 0.0])
        meas[:, 3:] += np.linalg.solve(v.inertia_matrix, (-np.cross(com[None, :], F)).T).T
    # measured signals
    f_meas = meas[:, :3] + accel_noise * rng.standard_normal((n, 3))
    wdot_true = meas[:, 3:]
    # body rates integrate the true angular acceleration on top of the kinematic ones so gyro-differencing sees it
    # the rates stay the kinematic ones (consistent with the attitude); the angular acceleration is logged directly
    # with the noise a central difference of gyro noise would have
    w_log = w + gyro_noise * rng.standard_normal((n, 3))
    wdot_log = wdot_true + gyro_noise / dt / np.sqrt(2.0) * rng.standard_normal((n, 3))
    src = "synthetic"
    sig = [Signal.make(SignalName.MOTOR_OUTPUT, t, u, src), Signal.make(SignalName.SPECIFIC_FORCE, t, f_meas, src),
           Signal.make(SignalName.ANGULAR_VELOCITY, t, w_log, src),
           Signal.make(SignalName.ANGULAR_ACCELERATION, t, wdot_log, src), Signal.make(SignalName.ATTITUDE_Q, t, q, src),
           Signal.make(SignalName.VELOCITY_NED, t, vel, src), Signal.make(SignalName.POSITION_NED, t, pos, src),
           Signal.make(SignalName.DISTANCE_TO_GROUND, t, height, src),
           Signal.make(SignalName.BATTERY_VOLTAGE, t, volt + 0.02 * rng.standard_normal(n), src),
           Signal.make(SignalName.EULER, t, euler_from_quat(q), src)]
    meta = LogMetadata(path=f"synthetic:{'+'.join(names) or 'none'}:{seed}", source_format="synthetic", autopilot="px4",
                       vehicle_type="multicopter", rotor_count=v.rotor_count, params=dict(v.params))
    return FlightLog({s.name: s for s in sig}, meta, FlightSegments(armed=[(0.0, t[-1])], in_air=[(0.0, t[-1])],
                                                                   in_air_source="synthetic"))


def _rot(q):
    from px4mix.frames import R_frd2ned_from_quat

    return R_frd2ned_from_quat(q)
