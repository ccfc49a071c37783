"""Recorder: a simulated trace -> FlightLog (PX4 logging semantics, logging rates, sensor noise) -> ULog/tlog.

What each signal carries, as in a real PX4 >= 1.14 log (so fitting and gap diagnosis treat sim and real alike):
  thrust/torque_setpoint  the normalised setpoints PX4's allocator receives (vehicle_thrust/torque_setpoint)
  motor_demand            thrust-linear allocation output in [0, 1] (actuator_motors): rel_thrust(ESC command)
  motor_output            the ESC command after THR_MDL_FAC linearisation (actuator_outputs)
  specific_force          accelerometer specific force, FRD, with noise (vehicle_acceleration / sensor_combined)
  position/velocity/acceleration_ned, distance_to_ground  vehicle_local_position (incl. ax/ay/az, dist_bottom)
  battery_voltage/current, esc_rpm (rotor speed), landed / in_air, armed.
Time stamps, as a causal log has them: a trace row holds the setpoint and ESC command computed at the start of a
controller step (t_s) and the vehicle's state at its END; the commands are stamped t_s, every measured state
(rates, attitude, position, IMU interval means over the step, battery, rpm, land detector, armed) t_s + one
controller period. (Before this, states carried the step's start time too, so a log with no actuator delay showed
a delay of minus one controller period.)
The parameter section holds the vehicle's NOMINAL PX4 parameters only; the active effects go to the truth sidecar.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName as S
from px4mix.frames import quat_multiply, quat_normalize
from px4mix.logs.px4.tables import SIGNAL_TOPIC

log = logging.getLogger(__name__)

SOURCE = "px4mix.sim"
COMMAND_SIGNALS = frozenset({S.THRUST_SETPOINT, S.TORQUE_SETPOINT, S.MOTOR_DEMAND, S.MOTOR_OUTPUT})
# computed at a controller step's start; every other signal is the state after the step
TOPIC_OF = SIGNAL_TOPIC  # signal -> the PX4 topic it is written to, whose logging rate it takes


def _every(trace_dt_s: float, rate_hz: float) -> int:
    return max(int(round(1.0 / (rate_hz * trace_dt_s))), 1)


def build_flightlog(result, *, seed: int | None = None, noise_scale: float = 1.0) -> FlightLog:
    """FlightLog of a single-vehicle SimResult at the scenario's logging rates, with its sensor noise."""
    from px4mix.logs.segmentation import segment_flight

    sc, tr = result.scenario, result.trace
    seed = sc.seed if seed is None else seed
    rng = np.random.default_rng([int(seed), 1])
    nz = sc.noise.scaled(noise_scale)
    t = tr["t_s"]
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0 / sc.physics.controller_rate_hz
    n_mot = tr["esc_cmd"].shape[1]

    def noisy(x, sigma):
        return x + rng.normal(0.0, sigma, x.shape) if sigma > 0 else x.copy()

    q = tr["q_wxyz"]
    dq = np.concatenate([np.ones((q.shape[0], 1)), 0.5 * rng.normal(0.0, nz.attitude_rad, (q.shape[0], 3))], axis=1)
    q_noisy = quat_normalize(quat_multiply(q, dq))
    q_noisy[q_noisy[:, 0] < 0] *= -1
    sp = tr["setpoint_norm"]
    values = {
        S.POSITION_NED: noisy(tr["pos_ned_m"], nz.position_m),
        S.VELOCITY_NED: noisy(tr["vel_ned_mps"], nz.velocity_mps),
        S.ACCELERATION_NED: noisy(tr["acc_ned_mps2"], nz.accel_mps2),
        S.DISTANCE_TO_GROUND: noisy(-tr["pos_ned_m"][:, 2:3], nz.position_m),
        S.ATTITUDE_Q: q_noisy,
        S.ANGULAR_VELOCITY: noisy(tr["omega_frd_radps"], nz.gyro_radps),
        S.ANGULAR_ACCELERATION: tr["omega_dot_frd_radps2"].copy(),
        S.SPECIFIC_FORCE: noisy(tr["specific_force_frd_mps2"], nz.accel_mps2),
        S.THRUST_SETPOINT: np.stack([0 * sp[:, 0], 0 * sp[:, 0], -sp[:, 0]], axis=1),
        S.TORQUE_SETPOINT: sp[:, 1:4].copy(),
        S.MOTOR_DEMAND: tr["motor_demand"].copy(),
        S.MOTOR_OUTPUT: tr["esc_cmd"].copy(),
        S.BATTERY_VOLTAGE: noisy(tr["voltage_v"][:, None], nz.voltage_v),
        S.BATTERY_CURRENT: noisy(tr["current_a"][:, None], nz.current_a),
        S.ESC_RPM: np.maximum(noisy(tr["rotor_speed_radps"] * 60.0 / (2 * np.pi), nz.rpm), 0.0),
        S.LANDED: tr["landed"][:, None].astype(float),
        S.IN_AIR: 1.0 - tr["landed"][:, None].astype(float),
        S.ARMED: tr["armed"][:, None].astype(float),
    }
    # PX4 writes NaN (stopped) to actuator_motors while disarmed; a row's command was computed under the armed state
    # the previous row ended with (a row's "armed" is the state after its step)
    armed_at_cmd = np.r_[False, tr["armed"][:-1] >= 0.5]
    values[S.MOTOR_DEMAND][~armed_at_cmd] = np.nan
    state_delay_s = 1.0 / sc.physics.controller_rate_hz
    v = sc.vehicle
    meta = LogMetadata(path=f"<sim:{sc.name}>", source_format="sim", autopilot="px4", autopilot_version=None,
                       hardware="px4mix.sim", vehicle_type="multicopter", rotor_count=n_mot,
                       params=dict(v.params),
                       assumptions=[f"simulated by px4mix.sim (scenario {sc.name}, seed {seed})"])
    fl = FlightLog({}, meta)
    for name, vals in values.items():
        k = _every(dt, sc.log_rates_hz[TOPIC_OF[name]])
        t_sig = t[::k] if name in COMMAND_SIGNALS else t[::k] + state_delay_s
        fl.add(Signal.make(name, t_sig, vals[::k], f"{SOURCE}:{TOPIC_OF[name]}"))
    fl.segments = segment_flight(fl)
    return fl


def write_outputs(result, out_path: str | Path, *, tlog_path: str | Path | None = None) -> dict[str, Path]:
    """Write the ULog (nominal parameters only), its truth sidecar and optionally a tlog; returns the paths."""
    from px4mix.logs.px4.ulog_writer import write_px4_ulog
    from px4mix.logs.sidecar import write_truth_sidecar

    if result.flightlog is None:
        result.flightlog = build_flightlog(result)
    sc = result.scenario
    rates = {k: r for k, r in sc.log_rates_hz.items()}
    extra = {}
    if result.truth.get("replay_nav_states"):  # a replay: the real log's flight-mode changes at the same times
        extra["nav_state"] = [tuple(c) for c in result.truth["replay_nav_states"]]
    out = {"ulog": write_px4_ulog(out_path, result.flightlog, dict(sc.vehicle.params), rates_hz=rates,
                                  info={"sys_name": "px4mix.sim", "ver_hw": "SIM"}, **extra)}
    out["truth"] = write_truth_sidecar(out_path, result.truth)
    if tlog_path is not None:
        from px4mix.logs.tlog.writer import write_tlog

        write_tlog(tlog_path, result.flightlog)
        out["tlog"] = Path(tlog_path)
    log.info("wrote %s", ", ".join(str(p) for p in out.values()))
    return out
