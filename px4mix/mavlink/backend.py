"""What the MAVLink vehicle needs from the thing it flies: state out, arming and setpoints in, step(dt).

The protocol layer (px4mix.mavlink.vehicle) only sees this interface, so it is unit-testable without the
simulator; ``px4mix.mavlink.sim_backend`` implements it on px4mix.sim. Setpoints mirror PX4's uORB
interface one level below the navigator: trajectory_setpoint (NaN = axis not controlled), attitude and
rate setpoints with a normalised collective thrust, and direct motor commands.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Protocol, Union, runtime_checkable

import numpy as np

from px4mix.vehicle import VehicleDescription

NAN3 = (float("nan"),) * 3


@dataclass(frozen=True)
class PositionSetpoint:
    """PX4 trajectory_setpoint: NaN components of position are velocity-controlled from ``velocity_ned_mps``."""

    position_ned_m: tuple[float, float, float] = NAN3
    velocity_ned_mps: tuple[float, float, float] = NAN3
    yaw_rad: float = float("nan")  # NaN: keep the current heading
    acceleration_ned_mps2: tuple[float, float, float] = NAN3  # feed-forward; NaN = none


@dataclass(frozen=True)
class AttitudeSetpoint:
    q_wxyz: tuple[float, float, float, float]
    thrust: float  # normalised collective thrust [0, 1] (PX4 vehicle_attitude_setpoint, -thrust_body z)


@dataclass(frozen=True)
class RatesSetpoint:
    rates_frd_radps: tuple[float, float, float]
    thrust: float  # normalised collective thrust [0, 1]


@dataclass(frozen=True)
class MotorSetpoint:
    commands: tuple[float, ...]  # ESC commands [0, 1] per motor, bypassing controller and mixer


@dataclass(frozen=True)
class IdleSetpoint:
    """Armed on the ground, motors at idle (PX4 spools up to the idle command before takeoff).
    ``cascade_setpoint``: what the controller cascade still tracks meanwhile (None: hold the current position)."""

    cascade_setpoint: "PositionSetpoint | None" = None


Setpoint = Union[PositionSetpoint, AttitudeSetpoint, RatesSetpoint, MotorSetpoint, IdleSetpoint]


@dataclass
class BackendState:
    """Vehicle state after the last step; SI units, world NED, body FRD, q_wxyz FRD -> NED."""

    t_s: float = 0.0
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    angular_velocity_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    specific_force_frd_mps2: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.80665]))
    motor_commands: np.ndarray = field(default_factory=lambda: np.zeros(4))  # ESC commands [0, 1]
    battery_voltage_v: float = 16.2
    battery_current_a: float = 0.0
    battery_remaining: float = 1.0  # [0, 1]
    on_ground: bool = True  # ground contact (the land detector's input)
    armed: bool = False


@runtime_checkable
class VehicleBackend(Protocol):
    vehicle: VehicleDescription

    @property
    def mixer_name(self) -> str: ...

    def reset(self) -> None:
        """Back to the ground at the origin, disarmed."""

    def set_armed(self, armed: bool) -> None: ...

    def set_setpoint(self, setpoint: Setpoint) -> None: ...

    def step(self, dt_s: float) -> None:
        """Advance physics, controller and mixer by dt_s."""

    def state(self) -> BackendState: ...

    def params(self) -> Mapping[str, float]:
        """Parameters this backend adds to the vehicle's PX4 set (mixer parameters, effect settings)."""

    def set_param(self, name: str, value: float) -> bool:
        """Apply a parameter change to the running simulation; False if it has no effect there."""
