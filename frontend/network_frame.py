"""The frame the network takes its inputs in and gives its motion in.

The network was trained with the body a car's LiDAR: x forward, y left, z up, the IMU's axes
the body's. Where a dataset's body is its camera (no LiDAR: EuRoC, a bag of images and an IMU),
the body's axes are the camera's (x right, y down, z forward), so the network runs in a frame at
the body's origin that is a car's: x forward along the optical axis, y left, z up along the
image's up, the camera taken as level (as cars mount them). Levelled by gravity, z is up from the
mean specific force of the first IMU samples (the vehicle taken as level there, at rest or at a
steady speed) and x the optical axis made level; the road prior is sensitive to that tilt (a
quarter of a degree moves a road point 40 m ahead by a tenth of its depth), so it is for cameras
mounted pitched (the EuRoC MAV's, 22 degrees). The motion and covariance are turned back into
the body frame. Everywhere else the network's frame is the body.
"""

from __future__ import annotations

import numpy as np

from a2do_slam.errors import ConfigError

# A level camera looking forward: the car's axes (forward, left, up) in the camera's (x right,
# y down, z forward), as the columns of R_cam_vehicle.
R_CAM_VEHICLE = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
MIN_GRAVITY_M_S2 = 5.0  # a mean specific force below this is no direction of gravity
# dataset.level_camera_by_gravity auto levels a camera whose up is further than this from
# gravity's. A car's start moving tilts the measured up by its acceleration (0.35 degrees on the
# simulated drives, about 3 at 0.5 m/s^2), and levelling a level camera by that cost its road
# prior (docs: "a quarter of a degree moves a road point 40 m ahead by a tenth of its depth").
AUTO_LEVEL_TILT_DEG = 5.0


def body_is_camera(T_body_cam: np.ndarray | None) -> bool:
    """True where the body has the camera's axes (T_body_cam's rotation the identity): the body
    is the camera, or another camera of the rig (KITTI's cam0 without a Velodyne)."""
    return T_body_cam is not None and bool(np.allclose(np.asarray(T_body_cam, np.float64)[:3, :3], np.eye(3), atol=1e-6))


def R_body_network(T_body_imu: np.ndarray | None, accel_m_s2: np.ndarray | None) -> np.ndarray:
    """(3, 3) the network frame's axes in a camera body's: from the mean specific force of
    `accel_m_s2` (N, 3) in the IMU frame where it says where up is, else a level camera's."""
    up_cam = gravity_up_cam(T_body_imu, accel_m_s2)
    if up_cam is None:
        up_cam = R_CAM_VEHICLE[:, 2].copy()  # a level camera's up: its -y
    forward_cam = np.array([0.0, 0.0, 1.0]) - up_cam[2] * up_cam  # the optical axis, level
    if np.linalg.norm(forward_cam) < 1e-3:
        raise ConfigError("dataset.level_camera_by_gravity: gravity says the camera looks straight up or down, so it has no forward direction to level")
    forward_cam /= np.linalg.norm(forward_cam)
    left_cam = np.cross(up_cam, forward_cam)
    return np.stack([forward_cam, left_cam, up_cam], axis=1)


def gravity_up_cam(T_body_imu: np.ndarray | None, accel_m_s2: np.ndarray | None) -> np.ndarray | None:
    """(3,) unit up in a camera body's axes from the mean specific force of `accel_m_s2` (N, 3) in
    the IMU frame (it points up); None where there are no samples or it is too small to be gravity."""
    if accel_m_s2 is None or len(accel_m_s2) == 0:
        return None
    R_cam_imu = np.eye(3) if T_body_imu is None else np.asarray(T_body_imu, np.float64)[:3, :3]
    mean_cam = R_cam_imu @ np.asarray(accel_m_s2, np.float64).mean(axis=0)
    norm = float(np.linalg.norm(mean_cam))
    return None if norm < MIN_GRAVITY_M_S2 else mean_cam / norm


def camera_tilt_deg(T_body_imu: np.ndarray | None, accel_m_s2: np.ndarray | None) -> float | None:
    """The angle (deg) between a camera body's own up (its -y) and the up the mean specific force
    of `accel_m_s2` (N, 3) in the IMU frame says; None where that says no direction."""
    up_cam = gravity_up_cam(T_body_imu, accel_m_s2)
    if up_cam is None:
        return None
    return float(np.degrees(np.arccos(np.clip(float(up_cam @ R_CAM_VEHICLE[:, 2]), -1.0, 1.0))))


def motion_to_body(T_net_prev_curr: np.ndarray, covariance_net: np.ndarray, R_body_net: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A motion (4x4) and its covariance (6x6, rotation first) from the network's frame into the
    body's; the two frames share their origin, so both turn by R_body_net alone."""
    T_body_net = np.eye(4)
    T_body_net[:3, :3] = R_body_net
    T_prev_curr = T_body_net @ T_net_prev_curr @ T_body_net.T
    rotate = np.kron(np.eye(2), R_body_net)  # (6, 6) blockdiag(R, R)
    return T_prev_curr, rotate @ covariance_net @ rotate.T
