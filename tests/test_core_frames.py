import numpy as np
import pytest

from px4mix import frames


def test_quat_rotmat_roundtrip_and_known_rotations():
    rng = np.random.default_rng(0)
    q = frames.quat_normalize(rng.normal(size=(200, 4)))
    q[q[:, 0] < 0] *= -1
    R = frames.R_frd2ned_from_quat(q)
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(frames.quat_from_R_frd2ned(R), q, atol=1e-10)
    # yaw of +90 deg: body forward (x FRD) points east in NED
    q_yaw = frames.quat_from_euler(np.array([0.0, 0.0, np.pi / 2]))
    assert np.allclose(frames.rotate_frd_to_ned(q_yaw, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    # roll of +90 deg: body right (y FRD) points down
    q_roll = frames.quat_from_euler(np.array([np.pi / 2, 0.0, 0.0]))
    assert np.allclose(frames.rotate_frd_to_ned(q_roll, np.array([0, 1.0, 0])), [0, 0, 1], atol=1e-12)


def test_euler_roundtrip_and_multiply_composes_rotations():
    rng = np.random.default_rng(1)
    rpy = np.column_stack([rng.uniform(-3, 3, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-3, 3, 100)])
    q = frames.quat_from_euler(rpy)
    assert np.allclose(frames.euler_from_quat(q), rpy, atol=1e-9)
    a, b = q[:50], q[50:]
    Rab = frames.R_frd2ned_from_quat(frames.quat_multiply(a, b))
    assert np.allclose(Rab, frames.R_frd2ned_from_quat(a) @ frames.R_frd2ned_from_quat(b), atol=1e-12)
    v = rng.normal(size=(50, 3))
    assert np.allclose(frames.rotate_ned_to_frd(a, frames.rotate_frd_to_ned(a, v)), v)


def test_frame_conversions_and_geodetic_projection():
    assert np.allclose(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.allclose(frames.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    lat0, lon0 = 47.397742, 8.545594
    # one degree of latitude is R * pi / 180 metres north on a sphere
    ned = frames.geodetic_to_local_ned(lat0 + 1e-3, lon0, 500.0, lat0, lon0, 488.0)
    assert ned[0] == pytest.approx(frames.EARTH_RADIUS_M * np.radians(1e-3), rel=1e-9)
    assert ned[1] == pytest.approx(0.0, abs=1e-6) and ned[2] == pytest.approx(-12.0)
    pts = np.array([[120.0, -35.0, -4.0], [-900.0, 2500.0, 10.0]])
    lat, lon, alt = frames.local_ned_to_geodetic(pts, lat0, lon0, 488.0)
    back = frames.geodetic_to_local_ned(lat, lon, alt, lat0, lon0, 488.0)
    assert np.allclose(back, pts, atol=1e-6)
    assert np.allclose(frames.wrap_pi(np.array([3 * np.pi, -3 * np.pi / 2])), [-np.pi, np.pi / 2])
