"""The simulated vehicle: motors, effects, battery and rigid body for B vehicles, one physics step at a time.

Effect parameters live in per-vehicle arrays that are rebuilt only when a schedule boundary passes, so a step
costs a fixed handful of numpy calls and effects that are off everywhere cost nothing. Per step:
  1. ESC command (after the actuator-delay buffer) -> available thrust T_max rel(x) (V/V_ref)^k, first-order lag
     exp(-dt/tau) (SIH_T_TAU or motor_lag) -> rotor speed omega = omega_max sqrt(T/T_max);
  2. per-rotor thrust x eta (motor_weak) x (1+eps) (thrust_scale) x ground-effect ratio at the rotor's height,
     + translational lift; moments from the vehicle's wrench matrix (p x a - km a), + CoM-offset moment;
  3. rotor drag (body), blade-flapping moment (body) and frame drag (world) on the air-relative velocity
     (wind = mean + Dryden gusts);
  4. RK4 with these held over the step, ground contact; once per controller period the battery (SOC,
     terminal voltage, current).
Aerodynamic terms (2's ground effect and lift, 3) are refreshed once per controller period (4 ms) and held over
the physics sub-steps: they change on the time scale of the vehicle's motion, not of the motors.
"""

from __future__ import annotations

import math

import numpy as np

from px4mix.sim import battery as bat
from px4mix.sim.effects import (Effect, EffectName, GroundEffectModel,
                                ground_effect_cheeseman_bennett, ground_effect_sanchez_cuevas,
                                rotor_geometry_for_ground_effect)
from px4mix.sim.environment import gust_coefficients, mean_wind_ned
from px4mix.sim.motors import electrical_power_k
from px4mix.sim.rigid_body import RigidBody, cross, ground_contact, rotation_flat
from px4mix.sim.scenario import PhysicsConfig
from px4mix.vehicle import VehicleDescription

GE_TABLE_STEP_M, GE_TABLE_TOP_M = 2e-4, 6.0  # m: ground-effect table grid and extent
DEFAULT_BATTERY_EFFICIENCY = 0.5  # used for the current when battery_sag is off (voltage then stays nominal)


