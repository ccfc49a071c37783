"""The simulation loop: mission setpoints -> PX4-like controller -> mixer slot -> plant, for 1 or B vehicles.

``simulate`` flies one vehicle and returns its trace, a FlightLog (logging rates, sensor noise) and the truth dict;
``simulate_batch`` flies B vehicles of one scenario at once (per-vehicle effects and seeds), vectorised: vehicle b
of a batch follows exactly the trajectory it would follow alone with the same seed.
The physics runs at ``physics.rate_hz`` (RK4), the controller and mixer at ``physics.controller_rate_hz``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from px4mix.errors import ConfigError
from px4mix.mixing import Mixer, MixerState
from px4mix.sim.controller import CascadeController, ControllerGains
from px4mix.sim.effects import Effect, EffectName, check_effect_list
from px4mix.sim.mixer_px4 import Px4Mixer
from px4mix.sim.motors import thrust_curve
from px4mix.sim.plant import Plant
from px4mix.sim.scenario import MissionTrack, Scenario, compile_mission

log = logging.getLogger(__name__)

LANDED_AFTER_S = 0.3  # s of ground contact before the land detector reports landed (PX4 ~0.3-1 s)
DISARM_AFTER_S = 1.0  # s landed in a land segment before auto-disarm
GUST_BLOCK = 256  # control steps of gust noise drawn at once

# name -> columns (None: one per motor); every array in a trace is (N, B, k) or (N, B) for scalars
TRACE_FIELDS: dict[str, int | None] = {
    "pos_ned_m": 3, "vel_ned_mps": 3, "acc_ned_mps2": 3, "q_wxyz": 4, "omega_frd_radps": 3,
    "omega_dot_frd_radps2": 3, "specific_force_frd_mps2": 3, "wrench_sp": 4, "setpoint_norm": 4,
    "esc_cmd": None, "motor_demand": None, "thrust_n": None, "rotor_speed_radps": None, "ge_ratio": None,
    "voltage_v": 0, "current_a": 0, "soc": 0, "contact": 0, "landed": 0, "armed": 0, "wind_ned_mps": 3,
    "pos_sp_ned_m": 3, "yaw_sp_rad": 0, "mass_kg": 0,
}


@dataclass
class SimResult:
    scenario: Scenario
    trace: dict[str, np.ndarray]  # t_s (N,), others (N, k) for one vehicle, (N, B, k) for a batch
    truth: dict | list[dict]
    track: MissionTrack
    flightlog: object | None = None  # px4mix.flightlog.FlightLog (single-vehicle runs)
    wall_s: float = 0.0
    stats: dict = field(default_factory=dict)

    def vehicle(self, b: int) -> "SimResult":
        """One vehicle of a batch result, as a single-vehicle result (trace (N, k))."""
        tr = {k: (v if k == "t_s" else v[:, b]) for k, v in self.trace.items()}
        truth = self.truth[b] if isinstance(self.truth, list) else self.truth
        return SimResult(self.scenario, tr, truth, self.track, None, self.wall_s, dict(self.stats))


def euler_rates(euler_rad: np.ndarray, omega_frd: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates from body rates: [phi, theta, psi]_dot = W(phi, theta) omega."""
    phi, th = euler_rad[..., 0], euler_rad[..., 1]
    p, q, r = omega_frd[..., 0], omega_frd[..., 1], omega_frd[..., 2]
    ct = np.where(np.abs(np.cos(th)) < 1e-6, 1e-6, np.cos(th))
    sp, cp, tt = np.sin(phi), np.cos(phi), np.tan(th)
    return np.stack([p + (q * sp + r * cp) * tt, q * cp - r * sp, (q * sp + r * cp) / ct], axis=-1)


def _mixer_states(t, plant: Plant) -> list[MixerState]:
    from px4mix.frames import euler_from_quat

    eul = euler_from_quat(plant.q)
    er = euler_rates(eul, plant.omega)
    return [MixerState(t_s=t, position_ned_m=plant.pos[b].copy(), velocity_ned_mps=plant.vel[b].copy(),
                       acceleration_ned_mps2=plant.acc_ned[b].copy(), q_wxyz=plant.q[b].copy(), euler_rad=eul[b],
                       euler_rate_radps=er[b], angular_velocity_frd_radps=plant.omega[b].copy(),
                       angular_acceleration_frd_radps2=plant.omega_dot[b].copy(),
                       height_agl_m=float(-plant.pos[b, 2]), battery_voltage_v=float(plant.voltage[b]))
            for b in range(plant.B)]


