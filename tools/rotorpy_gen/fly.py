"""Fly one RotorPy flight: mission reference -> RotorPy SE3 controller (+ position integrator) -> PX4-style command
chain (thrust-linear demand -> THR_MDL_FAC ESC command -> rotor speed) -> RotorPy dynamics with effects.

The trace (``fly``) is in PX4 frames and numbering: NED world, FRD body, q_wxyz, motors in CA_ROTORn order.
Control and physics run at ``rate_hz`` (default 250 Hz, PX4's logged output rate; RK4 over RotorPy's state
derivative: the fastest closed-loop pole, about -51 rad/s, is 0.2 of the step's stability limit).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from tools.rotorpy_gen.effects import effect_from_config
from tools.rotorpy_gen.missions import build_reference, random_mission
from tools.rotorpy_gen.plant import (BatteryModel, EffectMultirotor, cheeseman_bennett_ratio, rotation_xyzw,
                                     rotor_power_w, se3_control)
from tools.rotorpy_gen.vehicle import (
    F_FLU2FRD, NominalVehicle, enu_to_ned, flu_to_frd, inverse_thrust_curve, normalised_setpoint_scale,
    px4_rotor_order, q_wxyz_ned_frd_from_rotorpy, thrust_curve,
)

KI_POS = np.array([1.5, 1.5, 3.0])  # 1/s^3, position-error integral gain added to RotorPy's SE3 PD (like PX4's
INTEGRAL_LIMIT = np.array([1.0, 1.0, 1.0])  # velocity-loop integrator); m s, anti-windup clamp per axis


@dataclass(frozen=True)
class FlightConfig:
    name: str
    seed: int = 0
    duration_s: float = 60.0  # target length of a random mission (ignored with an explicit mission)
    mission: tuple | None = None  # list of segment dicts (missions.py); None: random_mission(seed)
    effects: tuple = ()  # effect configs (FlightEffect.to_config dicts)
    vehicle: dict = field(default_factory=dict)  # NominalVehicle keyword arguments
    rate_hz: float = 250.0
    rates: str = "high"  # logging profile: "high" (250 Hz outputs) or "default" (PX4's default logger profile)
    noise_scale: float = 1.0
    low_hover_m: float | None = None  # random mission's low hover height (missions.random_mission); None: 0.25 m

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mission"] = None if self.mission is None else list(self.mission)
        d["effects"] = list(self.effects)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "FlightConfig":
        d = dict(d)
        d["mission"] = None if d.get("mission") is None else tuple(d["mission"])
        d["effects"] = tuple(d.get("effects", ()))
        return cls(**d)


def _yaw_quat_xyzw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def fly(cfg: FlightConfig) -> tuple[dict, dict]:
    """(trace, truth) of one flight. The trace holds arrays at the control rate in PX4 frames/numbering."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from scipy.spatial.transform import Rotation

    np.random.seed(cfg.seed % (2 ** 32))  # RotorPy's Dryden gusts draw from numpy's global generator
    rng = np.random.default_rng([cfg.seed, 7])
    nominal = NominalVehicle(**cfg.vehicle)
    qp = nominal.rotorpy_params()
    px4 = nominal.px4_params()
    order = px4_rotor_order(qp)
    n = len(order)
    effects = [effect_from_config(e) for e in cfg.effects]
    mission = list(cfg.mission) if cfg.mission is not None else random_mission(rng, cfg.duration_s, cfg.low_hover_m)
    dt = 1.0 / cfg.rate_hz
    ref = build_reference(mission, dt)
    N = len(ref["t_s"])

    aero_names = {"rotor_drag", "frame_drag", "translational_lift", "blade_flapping"}
    qp_true = dict(qp)
    for e in effects:  # RotorPy's own aerodynamic coefficients (always on: schedules of these are not supported)
        if e.name == "rotor_drag":
            qp_true.update(k_d=e.params["c"], k_z=e.params["c_z"])
        elif e.name == "frame_drag":
            qp_true.update(c_Dx=e.params["c"], c_Dy=e.params["c"], c_Dz=e.params["c"])
        elif e.name == "translational_lift":
            qp_true["k_h"] = e.params["k_h"]
        elif e.name == "blade_flapping":
            qp_true["k_flap"] = e.params["k_flap"]
    for e in effects:
        if e.name in aero_names and (e.start_s > 0 or e.end_s is not None):
            raise ValueError(f"{e.name}: RotorPy's aerodynamic terms are on for the whole flight (no schedule)")
    x0 = ref["pos_enu"][0]
    hover_w = math.sqrt(qp["mass"] * 9.81 / (n * qp["k_eta"]))
    state = {"x": x0.copy(), "v": np.zeros(3), "q": _yaw_quat_xyzw(ref["yaw"][0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(n, hover_w)}
    vehicle = EffectMultirotor(qp_true, nominal.kdv_n_per_mps, nominal.kdw_nm_per_radps, initial_state=state,
                               control_abstraction="cmd_motor_speeds", enable_ground=True,
                               aero=any(e.name in aero_names for e in effects))  # all-zero aero terms: skipped
    ctrl = SE3Control(qp)  # the controller knows only the nominal vehicle
    t_max = nominal.max_thrust_n(qp)
    a_fac = nominal.thr_mdl_fac
    sp_scale = normalised_setpoint_scale(px4)
    R_rad = nominal.rotor_radius_m
    v_ref = nominal.n_cells * nominal.v_charged_cell_v

    by = {e.name: e for e in effects}
    weak = [e for e in effects if e.name == "motor_weak"]
    wind_e, batt_e, ge_e = by.get("wind"), by.get("battery_sag"), by.get("ground_effect")
    wind_model = None
    if wind_e is not None:
        from rotorpy.wind.dryden_winds import DrydenGust

        p = wind_e.params
        h = math.radians(p["heading_deg"])
        mean_enu = np.array([p["speed"] * math.sin(h), p["speed"] * math.cos(h), -p["down"]])
        sig = np.full(3, p["gust_sigma"])
        wind_model = DrydenGust(dt=dt, avg_wind=mean_enu, sig_wind=sig, altitude=p["gust_altitude_m"])
    battery = None
    if batt_e is not None:
        p = batt_e.params
        battery = BatteryModel(nominal.n_cells, p["r_cell_ohm"], p["capacity_mah"], p["soc0"], v_ref)
    delay_e = by.get("actuator_delay")
    delay_steps = int(round(delay_e.params["delay_s"] / dt)) if delay_e else 0
    esc_buffer = [None] * (delay_steps + 1)

    out = {k: np.zeros((N, m)) for k, m in (("pos_ned", 3), ("vel_ned", 3), ("acc_ned", 3), ("q_wxyz", 4),
                                            ("omega_frd", 3), ("omega_dot_frd", 3), ("specific_force_frd", 3),
                                            ("thrust_sp", 3), ("torque_sp", 3), ("motor_demand", n),
                                            ("esc_cmd", n), ("rotor_speed", n), ("wind_ned", 3))}
    out["voltage"] = np.zeros(N)
    out["current"] = np.zeros(N)
    out["landed"] = np.zeros(N, dtype=bool)
    integ = np.zeros(3)
    eff_power = 0.5 if batt_e is None else batt_e.params["efficiency"]
    for k in range(N):
        t = k * dt
        # --- schedules -> wrapper parameters
        tf = np.ones(n)
        qf = np.ones(n)
        for e in weak:
            if e.active(t):
                j = order[e.params["motor"] - 1]
                tf[j] *= e.params["eta"]
                qf[j] *= e.params["eta"]
        e = by.get("thrust_scale")
        if e is not None and e.active(t):
            tf *= 1.0 + e.params["eps"]
            qf *= 1.0 + e.params["eps"]
        if battery is not None and batt_e.active(t):
            kb = (battery.voltage / v_ref) ** batt_e.params["exponent"]
            tf *= kb
            qf *= kb
        if ge_e is not None and ge_e.active(t):
            Rm = rotation_xyzw(state["q"])
            hub_z = state["x"][2] + nominal.gear_height_m + (Rm @ vehicle.rotor_geometry.T)[2]
            tf *= cheeseman_bennett_ratio(hub_z, R_rad, ge_e.params["z_min_over_r"])
        vehicle.thrust_factor, vehicle.torque_factor = tf, qf
        e = by.get("com_offset")
        c = np.array([e.params["x"], e.params["y"], e.params["z"]]) if e is not None and e.active(t) else np.zeros(3)
        vehicle.set_com_offset_flu(F_FLU2FRD @ c)
        mass = qp["mass"]
        e = by.get("payload_drop")
        if e is not None and e.active(t) and (e.params["drop_s"] is None or t < e.params["drop_s"]):
            mass += e.params["mass_kg"]
        if mass != vehicle.mass:
            vehicle.set_mass(mass)
        e = by.get("motor_lag")
        vehicle.tau_m = e.params["tau_s"] if e is not None and e.active(t) else qp["tau_m"]
        state["wind"] = wind_model.update(t, state["x"]) if (wind_model is not None and wind_e.active(t)) else np.zeros(3)

        # --- controller (nominal knowledge), PX4-style command chain
        flat = {"x": ref["pos_enu"][k], "x_dot": ref["vel_enu"][k], "x_ddot": ref["acc_enu"][k] - KI_POS * integ,
                "yaw": ref["yaw"][k], "yaw_dot": ref["yaw_rate"][k]}
        airborne_ref = ref["pos_enu"][k][2] > 0.05
        if airborne_ref:
            integ = np.clip(integ + (state["x"] - ref["pos_enu"][k]) * dt, -INTEGRAL_LIMIT, INTEGRAL_LIMIT)
        w_cmd, cmd_thrust, cmd_moment = se3_control(ctrl, state, flat)
        u_rp = np.clip(np.sign(w_cmd) * qp["k_eta"] * w_cmd ** 2 / t_max, 0.0, 1.0)  # thrust-linear demand
        x_rp = inverse_thrust_curve(u_rp, a_fac)  # ESC command after THR_MDL_FAC (actuator_outputs)
        esc_buffer.append(x_rp)
        x_applied = esc_buffer.pop(0)
        if x_applied is None:
            x_applied = x_rp
        w_target = np.sqrt(t_max * thrust_curve(x_applied, a_fac) / qp["k_eta"])

        # --- step; record the state at t and its derivative at t (RK4's first stage)
        prev = state
        state, s_dot = vehicle.rk4_step(prev, w_target, dt)
        if not np.all(np.isfinite(state["x"])):
            raise RuntimeError(f"{cfg.name}: the RotorPy flight diverged at t = {t:.2f} s")
        state_now, state = state, prev
        out["pos_ned"][k] = enu_to_ned(state["x"])
        out["vel_ned"][k] = enu_to_ned(state["v"])
        out["acc_ned"][k] = enu_to_ned(s_dot[3:6])
        out["q_wxyz"][k] = state["q"]  # RotorPy x-y-z-w, converted after the loop
        out["omega_frd"][k] = flu_to_frd(state["w"])
        out["omega_dot_frd"][k] = flu_to_frd(s_dot[10:13])
        wrench_frd = np.array([cmd_thrust, cmd_moment[0], -cmd_moment[1], -cmd_moment[2]])  # FLU -> FRD
        s_norm = sp_scale * wrench_frd
        out["thrust_sp"][k] = [0.0, 0.0, -s_norm[0]]
        out["torque_sp"][k] = s_norm[1:]
        out["motor_demand"][k] = u_rp[order]
        out["esc_cmd"][k] = x_rp[order]
        out["rotor_speed"][k] = state["rotor_speeds"][order]
        out["wind_ned"][k] = enu_to_ned(state["wind"])
        thrusts = tf * qp["k_eta"] * state["rotor_speeds"] ** 2
        power = rotor_power_w(thrusts, R_rad, eff_power)
        if battery is not None:
            battery.step(power, dt)
            out["voltage"][k] = battery.voltage
            out["current"][k] = battery.current
        else:
            out["voltage"][k] = v_ref
            out["current"][k] = power / v_ref
        out["landed"][k] = state["x"][2] < 0.01 and not airborne_ref
        state = state_now
    R_all = Rotation.from_quat(out["q_wxyz"]).as_matrix()  # FLU -> ENU
    acc_enu = np.stack([out["acc_ned"][:, 1], out["acc_ned"][:, 0], -out["acc_ned"][:, 2]], axis=1)
    out["specific_force_frd"] = flu_to_frd(np.einsum("nji,nj->ni", R_all, acc_enu + np.array([0.0, 0.0, vehicle.g])))
    out["q_wxyz"] = q_wxyz_ned_frd_from_rotorpy(out["q_wxyz"])
    # tilt = angle between body z and world z (cos = R[2, 2]); > 45 deg means the flight went out of control
    tilt_deg = float(np.degrees(np.arccos(np.clip(R_all[:, 2, 2], -1.0, 1.0))).max())
    out["t_s"] = ref["t_s"].copy()
    out["ref_pos_ned"] = enu_to_ned(ref["pos_enu"])
    truth = {
        "simulator": "rotorpy", "generator": "tools.rotorpy_gen", "flight": cfg.name, "seed": int(cfg.seed),
        "vehicle": {"preset": nominal.preset, "mass_kg": float(qp["mass"]), "rotor_count": n,
                    "rotor_radius_m": R_rad, "gear_height_m": nominal.gear_height_m, "max_thrust_n": t_max, "thr_mdl_fac": a_fac,
                    "kdv_n_per_mps": nominal.kdv_n_per_mps, "kdw_nm_per_radps": nominal.kdw_nm_per_radps,
                    "rotor_order_px4_from_rotorpy": [int(i) for i in order]},
        "physics": {"rate_hz": cfg.rate_hz, "integrator": "rk4", "gravity_mps2": vehicle.g},
        "max_tilt_deg": tilt_deg, "rates_profile": cfg.rates, "noise_scale": cfg.noise_scale, "mission": mission,
        "effects": [e.to_truth(n) for e in effects],
        "labels": sorted({e.name for e in effects}) or ["none"],
        "motor_numbering": "motor = PX4 Motor N (1-based), rotor_index = CA_ROTORn (0-based)",
    }
    return out, truth
