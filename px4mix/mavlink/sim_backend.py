"""The simulator as a step-wise VehicleBackend: px4mix.sim's own Plant, CascadeController and mixer slot.

px4mix.sim.simulate flies a precompiled mission; the MAVLink vehicle needs one control step at a time with
setpoints that change between steps, so this adapter composes the same classes in the same order as
px4mix.sim.simulator.simulate_batch does (controller at 250 Hz, mixer, idle on the ground, plant sub-steps
at physics.rate_hz). No physics or control law is re-implemented here; offboard attitude and rate setpoints are
expressed through the cascade's own inputs:

* position / velocity: ``pos_sp`` and ``vel_ff`` (a NaN position axis is velocity-controlled: pos_sp = pos);
* attitude q_sp + collective T: with pos_sp = pos and vel_ff = vel the outer loops contribute only their
  integrator, so acc_ff is chosen to make the cascade's thrust vector point along q_sp's body z with magnitude
  T f_max, and yaw_sp is chosen so the cascade's bodyz-to-attitude reconstruction returns R(q_sp) exactly
  (tilt is still limited by MPC_TILTMAX_AIR, 40 deg);
* body rates: the same with the current attitude as the attitude setpoint (zero attitude error) and the
  requested rates through the cascade's rate-excitation input;
* motors: ESC commands straight to the plant, controller and mixer bypassed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

from px4mix.errors import ConfigError
from px4mix.frames import GRAVITY_MPS2, R_frd2ned_from_quat
from px4mix.mavlink.backend import (AttitudeSetpoint, BackendState, IdleSetpoint, MotorSetpoint, PositionSetpoint,
                                    Setpoint)
from px4mix.mavlink.modes import MixerKind
from px4mix.mixing import Mixer
from px4mix.sim.controller import CascadeController, ControllerGains
from px4mix.sim.effects import Effect, check_effect_list
from px4mix.sim.mixer_px4 import Px4Mixer
from px4mix.sim.plant import Plant
from px4mix.sim.scenario import PhysicsConfig
from px4mix.sim.simulator import _mixer_states
from px4mix.vehicle import VehicleDescription

# PX4 parameter -> ControllerGains field (and a unit conversion) that PARAM_SET applies to the running cascade
GAIN_PARAMS = {
    "MPC_XY_P": ("pos_p_xy", 1.0), "MPC_Z_P": ("pos_p_z", 1.0), "MPC_XY_VEL_MAX": ("vel_max_xy", 1.0),
    "MPC_Z_VEL_MAX_UP": ("vel_max_up", 1.0), "MPC_Z_VEL_MAX_DN": ("vel_max_down", 1.0),
    "MPC_TILTMAX_AIR": ("tilt_max_rad", math.pi / 180.0),
}
ATT_GAIN_PARAMS = {"MC_ROLL_P": 0, "MC_PITCH_P": 1, "MC_YAW_P": 2}
MIXER_KIND_CODE = {MixerKind.PX4: 0, MixerKind.MODEL: 1, MixerKind.C: 2}


# what _record keeps per controller step, in px4mix.sim's trace names (setpoint_norm, motor_demand derived)
_RECORD_ARRAYS = ("pos_ned_m", "vel_ned_mps", "acc_ned_mps2", "q_wxyz", "omega_frd_radps", "omega_dot_frd_radps2",
                  "specific_force_frd_mps2", "wrench_sp", "esc_cmd", "thrust_n", "rotor_speed_radps", "ge_ratio",
                  "wind_ned_mps", "pos_sp_ned_m")
_RECORD_SCALARS = ("t_s", "voltage_v", "current_a", "soc", "contact", "landed", "armed", "yaw_sp_rad", "mass_kg")


_ZERO1 = np.zeros(1)  # read-only inputs of the cascade (no collective excitation), never written
_ZERO1.flags.writeable = False
_TRUE1, _FALSE1 = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
_TRUE1.flags.writeable = _FALSE1.flags.writeable = False


def _unit(x: np.ndarray) -> np.ndarray:
    """NaN -> 0, then clipped to [0, 1] (cheaper than nan_to_num + clip on 4-element arrays)."""
    x = np.where(x == x, x, 0.0)
    return np.minimum(np.maximum(x, 0.0), 1.0)


class SimBackend:
    """One simulated vehicle stepped by the MAVLink loop. ``record=True`` keeps a simulator-format trace."""

    def __init__(self, vehicle: VehicleDescription, *, mixer: Mixer | None = None, effects: Sequence[Effect] = (),
                 physics: PhysicsConfig | None = None, gains: ControllerGains | None = None, seed: int = 0,
                 mixer_kind: MixerKind | None = None, record: bool = False):
        self.vehicle = vehicle
        self.physics = physics or PhysicsConfig()
        self.effects = list(effects)
        check_effect_list(self.effects)
        self.gains = gains or ControllerGains()
        self.seed = int(seed)
        self.px4_mixer = Px4Mixer(vehicle)
        self.mixer = mixer if mixer is not None else self.px4_mixer
        if self.mixer.n_motors != vehicle.rotor_count:
            raise ConfigError(f"mixer '{self.mixer.name}' drives {self.mixer.n_motors} motors, "
                              f"vehicle '{vehicle.name}' has {vehicle.rotor_count}")
        self.mixer_kind = mixer_kind or (MixerKind.PX4 if self.mixer is self.px4_mixer else MixerKind.MODEL)
        self.sub = int(round(self.physics.rate_hz / self.physics.controller_rate_hz))
        self.dt_control_s = 1.0 / self.physics.controller_rate_hz
        self.record = record
        self.reset()

    # --- VehicleBackend --------------------------------------------------------------------------------------

    @property
    def mixer_name(self) -> str:
        return self.mixer.name

    def reset(self) -> None:
        self.rng = np.random.default_rng([self.seed, 0])
        self.plant = Plant(self.vehicle, [self.effects], self.physics, self.rng, np.zeros(1), np.zeros((1, 2)))
        self.ctrl = CascadeController(self.vehicle, 1, self.dt_control_s, self.gains)
        self.f_max = self.ctrl.f_max
        self.mixer.reset()
        self.px4_mixer.reset()
        self.armed = False
        self.setpoint: Setpoint = IdleSetpoint()
        self.t_s = 0.0
        self.esc_cmd = np.zeros((1, self.vehicle.rotor_count))
        self.wrench_sp = np.zeros((1, 4))
        self.pos_sp = self.plant.pos.copy()
        self.yaw_sp = 0.0
        self._rows: list[np.ndarray] = []
        self._widths: list[int] | None = None

    def set_armed(self, armed: bool) -> None:
        self.armed = bool(armed)

    def set_setpoint(self, setpoint: Setpoint) -> None:
        self.setpoint = setpoint

    def params(self) -> Mapping[str, float]:
        g = self.gains
        out = {"PXM_MIXER_KIND": MIXER_KIND_CODE[self.mixer_kind]}
        for name, (fld, k) in GAIN_PARAMS.items():
            out[name] = getattr(g, fld) / k
        for name, i in ATT_GAIN_PARAMS.items():
            out[name] = g.att_p[i]
        return out

    def set_param(self, name: str, value: float) -> bool:
        """THR_MDL_FAC and MC_AIRMODE reconfigure PX4's output linearisation / allocator (as in PX4, the motors'
        true thrust curve is a property of the vehicle and does not change); MPC_* and MC_*_P retune the cascade."""
        if name == "THR_MDL_FAC":
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"THR_MDL_FAC must be in [0, 1], got {value}")
            self.px4_mixer.thr_mdl_fac = float(value)
            return self.mixer is self.px4_mixer
        if name == "MC_AIRMODE":
            if int(value) not in (0, 1, 2):
                raise ConfigError(f"MC_AIRMODE must be 0, 1 or 2, got {value}")
            self.px4_mixer.airmode = int(value)
            return self.mixer is self.px4_mixer
        if name in GAIN_PARAMS or name in ATT_GAIN_PARAMS:
            if not value > 0:
                raise ConfigError(f"{name} must be > 0, got {value}")
            if name in GAIN_PARAMS:
                fld, k = GAIN_PARAMS[name]
                self.gains = dataclasses.replace(self.gains, **{fld: float(value) * k})
            else:
                att = list(self.gains.att_p)
                att[ATT_GAIN_PARAMS[name]] = float(value)
                self.gains = dataclasses.replace(self.gains, att_p=tuple(att))
            self._rebuild_controller()
            return True
        return False

    def _rebuild_controller(self) -> None:
        old = self.ctrl
        self.ctrl = CascadeController(self.vehicle, 1, self.dt_control_s, self.gains)
        self.ctrl.vel_int, self.ctrl.rate_int = old.vel_int, old.rate_int
        self.ctrl.omega_prev, self.ctrl.saturated = old.omega_prev, old.saturated

    def step(self, dt_s: float) -> None:
        n_ctrl = max(1, int(round(dt_s / self.dt_control_s)))
        for _ in range(n_ctrl):
            self._control_step()

    def state(self) -> BackendState:
        p = self.plant
        return BackendState(
            t_s=self.t_s, position_ned_m=p.pos[0].copy(), velocity_ned_mps=p.vel[0].copy(),
            acceleration_ned_mps2=p.acc_ned[0].copy(), q_wxyz=p.q[0].copy(), angular_velocity_frd_radps=p.omega[0].copy(),
            specific_force_frd_mps2=p.specific_force_frd[0].copy(), motor_commands=self.esc_cmd[0].copy(),
            battery_voltage_v=float(p.voltage[0]), battery_current_a=float(p.current[0]),
            battery_remaining=float(p.soc[0]), on_ground=bool(p.contact[0]), armed=self.armed)

    # --- one controller step -----------------------------------------------------------------------------------

    def _cascade_inputs(self, sp: Setpoint):
        """(pos_sp, vel_ff, acc_ff, yaw_sp, rate_exc) for the cascade, all (1, k) arrays."""
        p, c = self.plant, self.ctrl
        pos, vel = p.pos, p.vel
        zero3 = np.zeros((1, 3))
        if isinstance(sp, PositionSetpoint):  # every tick of the auto modes: Python floats, one array each
            pos_sp = np.array([[float(v) if v == v else p_ for v, p_ in zip(sp.position_ned_m, pos[0].tolist())]])
            vel_ff = np.array([[v if v == v else 0.0 for v in sp.velocity_ned_mps]])  # NaN axes: velocity-
            acc_ff = np.array([[a if a == a else 0.0 for a in sp.acceleration_ned_mps2]])  # controlled
            yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else self.yaw_sp
            return pos_sp, vel_ff, acc_ff, yaw, zero3
        if isinstance(sp, AttitudeSetpoint):
            R_sp = R_frd2ned_from_quat(np.asarray(sp.q_wxyz, dtype=float))
            thrust = float(np.clip(sp.thrust, 0.0, 1.0))
            rate_exc = zero3
        else:  # RatesSetpoint: hold the current attitude, add the requested rates
            R_sp = p.R_flat[0].reshape(3, 3)
            thrust = float(np.clip(sp.thrust, 0.0, 1.0))
            rate_exc = np.array([sp.rates_frd_radps], dtype=float)
        b3 = R_sp[:, 2]
        cos_tilt_err = float(np.dot(b3, p.R_flat[0].reshape(3, 3)[:, 2]))
        f_ned = -b3 * thrust * self.f_max / max(cos_tilt_err, 0.5)  # the cascade projects on the current body z
        acc = f_ned / c.mass + np.array([0.0, 0.0, GRAVITY_MPS2])
        acc_ff = acc[None, :] - c.ki_vel * c.vel_int
        c1 = np.cross(R_sp[:, 1], b3)  # horizontal heading vector whose bodyz reconstruction gives R_sp
        yaw = math.atan2(c1[1], c1[0]) if np.hypot(c1[0], c1[1]) > 1e-9 else self.yaw_sp
        # the outer loop runs at its own (lower) rate and holds its outputs in between: set them to this
        # attitude target now, so every rate-loop call tracks it (the outer loop recomputes the same values)
        c.f_ned = f_ned[None, :].copy()
        c.R_sp = R_sp[None, :, :].copy()
        return pos.copy(), vel.copy(), acc_ff, yaw, rate_exc

    def _control_step(self) -> None:
        p, c = self.plant, self.ctrl
        sp = self.setpoint
        n = self.vehicle.rotor_count
        contact = p.contact
        if isinstance(sp, MotorSetpoint) and self.armed:
            x = _unit(np.array([sp.commands[:n]], dtype=float))
            self.wrench_sp = np.full((1, 4), np.nan)
        else:
            idle = not self.armed or isinstance(sp, IdleSetpoint)
            if idle:  # as in simulate_batch the cascade still runs (on a hold setpoint here), then idles
                held = sp.cascade_setpoint if isinstance(sp, IdleSetpoint) else None
                if held is None:
                    w, qx, qy, qz = p.q[0]
                    self.yaw_sp = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
                    held = PositionSetpoint(tuple(p.pos[0]), (0.0, 0.0, 0.0), self.yaw_sp)
                sp = held
            pos_sp, vel_ff, acc_ff, yaw, rate_exc = self._cascade_inputs(sp)
            self.pos_sp, self.yaw_sp = pos_sp, yaw
            W = c.update(p.pos, p.vel, p.R_flat, p.omega, pos_sp, vel_ff, acc_ff, np.array([yaw]), rate_exc,
                         _ZERO1, contact)
            self.wrench_sp = W
            if self.mixer is self.px4_mixer:
                x = self.px4_mixer.mix_batch(W)
            else:
                state = _mixer_states(self.t_s, p)[0]
                x = np.asarray(self.mixer.mix(W[0], state), dtype=float)[None, :]
            x = _unit(x)
            if idle:  # spool-down on the ground / disarmed: motors stopped, integrators cleared
                x = np.zeros((1, n))
                c.vel_int[:] = 0.0
                c.rate_int[:] = 0.0
            # np.any((x >= 0.999) | (x <= 1e-3), axis=1) for the one vehicle, on Python floats
            c.saturated = _TRUE1 if any(v >= 0.999 or v <= 1e-3 for v in x[0].tolist()) else _FALSE1
        # as simulate_batch: aerodynamics (and gust noise) refreshed once per controller period, ESC command held
        # over the physics sub-steps, then the period closed (accelerations, specific force, battery)
        noise = self.rng.standard_normal((1, 3)) if p.any_wind else None
        p.step(x, noise, refresh=True)
        for _ in range(self.sub - 1):
            p.step(x, refresh=False)
        p.end_period(self.dt_control_s)
        self.esc_cmd = x
        self.t_s += self.dt_control_s
        if self.record:
            self._record(x)

    def _record(self, x: np.ndarray) -> None:
        """One trace row per controller step: the _RECORD_ARRAYS of vehicle 0 then the _RECORD_SCALARS, one
        concatenate (the trace is split into fields only when read)."""
        p = self.plant
        self._rows.append(np.concatenate((
            p.pos[0], p.vel[0], p.acc_ned[0], p.q[0], p.omega[0], p.omega_dot[0], p.specific_force_frd[0],
            self.wrench_sp[0], x[0], p.thrust[0], p.rotor_speed[0], p.ge_ratio[0], p.wind[0], self.pos_sp[0],
            (self.t_s, p.voltage[0], p.current[0], p.soc[0], p.contact[0], p.contact[0], self.armed, self.yaw_sp,
             p.mass[0]))))
        if self._widths is None:
            self._widths = [len(a[0]) for a in (p.pos, p.vel, p.acc_ned, p.q, p.omega, p.omega_dot,
                                                p.specific_force_frd, self.wrench_sp, x, p.thrust, p.rotor_speed,
                                                p.ge_ratio, p.wind, self.pos_sp)]

    @property
    def trace_length(self) -> int:
        return len(self._rows)

    def clear_trace(self) -> None:
        self._rows.clear()

    def trace_arrays(self) -> dict[str, np.ndarray]:
        """The recorded trace in px4mix.sim's format (t_s (N,), others (N, k)); setpoint_norm/motor_demand derived."""
        from px4mix.sim.motors import thrust_curve

        if not self._rows:
            return {}
        rows = np.array(self._rows, dtype=float)
        out, j = {}, 0
        for key, w in zip(_RECORD_ARRAYS, self._widths):
            out[key] = rows[:, j:j + w].copy()
            j += w
        for key in _RECORD_SCALARS:
            out[key] = rows[:, j].copy()
            j += 1
        if "wrench_sp" in out:
            out["setpoint_norm"] = self.px4_mixer.normalise(np.nan_to_num(out["wrench_sp"]))
            out["motor_demand"] = thrust_curve(out["esc_cmd"], self.vehicle.thr_mdl_fac)
        return out
