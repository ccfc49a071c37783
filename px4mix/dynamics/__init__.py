"""Dynamics from a FlightLog: smoothed derivatives, the desired wrench (paper eq. 3 and 5) and mixer state arrays.

- ``smoothing``: centred (zero-lag, offline) LOESS and Savitzky-Golay smoothing/differentiation on uniform grids.
- ``wrench``: kinematic wrench [F_z, M_x, M_y, M_z] from accelerations, attitude and rates with mass and inertia;
  setpoint wrench from PX4's normalised thrust/torque setpoints scaled to SI by the vehicle's allocation.
- ``state``: the state arrays (keys ``px4mix.mixing.STATE_FIELDS``) that ``px4mix.features.compute_features`` reads.
"""

from px4mix.dynamics.smoothing import Smoother, SmootherKind, smooth_derivative
from px4mix.dynamics.state import DynamicsGrid, build_dynamics
from px4mix.dynamics.wrench import kinematic_wrench, px4_normalised_mix, setpoint_wrench

__all__ = [
    "Smoother",
    "SmootherKind",
    "smooth_derivative",
    "DynamicsGrid",
    "build_dynamics",
    "kinematic_wrench",
    "setpoint_wrench",
    "px4_normalised_mix",
]