class Plant:
    def __init__(self, vehicle: VehicleDescription, effects_per_vehicle: list[list[Effect]], physics: PhysicsConfig,
                 rng: np.random.Generator, yaw0_rad: np.ndarray, north_east0_m: np.ndarray):
        self.v = vehicle
        self.B = B = len(effects_per_vehicle)
        self.n = n = vehicle.rotor_count
        self.dt = 1.0 / physics.rate_hz
        self.aero_dt = 1.0 / physics.controller_rate_hz  # aerodynamic effects are refreshed at this period
        self.phys = physics
        self.rng = rng
        self.effects = effects_per_vehicle
        self.body = RigidBody(vehicle.inertia_matrix)
        self.Bw = vehicle.wrench_matrix()  # (4, n) per-N thrust -> [F_up, M]
        self.Bw_T = self.Bw.T.copy()
        self.axes = vehicle.rotor_axes_frd  # (n, 3)
        self.mean_axis = self.axes.mean(axis=0) / np.linalg.norm(self.axes.mean(axis=0))
        self.P_T = vehicle.rotor_positions_frd_m.T.copy()  # (3, n)
        self.t_max = vehicle.max_thrust_n
        self.t_hover = vehicle.hover_thrust_per_rotor_n()
        self.f = vehicle.thr_mdl_fac
        self.R = vehicle.rotor_radius_m
        self.ge_d, self.ge_b = rotor_geometry_for_ground_effect(vehicle.rotor_positions_frd_m)
        self.v_ref = vehicle.battery.v_full_v
        self._power_k = electrical_power_k(self.R, 1.0)
        self.ground_down = np.full(B, -physics.gear_height_m)
        # state
        self.pos = np.zeros((B, 3))
        self.pos[:, :2] = north_east0_m
        self.pos[:, 2] = self.ground_down
        self.vel = np.zeros((B, 3))
        self.q = np.stack([np.cos(yaw0_rad / 2), 0 * yaw0_rad, 0 * yaw0_rad, np.sin(yaw0_rad / 2)], axis=1)
        self.omega = np.zeros((B, 3))
        self.thrust_avail = np.zeros((B, n))  # lagged T_max rel(x) (V/V_ref)^k, N
        self.thrust = np.zeros((B, n))  # produced, N
        self.rotor_speed = np.zeros((B, n))
        self.gust = np.zeros((B, 3))
        self.acc_ned = np.zeros((B, 3))
        self.specific_force_frd = np.tile([0.0, 0.0, -9.80665], (B, 1))
        self.omega_dot = np.zeros((B, 3))
        self.contact = np.ones(B, dtype=bool)
        self._R_flat = None
        self._vel_prev, self._omega_prev = self.vel, self.omega
        self._gravity = np.array([0.0, 0.0, 9.80665])
        self._zero3 = np.zeros((B, 3))
        self.voltage = np.full(B, self.v_ref)
        self.current = np.zeros(B)
        self.soc = np.ones(B)
        self.ge_ratio = np.ones((B, n))
        self.wind = np.zeros((B, 3))
        self.k = 0
        self.t = 0.0
        self._events = sorted({b for effs in effects_per_vehicle for e in effs
                               for b in (e.schedule.start_s, e.schedule.end_s, getattr(e.params, "drop_s", math.inf))
                               if math.isfinite(b) and b > 0})
        self._delay_buf = None
        self._b_idx = np.arange(B)
        self._wf = np.concatenate([self.Bw_T, self.axes], axis=1)  # thrust -> [F_up, M, body force]
        self._t_cmd = None
        self._near_ground = True
        self._wf_b = None
        self._wf_now = self._wf
        self._k_period_end = 0
        self._k_aero = self._k_aero_prev = 0
        self._sum_lever0 = np.concatenate([np.ones((n, 1)), self.P_T.T], axis=1)
        self._P_perp = np.eye(3) - np.outer(self.mean_axis, self.mean_axis)
        self._mult = self._add = self._f_frd = self._f_ned = self._m_extra = None
        self._configure(0.0, initial=True)

    # --- effect configuration (runs only at schedule boundaries) ---------------------------------------------

    def _activity(self, t: float) -> np.ndarray:
        """(M, 2) for the M effects of all vehicles: active at t, and (payload drops) not yet dropped. A vehicle's
        effect parameters at t depend on nothing else."""
        on = (self._fx_start <= t) & (t < self._fx_end)
        return np.stack([on, self._fx_payload & (t < self._fx_drop)], axis=1)

    def _vehicle_row(self, b: int, t: float) -> dict:
        """Vehicle b's effect parameters at time t (the fields of ``_configure``'s per-vehicle arrays it sets)."""
        v, n = self.v, self.n
        row: dict = {}
        wind_drag = 0.0
        eta = None
        for e in self.effects[b]:
            p = e.params
            if e.name == EffectName.BATTERY_SAG:  # SOC starts from soc0 even before the schedule starts
                row["soc0"] = p.soc0
            if not e.schedule.active(t):
                continue
            if e.name == EffectName.GROUND_EFFECT:
                row["ge_model"] = 1 if p.model == GroundEffectModel.CHEESEMAN_BENNETT else 2
                row["ge_kb"], row["ge_zmin"] = p.k_b, p.z_min_over_r
            elif e.name == EffectName.ROTOR_DRAG:
                row["rd_c"] = p.c
            elif e.name == EffectName.FRAME_DRAG:
                row["fd_c"] = p.c
            elif e.name == EffectName.TRANSLATIONAL_LIFT:
                row["lift"] = p.k_h
            elif e.name == EffectName.BLADE_FLAPPING:
                row["flap"] = p.k_flap
            elif e.name == EffectName.WIND:
                row["wind_on"] = True
                row["wind_mean"] = mean_wind_ned(p.speed, p.heading_deg, p.down)
                row["g_sig"], row["g_len"] = p.gust_sigma, p.gust_length
                wind_drag = p.drag_c
            elif e.name == EffectName.BATTERY_SAG:
                row["bat_on"] = True
                if p.r_cell_ohm >= 0:
                    row["bat_r"] = p.r_cell_ohm * v.battery.n_cells
                if p.capacity_mah > 0:
                    row["bat_cap"] = p.capacity_mah * 3.6
                row["bat_eff"], row["bat_exp"] = p.efficiency, p.exponent
            elif e.name == EffectName.MOTOR_LAG:
                row["tau"] = p.tau_s
            elif e.name == EffectName.MOTOR_WEAK:
                if 1 <= p.motor <= n:  # PX4's 1-based Motor N -> rotor index motor - 1
                    eta = np.ones(n) if eta is None else eta
                    eta[p.motor - 1] *= p.eta
            elif e.name == EffectName.COM_OFFSET:
                row["com"] = (p.x, p.y, p.z)
            elif e.name == EffectName.THRUST_SCALE:
                row["tscale"] = 1.0 + p.eps
            elif e.name == EffectName.ACTUATOR_DELAY:
                row["delay"] = int(round(p.delay_s / self.dt))
            elif e.name == EffectName.PAYLOAD_DROP:
                if t < p.drop_s:
                    row["mass"] = row.get("mass", v.mass_kg) + p.mass_kg
        if eta is not None:
            row["eta"] = eta
        if row.get("wind_on") and row.get("fd_c", 0.0) == 0.0:
            row["fd_c"] = wind_drag
        return row

    def _configure(self, t: float, initial: bool = False) -> None:
        """Per-vehicle effect arrays at time t. A vehicle's row is rebuilt only when what it depends on (which
        of its effects are active) changed since the last call: at a schedule boundary of one vehicle of a
        large batch the others are left as they are."""
        B, n, v = self.B, self.n, self.v
        if initial:
            self._cfg = cfg = {
                "ge_model": np.zeros(B, dtype=int), "ge_kb": np.full(B, 2.0), "ge_zmin": np.full(B, 0.5),
                "rd_c": np.zeros(B), "fd_c": np.zeros(B), "lift": np.zeros(B), "flap": np.zeros(B),
                "wind_mean": np.zeros((B, 3)),
                "g_sig": np.zeros(B), "g_len": np.full(B, 20.0), "wind_on": np.zeros(B, dtype=bool),
                "bat_on": np.zeros(B, dtype=bool), "bat_r": np.full(B, v.battery.r_internal_ohm),
                "bat_cap": np.full(B, v.battery.capacity_mah * 3.6),  # A s
                "bat_eff": np.full(B, DEFAULT_BATTERY_EFFICIENCY), "bat_exp": np.ones(B),
                "tau": np.full(B, v.motor_tau_s), "eta": np.ones((B, n)), "com": np.zeros((B, 3)),
                "tscale": np.ones(B), "delay": np.zeros(B, dtype=int), "mass": np.full(B, v.mass_kg),
                "soc0": np.ones(B)}
            self._cfg_default = {k: a[0].copy() if a.ndim > 1 else a[0] for k, a in cfg.items()}
            flat = [(b, e) for b, effs in enumerate(self.effects) for e in effs]
            self._fx_owner = np.array([b for b, _ in flat], dtype=int)
            self._fx_start = np.array([e.schedule.start_s for _, e in flat], dtype=float)
            self._fx_end = np.array([e.schedule.end_s for _, e in flat], dtype=float)
            self._fx_payload = np.array([e.name == EffectName.PAYLOAD_DROP for _, e in flat], dtype=bool)
            self._fx_drop = np.array([getattr(e.params, "drop_s", math.inf) for _, e in flat], dtype=float)
            activity = self._activity(t)
            changed = range(B)
        else:
            activity = self._activity(t)
            changed = np.unique(self._fx_owner[(activity != self._fx_activity).any(axis=1)]).tolist()
        self._fx_activity = activity
        cfg, default = self._cfg, self._cfg_default
        for b in changed:
            row = self._vehicle_row(b, t)
            for name, arr in cfg.items():
                arr[b] = row.get(name, default[name])
        ge_model, ge_kb, ge_zmin = cfg["ge_model"], cfg["ge_kb"], cfg["ge_zmin"]
        rd_c, fd_c, lift = cfg["rd_c"], cfg["fd_c"], cfg["lift"]
        wind_mean, g_sig, g_len, wind_on = cfg["wind_mean"].copy(), cfg["g_sig"], cfg["g_len"], cfg["wind_on"].copy()
        bat_on, bat_r, bat_cap = cfg["bat_on"].copy(), cfg["bat_r"].copy(), cfg["bat_cap"].copy()
        bat_eff, bat_exp = cfg["bat_eff"].copy(), cfg["bat_exp"].copy()
        tau, eta, com, tscale = cfg["tau"], cfg["eta"], cfg["com"].copy(), cfg["tscale"]
        delay, mass, soc0 = cfg["delay"].copy(), cfg["mass"].copy(), cfg["soc0"]
        self.ge_model, self.ge_kb, self.ge_zmin = ge_model, ge_kb, ge_zmin
        self.any_ge = bool(ge_model.any())
        uniform = self.any_ge and (ge_model == ge_model[0]).all() and (ge_kb == ge_kb[0]).all() and (ge_zmin == ge_zmin[0]).all()
        self._ge_uniform = (int(ge_model[0]), float(ge_kb[0]), float(ge_zmin[0])) if uniform else None
        if self._ge_uniform is not None and self._ge_uniform != getattr(self, "_ge_table_for", None):
            # tabulated on a 0.2 mm grid (interpolation error < 1e-5 of the formula, tested): one np.interp a step
            model, kb, zmin = self._ge_uniform
            z = np.arange(0.0, GE_TABLE_TOP_M, GE_TABLE_STEP_M)
            r = (ground_effect_cheeseman_bennett(z, self.R, zmin) if model == 1 else
                 ground_effect_sanchez_cuevas(z, self.R, self.ge_d, self.ge_b, kb, zmin))
            self._ge_table = (z, r)  # np.interp holds the last value above the table: < 1e-4 from 1 there
            self._ge_table_for = self._ge_uniform
        self.rd_c, self.fd_c, self.lift_k = rd_c[:, None], fd_c[:, None], lift[:, None]
        self.flap_k = cfg["flap"][:, None].copy()
        self.any_flap = bool(self.flap_k.any())
        self._neg_rd_c, self._neg_fd_c = -self.rd_c, -self.fd_c
        self.any_rd, self.any_fd, self.any_lift = bool(rd_c.any()), bool(fd_c.any()), bool(lift.any())
        self.wind_mean, self.wind_on, self.any_wind = wind_mean, wind_on, bool(wind_on.any())
        self._gust_args = (np.linalg.norm(wind_mean, axis=1), g_len, np.where(wind_on, g_sig, 0.0))
        self._gust_cache = {}
        if not self.any_wind:
            self.gust[:] = 0.0
        self.bat_on, self.any_bat = bat_on, bool(bat_on.any())
        self.bat_r, self.bat_cap, self.bat_eff, self.bat_exp = bat_r, bat_cap, bat_eff, bat_exp
        self._all_bat = bool(bat_on.all())
        self._eff = np.where(bat_on, bat_eff, DEFAULT_BATTERY_EFFICIENCY) if self.any_bat else DEFAULT_BATTERY_EFFICIENCY
        self._eff0 = float(np.reshape(self._eff, -1)[0])  # vehicle 0's, for _battery_one every period
        self.alpha = np.exp(-self.dt / np.maximum(tau, 1e-6))[:, None]
        self.eta_total = eta * tscale[:, None]
        self._eta_is_one = bool(np.all(self.eta_total == 1.0))
        self.com, self.any_com = com, bool(com.any())
        self._wf_b = None
        self._wf_now = self._wf
        self._sum_lever, self._sum_lever_b = self._sum_lever0, None
        if self.any_com:  # rotor-drag lever arms p_i - c
            lever_b = np.repeat(self._sum_lever0[None], B, axis=0)
            lever_b[:, :, 1:4] -= com[:, None, :]
            if (com == com[0]).all():
                self._sum_lever = lever_b[0]
            else:
                self._sum_lever_b = lever_b
        if self.any_com:  # moment of rotor i about the shifted CoM: (p_i - c) x T_i a_i = nominal - c x T_i a_i
            wf_b = np.repeat(self._wf[None], B, axis=0)
            wf_b[:, :, 1:4] -= np.cross(com[:, None, :], self.axes[None, :, :])
            if (com == com[0]).all():  # one offset for the batch: a plain (n, 7) matrix
                self._wf_now = wf_b[0]
            else:
                self._wf_b = wf_b
        self.delay, self.any_delay = delay, bool(delay.any())
        self._delay_uniform = int(delay[0]) if (delay == delay[0]).all() else None
        if self.any_delay and (self._delay_buf is None or self._delay_buf.shape[0] <= delay.max()):
            self._delay_buf = np.zeros((int(delay.max()) + 1, self.B, self.n))
        self.mass = mass
        self.inv_mass = (1.0 / mass)[:, None]
        if initial:
            self.soc = soc0.copy()
            self.voltage = np.where(bat_on, self.bat_ocv(), self.v_ref)
        self._vscale = np.where(bat_on, (self.voltage / self.v_ref) ** bat_exp, 1.0)[:, None]

    def bat_ocv(self, soc: np.ndarray | None = None) -> np.ndarray:
        return self.v.battery.n_cells * bat.ocv_cell_v(self.soc if soc is None else soc)

    # --- one physics step ------------------------------------------------------------------------------------

    def step(self, esc_cmd: np.ndarray, gust_noise: np.ndarray | None = None, refresh: bool = True) -> None:
        """Advance by dt with ESC commands (B, n) in [0, 1].

        ``refresh`` re-evaluates the aerodynamic effects (ground effect, drag, lift, gusts from ``gust_noise``,
        (B, 3) standard normal draws); the simulator refreshes once per controller period and holds them over the
        physics sub-steps, while motors and the rigid body advance every step."""
        if refresh and self.k > self._k_period_end:
            # the caller did not close the last period (e.g. a step-wise user stepping with refresh each time):
            # close it here so acceleration, specific force and the battery stay current
            self.end_period((self.k - self._k_period_end) * self.dt)
        while self._events and self.t >= self._events[0] - 1e-12:
            self._events.pop(0)
            self._configure(self.t)
            refresh = True
        dt = self.dt
        if refresh or self._t_cmd is None:  # the ESC command is held over the controller period
            x = esc_cmd
            t_cmd = self.t_max * (self.f * x * x + (1.0 - self.f) * x) if self.f else self.t_max * x
            if self.any_bat:
                t_cmd = t_cmd * self._vscale
            self._t_cmd = t_cmd
        else:
            t_cmd = self._t_cmd
        if self.any_delay:  # the buffer holds per-step thrust commands; the motor sees the one of k - delay
            buf = self._delay_buf
            D = buf.shape[0]
            buf[self.k % D] = t_cmd
            t_cmd = buf[(self.k - self._delay_uniform) % D] if self._delay_uniform is not None else \
                buf[(self.k - self.delay) % D, self._b_idx]
        self.thrust_avail = ta = t_cmd + (self.thrust_avail - t_cmd) * self.alpha
        if refresh:
            self._aero(ta, gust_noise)
        thrust = ta * self._mult if self._mult is not None else ta
        if self._add is not None:
            thrust = thrust + self._add
        self.thrust = thrust
        if self._wf_b is None:
            wf = thrust @ self._wf_now  # (B, 7): F_up, M (3), body force (3)
        else:  # per-vehicle matrix with the CoM-offset lever arms folded in
            wf = (thrust[:, None, :] @ self._wf_b)[:, 0, :]
        fb = wf[:, 4:7]
        if self._f_frd is not None:
            fb = fb + self._f_frd
        moment = wf[:, 1:4]
        if self._m_extra is not None:
            moment = moment + self._m_extra
        fw = self._zero3 if self._f_ned is None else self._f_ned
        self.pos, self.vel, self.q, self.omega = self.body.step(
            self.pos, self.vel, self.q, self.omega, fb, fw, moment, self.inv_mass, dt)
        if refresh:  # a vehicle 0.5 m up cannot reach the ground within one controller period
            self._near_ground = bool((self.pos[:, 2] > self.ground_down - 0.5).any())
        if self._near_ground:
            self.contact = ground_contact(self.pos, self.vel, self.q, self.omega, self.ground_down)
        elif self.contact.any():
            self.contact = np.zeros(self.B, dtype=bool)
        self._R_flat = None
        self.k += 1
        self.t = self.k * dt

    def _aero(self, ta: np.ndarray, gust_noise: np.ndarray | None) -> None:
        """Thrust multipliers/additions and drag forces, held until the next refresh."""
        self._k_aero_prev, self._k_aero = self._k_aero, self.k
        self.rotor_speed = self.phys.max_rotor_speed_radps * np.sqrt(np.maximum(ta, 0.0) * (1.0 / self.t_max))
        R_flat = self.R_flat
        mult = None if self._eta_is_one else self.eta_total
        if self.any_ge:
            h = -self.pos[:, 2:3] - R_flat[:, 6:9] @ self.P_T  # rotor heights above ground (B, n)
            if self._ge_uniform is not None:  # one model and parameter set for the whole batch: no masks
                ratio = np.interp(h, self._ge_table[0], self._ge_table[1])
            else:
                ratio = np.ones_like(h)
                for model in (1, 2):
                    sel = self.ge_model == model
                    if not sel.any():
                        continue
                    zmin = self.ge_zmin[sel][:, None]
                    if model == 1:
                        ratio[sel] = ground_effect_cheeseman_bennett(h[sel], self.R, zmin)
                    else:
                        ratio[sel] = ground_effect_sanchez_cuevas(h[sel], self.R, self.ge_d, self.ge_b,
                                                                  self.ge_kb[sel][:, None], zmin)
            self.ge_ratio = ratio
            mult = ratio if mult is None else mult * ratio
        self._mult, self._add, self._f_frd, self._f_ned, self._m_extra = mult, None, None, None, None
        if not (self.any_rd or self.any_fd or self.any_lift or self.any_flap):
            return
        if self.any_wind:
            if gust_noise is not None:  # exact OU update over the steps since the last refresh
                steps = max(self.k - self._k_aero_prev, 1)
                if steps not in self._gust_cache:
                    a, b = gust_coefficients(*self._gust_args, steps * self.dt)
                    self._gust_cache[steps] = (a[:, None], b[:, None])
                a, b = self._gust_cache[steps]
                self.gust = self.gust * a + b * gust_noise
            self.wind = self.wind_mean + self.gust
            v_air = self.vel - self.wind
        else:
            v_air = self.vel
        # R^T v without its component along the mean rotor axis a: v_perp = (v^T R) (I - a a^T)
        v_perp = ((v_air[:, None, :] @ R_flat.reshape(-1, 3, 3)) @ self._P_perp)[:, 0, :]
        if self.any_lift:
            s = np.minimum(ta * (1.0 / self.t_hover), 1.0)  # no lift from stopped rotors
            self._add = self.lift_k * (v_perp * v_perp).sum(axis=1, keepdims=True) * s
        if self.any_rd:
            # [sum omega_i, sum omega_i (p_i - c)] (B, 4): lever arms about the (possibly offset) centre of mass c
            sl = (self.rotor_speed @ self._sum_lever if self._sum_lever_b is None else
                  (self.rotor_speed[:, None, :] @ self._sum_lever_b)[:, 0, :])
            self._f_frd = self._neg_rd_c * sl[:, 0:1] * v_perp  # rotor_drag_force
            self._m_extra = self._neg_rd_c * cross(sl[:, 1:4], v_perp)  # sum_i (p_i - c) x F_i
        if self.any_flap:  # blade_flapping_moment on the air velocity in body axes (its axial part drops out)
            v_b = (v_air[:, None, :] @ R_flat.reshape(-1, 3, 3))[:, 0, :]
            m = -self.flap_k * self.rotor_speed.sum(axis=1, keepdims=True) * np.cross(v_b, self.mean_axis)
            self._m_extra = m if self._m_extra is None else self._m_extra + m
        if self.any_fd:
            self._f_ned = np.sqrt((v_air * v_air).sum(axis=1, keepdims=True)) * self._neg_fd_c * v_air  # frame_drag_force

    @property
    def R_flat(self) -> np.ndarray:
        if self._R_flat is None:
            self._R_flat = rotation_flat(self.q)
        return self._R_flat

    def end_period(self, period_s: float) -> None:
        """Once per controller period: kinematic acceleration, specific force, angular acceleration (averaged over
        the period), and the battery (electrical power, terminal voltage, current, state of charge)."""
        self._k_period_end = self.k
        inv = 1.0 / period_s
        self.acc_ned = (self.vel - self._vel_prev) * inv
        self.omega_dot = (self.omega - self._omega_prev) * inv
        self._vel_prev, self._omega_prev = self.vel, self.omega
        f_ned = self.acc_ned - self._gravity
        self.specific_force_frd = (f_ned[:, None, :] @ self.R_flat.reshape(-1, 3, 3))[:, 0, :]
        if self.B == 1:
            self._battery_one(period_s)
            return
        t = np.maximum(self.thrust_avail, 0.0)  # electrical_power_w(thrust_avail, R, 1) with its constant cached
        power = (t * np.sqrt(t) * self._power_k).sum(axis=1) / self._eff
        if self.any_bat:  # charge drawn over the period at the previous current, then V and I at the new SOC
            soc = np.maximum(self.soc - self.current * period_s / self.bat_cap, 0.0)
            v_on = bat.terminal_voltage_v(self.bat_ocv(soc), self.bat_r, power)
            vscale = (v_on / self.v_ref) ** self.bat_exp
            if self._all_bat:  # every vehicle has the battery effect: the masks below are all true
                self.soc, self.voltage, self._vscale = soc, v_on, vscale[:, None]
            else:
                self.soc = np.where(self.bat_on, soc, self.soc)
                self.voltage = np.where(self.bat_on, v_on, self.v_ref)
                self._vscale = np.where(self.bat_on, vscale, 1.0)[:, None]
        self.current = power / self.voltage

    def _battery_one(self, period_s: float) -> None:
        """The battery part of ``end_period`` for one vehicle on Python floats (the same formulas: motors.py
        electrical_power_w, battery.py terminal_voltage_v)."""
        k = self._power_k
        power = 0.0
        for t in self.thrust_avail[0].tolist():
            t = max(t, 0.0)
            power += t * math.sqrt(t) * k
        power /= self._eff0
        if self.any_bat:  # the effect is on: B = 1 means every vehicle has it
            soc = max(float(self.soc[0]) - float(self.current[0]) * period_s / float(self.bat_cap[0]), 0.0)
            ocv = self.v.battery.n_cells * float(np.interp(min(max(soc, 0.0), 1.0), bat.OCV_SOC, bat.OCV_CELL_V))
            voltage = 0.5 * (ocv + math.sqrt(max(ocv * ocv - 4.0 * (float(self.bat_r[0]) * power), 0.0)))
            self.soc, self.voltage = np.array([soc]), np.array([voltage])
            self._vscale = np.array([[(voltage / self.v_ref) ** float(self.bat_exp[0])]])
        self.current = np.array([power / float(self.voltage[0])])
