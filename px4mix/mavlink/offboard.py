"""Offboard setpoint messages -> backend setpoints, with PX4's type_mask semantics.

SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK): 0-2 ignore position, 3-5 ignore
velocity, 6-8 ignore acceleration, 9 acceleration is force, 10 ignore yaw, 11 ignore yaw rate.
SET_ATTITUDE_TARGET (ATTITUDE_TARGET_TYPEMASK): 0-2 ignore body rates, 6 ignore thrust, 7 ignore attitude
(MAVSDK: 7 = attitude + thrust, 128 = body rates + thrust). SET_ACTUATOR_CONTROL_TARGET group 0 carries motor
commands in [0, 1] (PX4 >= 1.14 actuator_motors); other groups are ignored. A message that cannot be turned into
a sane setpoint (non-finite values, unknown frame, nothing controlled) gives None and changes nothing.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.backend import AttitudeSetpoint, MotorSetpoint, PositionSetpoint, RatesSetpoint, Setpoint
from px4mix.mavlink.modes import OffboardControl

NAN3 = [math.nan] * 3


def _finite_or_nan(values) -> bool:
    return all(math.isfinite(v) or math.isnan(v) for v in values)


def position_target(m, yaw_now_rad: float) -> tuple[Setpoint, OffboardControl] | None:
    if m.coordinate_frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED):
        return None
    mask = m.type_mask
    pos = [m.x, m.y, m.z] if not mask & 0b111 else list(NAN3)
    vel = [m.vx, m.vy, m.vz] if not mask & 0b111000 else list(NAN3)
    acc = [m.afx, m.afy, m.afz] if not mask & 0b111000000 and not mask & (1 << 9) else list(NAN3)
    if all(math.isnan(v) for v in pos + vel) or not _finite_or_nan(pos + vel + acc):
        return None
    if m.coordinate_frame == mav.MAV_FRAME_BODY_NED:  # velocity / acceleration in the yaw-aligned frame
        c, s = math.cos(yaw_now_rad), math.sin(yaw_now_rad)
        vel = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]]
        acc = [c * acc[0] - s * acc[1], s * acc[0] + c * acc[1], acc[2]]
    yaw = m.yaw if not mask & (1 << 10) and math.isfinite(m.yaw) else math.nan
    control = OffboardControl.POSITION if not mask & 0b111 else OffboardControl.VELOCITY
    if control == OffboardControl.POSITION and mask & 0b111000:
        vel = [0.0, 0.0, 0.0]
    return PositionSetpoint(tuple(pos), tuple(vel), yaw, tuple(acc)), control


def attitude_target(m) -> tuple[Setpoint, OffboardControl] | None:
    mask = m.type_mask
    thrust = min(max(float(m.thrust), 0.0), 1.0) if math.isfinite(m.thrust) else 0.0
    if not mask & 128:
        q = np.asarray(m.q, dtype=float)
        if not np.all(np.isfinite(q)):
            return None
        n = float(np.linalg.norm(q))
        if n < 0.5:
            return None
        return AttitudeSetpoint(tuple(q / n), thrust), OffboardControl.ATTITUDE
    rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
    if not all(math.isfinite(r) for r in rates):
        return None
    return RatesSetpoint(rates, thrust), OffboardControl.BODY_RATES


def actuator_target(m, n_motors: int) -> tuple[Setpoint, OffboardControl] | None:
    if m.group_mlx != 0:
        return None
    cmds = tuple(min(max(float(c), 0.0), 1.0) if math.isfinite(c) else 0.0 for c in m.controls[:n_motors])
    return MotorSetpoint(cmds), OffboardControl.ACTUATORS
