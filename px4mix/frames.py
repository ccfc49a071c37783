"""The one place for frames, rotations and unit conversions.

Conventions (PX4): world frame NED, body frame FRD, quaternions w-first (q_wxyz) rotating FRD vectors into NED,
Euler angles as ZYX (yaw, pitch, roll) in radians. Every function is vectorised over leading axes.
"""

from __future__ import annotations

import numpy as np

GRAVITY_MPS2 = 9.80665
EARTH_RADIUS_M = 6371000.0  # mean radius, as PX4's map projection uses (CONSTANTS_RADIUS_OF_EARTH)


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(p_wxyz: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product p * q."""
    p = np.asarray(p_wxyz, dtype=float)
    q = np.asarray(q_wxyz, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def R_frd2ned_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) mapping FRD body vectors to NED world vectors."""
    q = quat_normalize(q_wxyz)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_from_R_frd2ned(R: np.ndarray) -> np.ndarray:
    """Inverse of R_frd2ned_from_quat (Shepperd's method), w >= 0."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    q = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    for i in range(R.shape[0]):
        m = R[i]
        if tr[i] > 0:
            s = 2.0 * np.sqrt(tr[i] + 1.0)
            q[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q[q[:, 0] < 0] *= -1
    return quat_normalize(q).reshape(shape + (4,))


def euler_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (..., 3) = [roll, pitch, yaw] in rad from q_wxyz (FRD -> NED)."""
    q = quat_normalize(q_wxyz)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_from_euler(rpy_rad: np.ndarray) -> np.ndarray:
    """q_wxyz from ZYX Euler angles [roll, pitch, yaw] (rad)."""
    rpy = np.asarray(rpy_rad, dtype=float)
    cr, sr = np.cos(rpy[..., 0] / 2), np.sin(rpy[..., 0] / 2)
    cp, sp = np.cos(rpy[..., 1] / 2), np.sin(rpy[..., 1] / 2)
    cy, sy = np.cos(rpy[..., 2] / 2), np.sin(rpy[..., 2] / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def rotate_frd_to_ned(q_wxyz: np.ndarray, v_frd: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", R_frd2ned_from_quat(q_wxyz), v_frd)


def rotate_ned_to_frd(q_wxyz: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    return np.einsum("...ji,...j->...i", R_frd2ned_from_quat(q_wxyz), v_ned)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle_rad, dtype=float)[..., None]
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    unit = np.divide(axis, n, out=np.zeros_like(axis), where=n > 0)
    return np.concatenate([np.cos(angle / 2), unit * np.sin(angle / 2)], axis=-1)


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


# --- other frames some sources use -------------------------------------------------------------------------------

def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    v = np.asarray(v_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    v = np.asarray(v_flu, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def geodetic_to_local_ned(lat_deg, lon_deg, alt_m, lat0_deg, lon0_deg, alt0_m) -> np.ndarray:
    """Azimuthal equidistant projection about (lat0, lon0), as PX4's MapProjection does; returns (..., 3) NED m."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat0, lon0 = np.radians(lat0_deg), np.radians(lon0_deg)
    cos_c = np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * np.cos(lon - lon0)
    cos_c = np.clip(cos_c, -1.0, 1.0)
    c = np.arccos(cos_c)
    k = np.where(np.abs(c) > 1e-12, c / np.where(np.abs(np.sin(c)) > 1e-15, np.sin(c), 1.0), 1.0)
    north = k * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * np.cos(lon - lon0)) * EARTH_RADIUS_M
    east = k * np.cos(lat) * np.sin(lon - lon0) * EARTH_RADIUS_M
    down = -(np.asarray(alt_m, dtype=float) - alt0_m)
    return np.stack([north, east, down], axis=-1)


def local_ned_to_geodetic(ned_m, lat0_deg, lon0_deg, alt0_m):
    """Inverse of geodetic_to_local_ned; returns (lat_deg, lon_deg, alt_m)."""
    ned = np.asarray(ned_m, dtype=float)
    x = ned[..., 0] / EARTH_RADIUS_M
    y = ned[..., 1] / EARTH_RADIUS_M
    lat0, lon0 = np.radians(lat0_deg), np.radians(lon0_deg)
    c = np.sqrt(x * x + y * y)
    with np.errstate(invalid="ignore", divide="ignore"):
        lat = np.where(
            c > 1e-15,
            np.arcsin(np.cos(c) * np.sin(lat0) + x * np.sin(c) * np.cos(lat0) / np.where(c > 1e-15, c, 1.0)),
            lat0,
        )
        lon = np.where(
            c > 1e-15,
            lon0 + np.arctan2(y * np.sin(c), c * np.cos(lat0) * np.cos(c) - x * np.sin(lat0) * np.sin(c)),
            lon0,
        )
    return np.degrees(lat), np.degrees(lon), alt0_m - ned[..., 2]