def truth_dict(sc: Scenario, effects: Sequence[Effect], seed: int, mixer_name: str) -> dict:
    v = sc.vehicle
    return {
        "simulator": "px4mix.sim",
        "scenario": sc.name,
        "vehicle": {"name": v.name, "mass_kg": v.mass_kg, "rotor_count": v.rotor_count,
                    "rotor_radius_m": v.rotor_radius_m, "max_thrust_n": v.max_thrust_n},
        "seed": int(seed),
        "mixer": mixer_name,
        "physics": {"rate_hz": sc.physics.rate_hz, "controller_rate_hz": sc.physics.controller_rate_hz,
                    "gear_height_m": sc.physics.gear_height_m,
                    "max_rotor_speed_radps": sc.physics.max_rotor_speed_radps},
        "effects": [e.to_dict() for e in effects],
    }


def simulate(scenario: Scenario, *, mixer: Mixer | None = None, seed: int | None = None,
             effects: Sequence[Effect] | None = None, gains: ControllerGains | None = None,
             record_log: bool = True, progress: Callable[[float], None] | None = None,
             track: MissionTrack | None = None) -> SimResult:
    """Fly one vehicle. ``effects`` replaces the scenario's effect list when given; ``seed`` its seed; ``track``
    (setpoints at the controller rate, e.g. a log's own mission: px4mix.sim.replay) replaces the compiled mission."""
    seed = scenario.seed if seed is None else int(seed)
    effects = list(scenario.effects if effects is None else effects)
    res = simulate_batch(scenario, [effects], [seed], mixer=mixer, gains=gains, progress=progress, track=track)
    single = res.vehicle(0)
    single.wall_s = res.wall_s
    if record_log:
        from px4mix.sim.recorder import build_flightlog

        single.flightlog = build_flightlog(single, seed=seed)
    return single


