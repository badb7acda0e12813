import numpy as np
import pytest

from a2do_slam import geometry


def random_rotation(rng):
    return geometry.so3_exp(rng.normal(size=3) * rng.uniform(0.1, 3.0))


def test_quaternion_round_trips_and_orders():
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = random_rotation(rng)
        q_wxyz = geometry.rotation_to_quat_wxyz(R)
        assert q_wxyz[0] >= 0
        np.testing.assert_allclose(geometry.quat_wxyz_to_rotation(q_wxyz), R, atol=1e-12)
        q_xyzw = geometry.quat_wxyz_to_xyzw(q_wxyz)
        np.testing.assert_allclose(q_xyzw[3], q_wxyz[0])
        np.testing.assert_allclose(geometry.quat_xyzw_to_wxyz(q_xyzw), q_wxyz)


def test_known_quaternion():
    # 90 degrees about z: w = cos 45, z = sin 45.
    R = geometry.quat_wxyz_to_rotation(np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_exp_log_and_angle():
    rng = np.random.default_rng(1)
    for _ in range(100):
        v = rng.normal(size=3)
        v *= rng.uniform(0.0, 3.0) / np.linalg.norm(v)
        R = geometry.so3_exp(v)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(geometry.so3_log(R), v, atol=1e-9)
        assert geometry.rotation_angle_rad(R) == pytest.approx(np.linalg.norm(v), abs=1e-7)


def test_inverse_and_relative_on_stacks():
    rng = np.random.default_rng(2)
    T = np.stack([geometry.make_pose(random_rotation(rng), rng.normal(size=3)) for _ in range(5)])
    np.testing.assert_allclose(geometry.inverse(T) @ T, np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(geometry.relative(T[0], T[1]), np.linalg.inv(T[0]) @ T[1], atol=1e-12)


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_a_known_transform(with_scale):
    rng = np.random.default_rng(3)
    src = rng.normal(size=(50, 3)) * 10
    R = random_rotation(rng)
    t = rng.normal(size=3)
    s = 2.5 if with_scale else 1.0
    dst = s * src @ R.T + t
    R_est, t_est, s_est = geometry.umeyama_alignment(src, dst, with_scale)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-9)
    assert s_est == pytest.approx(s)


def test_slerp_midpoint():
    q0 = np.array([[1.0, 0, 0, 0]])
    q1 = geometry.rotation_to_quat_wxyz(geometry.so3_exp([0, 0, 1.0]))[None]
    mid = geometry.slerp_quat_wxyz(q0, q1, np.array([0.5]))
    np.testing.assert_allclose(geometry.so3_log(geometry.quat_wxyz_to_rotation(mid[0])), [0, 0, 0.5], atol=1e-12)
