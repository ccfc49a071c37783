"""A RotorPy trace -> px4mix FlightLog (sensor noise) -> PX4 >= 1.14 ULog at a logger profile + truth sidecar.

Signals as PX4 logs them: actuator_motors (thrust-linear demand), actuator_outputs (ESC command after THR_MDL_FAC),
vehicle_thrust/torque_setpoint (normalised), vehicle_angular_velocity, vehicle_attitude, vehicle_local_position,
vehicle_acceleration + sensor_combined (specific force FRD), battery_status, land detector, arming state. No
esc_status (rotor speed would reveal a weak motor that most real logs cannot show). Profiles:
  high     outputs, setpoints, rates and IMU at 250 Hz, attitude 125 Hz, local position 50 Hz;
  default  PX4's default logger profile: actuator_motors/outputs 10 Hz, setpoints and angular velocity 50 Hz,
           attitude and vehicle_acceleration 20 Hz, local position 10 Hz, sensor_combined ~200 Hz.
The parameter section holds the NOMINAL vehicle only; the effects go to the truth sidecar.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

RATE_PROFILES = {
    "high": {"vehicle_local_position": 50.0, "vehicle_global_position": 10.0, "vehicle_attitude": 125.0,
             "vehicle_angular_velocity": 250.0, "vehicle_acceleration": 250.0, "sensor_combined": 250.0,
             "vehicle_thrust_setpoint": 250.0, "vehicle_torque_setpoint": 250.0, "actuator_motors": 250.0,
             "actuator_outputs": 250.0, "battery_status": 10.0, "esc_status": 0.0, "vehicle_land_detected": 10.0,
             "vehicle_status": 5.0},
    "default": {"vehicle_local_position": 10.0, "vehicle_global_position": 5.0, "vehicle_attitude": 20.0,
                "vehicle_angular_velocity": 50.0, "vehicle_acceleration": 20.0, "sensor_combined": 200.0,
                "vehicle_thrust_setpoint": 50.0, "vehicle_torque_setpoint": 50.0, "actuator_motors": 10.0,
                "actuator_outputs": 10.0, "battery_status": 5.0, "esc_status": 0.0, "vehicle_land_detected": 10.0,
                "vehicle_status": 5.0},
}


@dataclass(frozen=True)
class SensorNoise:
    """1-sigma white noise on the logged estimates (an EKF's output, so smaller than raw sensor noise)."""

    gyro_radps: float = 0.004
    accel_mps2: float = 0.08
    position_m: float = 0.015
    velocity_mps: float = 0.025
    attitude_rad: float = 0.0025
    voltage_v: float = 0.03
    current_a: float = 0.15


def build_flightlog(trace: dict, params: dict, *, name: str, seed: int, noise_scale: float = 1.0,
                    log_every: int = 1):
    """FlightLog of a trace (signals at the trace rate / ``log_every``; the ULog writer applies the profile)."""
    from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName as S
    from px4mix.frames import quat_multiply, quat_normalize
    from px4mix.logs.segmentation import segment_flight

    rng = np.random.default_rng([int(seed), 3])
    nz = SensorNoise()
    k = slice(None, None, log_every)
    t = trace["t_s"][k]

    def noisy(x, sigma):
        x = np.asarray(x, dtype=float)[k]
        return x + rng.normal(0.0, sigma * noise_scale, x.shape)

    q = trace["q_wxyz"][k]
    dq = np.concatenate([np.ones((len(q), 1)), 0.5 * rng.normal(0.0, nz.attitude_rad * noise_scale, (len(q), 3))],
                        axis=1)
    q_noisy = quat_normalize(quat_multiply(q, dq))
    q_noisy[q_noisy[:, 0] < 0] *= -1
    landed = trace["landed"][k].astype(float)[:, None]
    values = {
        S.POSITION_NED: noisy(trace["pos_ned"], nz.position_m),
        S.VELOCITY_NED: noisy(trace["vel_ned"], nz.velocity_mps),
        S.ACCELERATION_NED: noisy(trace["acc_ned"], nz.accel_mps2),
        S.ATTITUDE_Q: q_noisy,
        S.ANGULAR_VELOCITY: noisy(trace["omega_frd"], nz.gyro_radps),
        S.ANGULAR_ACCELERATION: noisy(trace["omega_dot_frd"], 0.0),
        S.SPECIFIC_FORCE: noisy(trace["specific_force_frd"], nz.accel_mps2),
        S.THRUST_SETPOINT: trace["thrust_sp"][k].copy(),
        S.TORQUE_SETPOINT: trace["torque_sp"][k].copy(),
        S.MOTOR_DEMAND: trace["motor_demand"][k].copy(),
        S.MOTOR_OUTPUT: trace["esc_cmd"][k].copy(),
        S.BATTERY_VOLTAGE: noisy(trace["voltage"][:, None], nz.voltage_v),
        S.BATTERY_CURRENT: noisy(trace["current"][:, None], nz.current_a),
        S.LANDED: landed,
        S.IN_AIR: 1.0 - landed,
        S.ARMED: np.ones((len(t), 1)),
    }
    n = trace["motor_demand"].shape[1]
    meta = LogMetadata(path=f"<rotorpy:{name}>", source_format="sim", autopilot="px4", autopilot_version=None,
                       hardware="PX4_SITL", vehicle_type="multicopter", rotor_count=n, params=dict(params),
                       assumptions=[f"simulated by RotorPy via tools/rotorpy_gen (flight {name}, seed {seed})"])
    fl = FlightLog({}, meta)
    for sig, vals in values.items():
        fl.add(Signal.make(sig, t, vals, f"rotorpy:{sig.value}"))
    fl.segments = segment_flight(fl)
    return fl


def write_flight(path: str | Path, trace: dict, truth: dict, params: dict, *, rates: str = "high",
                 seed: int = 0, noise_scale: float = 1.0) -> dict[str, Path]:
    """Write the ULog (nominal parameters only) and its truth sidecar; returns {"ulog": ..., "truth": ...}."""
    from px4mix.logs.px4.ulog_writer import write_px4_ulog
    from px4mix.logs.sidecar import write_truth_sidecar

    if rates not in RATE_PROFILES:
        raise ValueError(f"unknown logging profile '{rates}' (one of {', '.join(RATE_PROFILES)})")
    fl = build_flightlog(trace, params, name=Path(path).stem, seed=seed, noise_scale=noise_scale)
    info = {"sys_name": "PX4", "ver_hw": "PX4_SITL", "sys_uuid": "rotorpy-gen", "sys_toolchain": "rotorpy"}
    ulog = write_px4_ulog(path, fl, params, rates_hz=RATE_PROFILES[rates], info=info)
    side = write_truth_sidecar(path, truth)
    return {"ulog": Path(ulog), "truth": side}