def simulate_batch(scenario: Scenario, effects_per_vehicle: Sequence[Sequence[Effect]], seeds: Sequence[int], *,
                   mixer: Mixer | None = None, gains: ControllerGains | None = None, record: bool = True,
                   trace_every: int = 1, progress: Callable[[float], None] | None = None,
                   track: MissionTrack | None = None) -> SimResult:
    """Fly B = len(seeds) vehicles of ``scenario`` at once; vehicle b has ``effects_per_vehicle[b]``.

    ``mixer`` is any px4mix.mixing.Mixer (default PX4's allocation, vectorised); a stateful foreign mixer is
    shared by the B vehicles, so batch those only with B = 1.
    ``trace_every`` records every k-th controller step (memory for large batches)."""
    import time

    B = len(seeds)
    if B < 1 or len(effects_per_vehicle) != B:
        raise ConfigError(f"simulate_batch: {len(effects_per_vehicle)} effect lists for {B} seeds")
    sc, v, phys = scenario, scenario.vehicle, scenario.physics
    for effs in effects_per_vehicle:
        check_effect_list(list(effs))
        for e in effs:
            if e.name == EffectName.MOTOR_WEAK and e.params.motor > v.rotor_count:
                raise ConfigError(f"motor_weak: motor={e.params.motor} but vehicle '{v.name}' has motors "
                                  f"1..{v.rotor_count} (PX4's 1-based Motor N)")
    sub = int(round(phys.rate_hz / phys.controller_rate_hz))
    dt_c = 1.0 / phys.controller_rate_hz
    if track is None:
        track = compile_mission(sc, dt_c)
    elif abs(track.dt_s - dt_c) > 1e-12:
        raise ConfigError(f"simulate_batch: track step {track.dt_s} s differs from the controller period {dt_c} s")
    N = track.pos_ned_m.shape[0]
    px4 = Px4Mixer(v)
    mixer = px4 if mixer is None else mixer
    if mixer.n_motors != v.rotor_count:
        raise ConfigError(f"mixer '{mixer.name}' drives {mixer.n_motors} motors, vehicle '{v.name}' has {v.rotor_count}")
    mixer.reset()
    # only PX4's allocation is used vectorised: other mixers' mix_batch signatures differ (e.g. features, not
    # states), so they get the Mixer protocol call with a MixerState per vehicle
    batch_mix = mixer.mix_batch if isinstance(mixer, Px4Mixer) else None
    gens = [np.random.default_rng([int(s), 0]) for s in seeds]
    ne0 = np.tile(sc.initial_north_east_m, (B, 1))
    plant = Plant(v, [list(e) for e in effects_per_vehicle], phys, gens[0], np.full(B, sc.initial_yaw_rad), ne0)
    ctrl = CascadeController(v, B, dt_c, gains)
    n = v.rotor_count
    arm_at_s = 0.5 * phys.idle_s  # disarmed on the ground first, as a PX4 log starts, then armed at idle
    armed = np.zeros(B, dtype=bool)
    disarmed_after_landing = np.zeros(B, dtype=bool)
    contact_time = np.full(B, 1.0)
    ground_sp = plant.ground_down - 0.02  # setpoint within 2 cm of the resting height: stay at idle
    f_thr = v.thr_mdl_fac
    n_rec = (N + trace_every - 1) // trace_every if record else 0
    tr = {k: np.zeros((n_rec, B) + (() if c == 0 else (n if c is None else c,))) for k, c in TRACE_FIELDS.items()}
    tr["t_s"] = np.arange(n_rec) * dt_c * trace_every
    noise = None
    ones_b = np.ones(B)
    t0 = time.perf_counter()
    report_every = max(N // 100, 1)
    for k in range(N):
        t = k * dt_c
        if plant.any_wind and k % GUST_BLOCK == 0:
            noise = np.stack([g.standard_normal((GUST_BLOCK, 3)) for g in gens], axis=1)
        contact = plant.contact
        pos_sp = track.pos_ned_m[k]
        W = ctrl.update(plant.pos, plant.vel, plant.R_flat, plant.omega, pos_sp, track.vel_ned_mps[k],
                        track.acc_ned_mps2[k], track.yaw_rad[k] * ones_b, track.rate_exc_radps[k],
                        track.thrust_exc[k], contact)
        if batch_mix is not None:
            x = batch_mix(W)
        else:
            states = _mixer_states(t, plant)
            x = np.stack([np.asarray(mixer.mix(W[b], states[b]), dtype=float).reshape(-1) for b in range(B)])
        if mixer is not px4:  # foreign mixers: NaN means stopped (PX4 actuator_motors), clip to [0, 1]
            if x.shape != (B, n):
                raise ConfigError(f"mixer '{mixer.name}' returned shape {x.shape[1:]}, expected ({n},) commands")
            x = np.clip(np.nan_to_num(x, nan=0.0), 0.0, 1.0)
        idle = (contact & (pos_sp[2] >= ground_sp)) | ~armed  # spool-down on the ground (PX4: idle until takeoff)
        if idle.any():
            x = np.where(idle[:, None], 0.0, x)
            ctrl.vel_int[idle] = 0.0
            ctrl.rate_int[idle] = 0.0
        ctrl.saturated = ((x >= 0.999) | (x <= 1e-3)).any(axis=1)
        plant.step(x, None if noise is None else noise[k % GUST_BLOCK], refresh=True)
        for _ in range(sub - 1):
            plant.step(x, refresh=False)
        plant.end_period(dt_c)
        contact_time = np.where(plant.contact, contact_time + dt_c, 0.0)
        if track.landing[k]:
            disarmed_after_landing |= contact_time >= DISARM_AFTER_S
        armed = (t + dt_c >= arm_at_s) & ~disarmed_after_landing
        if record and k % trace_every == 0:
            i = k // trace_every
            for key, val in ((("pos_ned_m", plant.pos), ("vel_ned_mps", plant.vel), ("acc_ned_mps2", plant.acc_ned),
                              ("q_wxyz", plant.q), ("omega_frd_radps", plant.omega),
                              ("omega_dot_frd_radps2", plant.omega_dot),
                              ("specific_force_frd_mps2", plant.specific_force_frd), ("wrench_sp", W), ("esc_cmd", x),
                              ("thrust_n", plant.thrust), ("rotor_speed_radps", plant.rotor_speed),
                              ("ge_ratio", plant.ge_ratio), ("voltage_v", plant.voltage), ("current_a", plant.current),
                              ("soc", plant.soc), ("contact", plant.contact), ("landed", contact_time >= LANDED_AFTER_S),
                              ("armed", armed), ("wind_ned_mps", plant.wind), ("pos_sp_ned_m", pos_sp),
                              ("yaw_sp_rad", track.yaw_rad[k]), ("mass_kg", plant.mass))):
                tr[key][i] = val
        if progress is not None and k % report_every == 0:
            progress(k / N)
    wall = time.perf_counter() - t0
    if record:
        # normalised setpoints PX4's allocator receives, and the thrust-linear demand (actuator_motors)
        tr["setpoint_norm"] = px4.normalise(tr["wrench_sp"])
        tr["motor_demand"] = thrust_curve(tr["esc_cmd"], f_thr)
    truths = [truth_dict(sc, effs, s, mixer.name) for effs, s in zip(effects_per_vehicle, seeds)]
    sim_s = N * dt_c
    stats = {"sim_s": sim_s, "vehicles": B, "wall_s": wall, "realtime_factor": sim_s * B / max(wall, 1e-9)}
    log.debug("simulated %d x %.1f s in %.2f s (%.1fx real time)", B, sim_s, wall, stats["realtime_factor"])
    return SimResult(sc, tr, truths, track, None, wall, stats)
