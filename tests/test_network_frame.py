"""The learned odometry's frame where the body is the camera: a car's axes at the camera."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.errors import ConfigError
from frontend.network_frame import R_CAM_VEHICLE, R_body_network, body_is_camera, camera_tilt_deg, motion_to_body


def test_a_level_camera_without_an_imu_gets_a_cars_axes():
    R = R_body_network(None, None)
    np.testing.assert_allclose(R, R_CAM_VEHICLE)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])  # forward: the optical axis
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, -1.0, 0.0])  # up: the image's up
    assert body_is_camera(np.eye(4)) and body_is_camera(geometry.make_pose(np.eye(3), [0.54, 0.0, 0.0])) and not body_is_camera(None)
    assert not body_is_camera(geometry.make_pose(R_CAM_VEHICLE.T, [0.27, 0.0, -0.08]))  # a LiDAR body


def test_a_camera_pitched_down_is_levelled_by_gravity():
    """A camera pitched 22 degrees down (as the EuRoC MAV's cam0 at rest) with its IMU turned 90
    degrees about z: up is where the accelerometer says, forward the optical axis made level."""
    pitch = np.radians(22.0)
    R_cam_level = geometry.so3_exp([-pitch, 0.0, 0.0]) @ R_CAM_VEHICLE  # the level car frame in the pitched camera
    R_cam_imu = geometry.so3_exp([0.0, 0.0, np.pi / 2])
    up_cam = R_cam_level[:, 2]
    rng = np.random.default_rng(0)
    accel_imu = (R_cam_imu.T @ (9.81 * up_cam)) + rng.normal(0.0, 0.05, (20, 3))  # (20, 3) at rest
    R = R_body_network(geometry.make_pose(R_cam_imu, [0.0, 0.06, 0.0]), accel_imu)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, R_cam_level, atol=0.01)
    # A specific force too small to be gravity (free fall, a broken stream) leaves the camera level.
    np.testing.assert_allclose(R_body_network(np.eye(4), np.zeros((5, 3))), R_CAM_VEHICLE)
    with pytest.raises(ConfigError, match="level_camera_by_gravity: gravity says the camera looks straight up or down"):
        R_body_network(np.eye(4), np.tile([0.0, 0.0, 9.81], (5, 1)))


@pytest.mark.parametrize("pitch_deg", [0.0, 3.0, 22.0])
def test_the_cameras_tilt_is_the_angle_between_its_up_and_gravitys(pitch_deg):
    R_cam_level = geometry.so3_exp([-np.radians(pitch_deg), 0.0, 0.0]) @ R_CAM_VEHICLE
    R_cam_imu = geometry.so3_exp([0.0, 0.0, np.pi / 2])
    accel_imu = np.tile(R_cam_imu.T @ (9.81 * R_cam_level[:, 2]), (4, 1))  # (4, 3)
    assert camera_tilt_deg(geometry.make_pose(R_cam_imu, [0.0, 0.06, 0.0]), accel_imu) == pytest.approx(pitch_deg, abs=1e-6)
    assert camera_tilt_deg(np.eye(4), np.zeros((3, 3))) is None and camera_tilt_deg(np.eye(4), None) is None


def test_a_motion_and_its_covariance_turn_into_the_body():
    R_body_net = R_body_network(None, None)
    T_net = geometry.make_pose(geometry.so3_exp([0.0, 0.0, 0.1]), [1.0, 0.2, 0.0])  # forward, a little left, turning left
    cov_net = np.diag([1e-6, 2e-6, 3e-6, 0.04, 0.01, 0.0025])
    T_body, cov_body = motion_to_body(T_net, cov_net, R_body_net)
    np.testing.assert_allclose(T_body[:3, 3], [-0.2, 0.0, 1.0], atol=1e-12)  # left is the camera's -x
    np.testing.assert_allclose(geometry.so3_log(T_body[:3, :3]), [0.0, -0.1, 0.0], atol=1e-12)  # about the camera's -y
    np.testing.assert_allclose(np.diag(cov_body), [2e-6, 3e-6, 1e-6, 0.01, 0.0025, 0.04], atol=1e-15)
    back, cov_back = motion_to_body(T_body, cov_body, R_body_net.T)
    np.testing.assert_allclose(back, T_net, atol=1e-12)
    np.testing.assert_allclose(cov_back, cov_net, atol=1e-15)


def test_the_runs_camera_height_default_is_the_odometrys():
    from a2do_slam.config import Config
    from frontend.visual_prior import DEFAULT_CAMERA_HEIGHT_M

    assert Config().dataset.camera_height_m == DEFAULT_CAMERA_HEIGHT_M


def test_a_standstills_gravity_levels_the_camera_from_the_first_frame():
    """Given a standstill's mean specific force, the odometry levels the camera by it at once
    (and again after a reset) instead of holding the first frame for the second's samples."""
    from frontend.checkpoint import SHIPPED_VIO_MODEL
    from frontend.odometry import A2doOdometry

    R_cam_level = geometry.so3_exp([-np.radians(22.0), 0.0, 0.0]) @ R_CAM_VEHICLE
    gravity_imu = 9.81 * R_cam_level[:, 2]  # the IMU in the camera's axes
    odometry = A2doOdometry.from_checkpoint(SHIPPED_VIO_MODEL, T_body_cam=np.eye(4), T_body_imu=np.eye(4), level_camera_by_gravity=True, gravity_accel_m_s2=gravity_imu)
    np.testing.assert_allclose(odometry.R_body_net, R_cam_level, atol=1e-9)
    odometry.reset()
    np.testing.assert_allclose(odometry.R_body_net, R_cam_level, atol=1e-9)
    assert A2doOdometry.from_checkpoint(SHIPPED_VIO_MODEL, T_body_cam=np.eye(4), T_body_imu=np.eye(4), level_camera_by_gravity=True).R_body_net is None  # found at the first step
