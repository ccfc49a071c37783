"""The simulated world's geodetic origin and the conversions between MAVLink global coordinates and local NED.

The simulator's NED origin sits at PX4 SITL's default home (PX4_HOME_LAT/LON/ALT in
ROMFS/px4fmu_common/init.d-posix/rcS: Zurich Irchel park); PX4's MapProjection (azimuthal equidistant) maps
latitude/longitude to north/east (px4mix.frames).
"""

from __future__ import annotations

import numpy as np

from px4mix.frames import geodetic_to_local_ned, local_ned_to_geodetic

HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_AMSL_M = 488.0


def ned_from_global(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
    """(3,) NED m of a global position; the altitude is AMSL."""
    return np.asarray(geodetic_to_local_ned(lat_deg, lon_deg, alt_amsl_m, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_AMSL_M),
                      dtype=float)


def global_from_ned(ned_m) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt AMSL m) of a NED position."""
    lat, lon, alt = local_ned_to_geodetic(np.asarray(ned_m, dtype=float), HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_AMSL_M)
    return float(lat), float(lon), float(alt)


def amsl_of_down(down_m: float) -> float:
    return HOME_ALT_AMSL_M - float(down_m)
