"""The mixer slot: one interface for every mixer the simulator (and the MAVLink vehicle) can fly.

A mixer maps the controller's desired wrench and the vehicle state to per-motor ESC commands. The same
interface is what exported C implements (through a ctypes adapter), what a fitted model implements (through
``px4mix.models``), and what PX4's own control allocation implements (``px4mix.sim.mixer_px4``).

Wrench convention: ``wrench_sp = [F_z, M_x, M_y, M_z]``, F_z the collective thrust along -z of FRD (up) in N,
M body FRD moments in N m. Output: ESC commands in [0, 1] (the command the thrust curve acts on).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Protocol, runtime_checkable

import numpy as np

ZERO3 = np.zeros(3)


@dataclass
class MixerState:
    """Vehicle state a mixer may use as features; SI units, world NED, body FRD."""

    t_s: float = 0.0
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    euler_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))  # roll, pitch, yaw
    euler_rate_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_acceleration_frd_radps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    height_agl_m: float = 0.0
    battery_voltage_v: float = float("nan")

    def as_arrays(self) -> dict[str, np.ndarray]:
        """One-row arrays keyed by field name: the same layout offline feature code builds from a FlightLog."""
        out = {}
        for f in fields(self):
            v = np.atleast_1d(np.asarray(getattr(self, f.name), dtype=float))
            out[f.name] = v[None, :]
        return out


STATE_FIELDS = tuple(f.name for f in fields(MixerState))


@runtime_checkable
class Mixer(Protocol):
    n_motors: int
    name: str

    def reset(self) -> None:
        """Clear any internal state (filters, delays) before a new flight."""

    def mix(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        """ESC commands (n_motors,) in [0, 1] for the desired wrench [F_z N, M_x, M_y, M_z N m]."""
