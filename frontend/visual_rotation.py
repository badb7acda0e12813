"""The camera's rotation between two frames, for a step with neither gyro samples nor a LiDAR
alignment (a camera-only dataset, or a gap in the IMU stream without scans).

Corners over the whole image are tracked from the previous image into the current one (pyramidal
Lucas-Kanade, checked forwards and backwards). The essential matrix of the pairs (OpenCV's
five-point solver in RANSAC) holds the rotation between the two views whatever the length of the
translation, which one camera cannot tell. Of the two rotations it admits the smaller is taken: a
car turns a few degrees between frames at most, and the other one is that turned half a
revolution about the baseline. Where too few corners agree (night, dense fog, a blank image) or
the rotation is larger than a car's, there is none.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from a2do_slam import geometry
from a2do_slam.types import CameraIntrinsics
from frontend.visual_prior import track_forward_backward

# The rotation's sigma per axis of the camera frame (x right, y down, z forward) as the flow, in
# pixels, that a turn by it makes: its angle times the focal length (fy for the turn about x, which
# moves the image up or down, fx about y, their mean about z), so that a camera of another
# resolution takes the sigma its pixels give. Fitted on the 2368 steps of the held-out town's six
# drives that gave a rotation (`python -m bench.camera_rotation`: every step by day, 95 % and 100 %
# of the foggy noons', none of the rainy nights'), their cameras at half KITTI's resolution (focal
# 359.3 px): the 68.27 % quantiles of each axis's error, 0.055 / 0.145 / 0.068 deg (the 95.45 %
# quantiles 0.15 / 0.37 / 0.15 deg, tails heavier than a Gaussian's). So taken, the demo drive's
# full-resolution camera (718.9 px) gets 0.027 / 0.072 / 0.034 deg, and its errors' 68.27 %
# quantiles are 0.028 / 0.080 / 0.028 deg.
CAMERA_ROTATION_SIGMA_PX = np.radians([0.055, 0.145, 0.068]) * 359.3


def rotation_flow_px_per_rad(camera: CameraIntrinsics) -> np.ndarray:
    """(3,) the flow in pixels a turn by one radian about the camera's x, y and z axes makes."""
    return np.array([camera.fy, camera.fx, 0.5 * (camera.fx + camera.fy)])


def camera_rotation_sigma_rad(camera: CameraIntrinsics) -> np.ndarray:
    """(3,) the camera's rotation's sigma about its x, y and z axes, rad."""
    return CAMERA_ROTATION_SIGMA_PX / rotation_flow_px_per_rad(camera)


@dataclass(frozen=True)
class CameraRotationConfig:
    corners: int = 1000
    corner_quality: float = 0.005  # relative to the strongest corner (cv2.goodFeaturesToTrack)
    corner_spacing_px: float = 8.0
    lk_window_px: int = 21
    lk_levels: int = 3
    max_forward_backward_px: float = 0.5
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.999
    min_inliers: int = 100  # corner pairs the essential matrix must keep
    max_rotation_deg: float = 10.0  # more than a car turns between two frames
    still_flow_px: float = 0.05  # a median corner flow below this is a view that did not move


def track_all_corners(gray_prev: np.ndarray, gray_curr: np.ndarray, cfg: CameraRotationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Corners anywhere in the previous image tracked into the current: (pixels_prev (N, 2), pixels_curr (N, 2))."""
    found = cv2.goodFeaturesToTrack(gray_prev, cfg.corners, cfg.corner_quality, cfg.corner_spacing_px)
    return track_forward_backward(gray_prev, gray_curr, found, cfg.lk_window_px, cfg.lk_levels, cfg.max_forward_backward_px)


def camera_rotation(gray_prev: np.ndarray, gray_curr: np.ndarray, K: np.ndarray, cfg: CameraRotationConfig = CameraRotationConfig()) -> tuple[np.ndarray | None, int, int]:
    """R_prev_curr (3, 3) in the camera frame between two grey images, or None; with the number
    of corners tracked and of those the essential matrix kept."""
    pixels_prev, pixels_curr = track_all_corners(gray_prev, gray_curr, cfg)
    tracked = len(pixels_prev)
    if tracked < max(cfg.min_inliers, 5):
        return None, tracked, 0
    if np.median(np.linalg.norm(pixels_curr - pixels_prev, axis=1)) < cfg.still_flow_px:
        return np.eye(3), tracked, tracked  # a still view (a car at rest): no essential matrix to find, and no turn
    try:
        E, inliers = cv2.findEssentialMat(pixels_prev, pixels_curr, K, cv2.RANSAC, cfg.ransac_confidence, cfg.ransac_threshold_px)
    except cv2.error:  # degenerate pairs (OpenCV's solver asserts on them)
        return None, tracked, 0
    if E is None or E.shape != (3, 3):  # none, or several solutions stacked
        return None, tracked, 0
    kept = int(inliers.sum())
    # OpenCV's E maps the previous view into the current: x_curr = R x_prev + t, R = R_curr_prev.
    R1, R2, _ = cv2.decomposeEssentialMat(E)
    R_curr_prev = min((R1, R2), key=lambda R: np.linalg.norm(geometry.so3_log(R)))
    if kept < cfg.min_inliers or np.degrees(np.linalg.norm(geometry.so3_log(R_curr_prev))) > cfg.max_rotation_deg:
        return None, tracked, kept
    return R_curr_prev.T, tracked, kept


class CameraRotation:
    """Streaming: `step(image) -> rotation vector (3,) of the body's R_prev_curr, or None` (for the
    first image, a missing one, or where the camera gives none). `step(image, solve=False)` only
    keeps the image, for a step whose rotation came from elsewhere."""

    def __init__(self, camera: CameraIntrinsics, T_body_cam: np.ndarray, cfg: CameraRotationConfig = CameraRotationConfig()):
        self.cfg = cfg
        self.K = camera.K
        self.sigma_rad = camera_rotation_sigma_rad(camera)  # (3,) about the camera's axes
        self.R_body_cam = np.asarray(T_body_cam, np.float64)[:3, :3]
        self.last_quality: dict[str, int] = {"tracked": 0, "inliers": 0}
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def covariance(self) -> np.ndarray:
        """(3, 3) the rotation's covariance in the body frame (its sigma about the camera's axes turned into it)."""
        return self.R_body_cam @ np.diag(self.sigma_rad**2) @ self.R_body_cam.T

    def step(self, image: np.ndarray | None, solve: bool = True) -> np.ndarray | None:
        prev, self._prev = self._prev, image  # (RGB, turned grey only for a step that solves)
        self.last_quality = {"tracked": 0, "inliers": 0}
        if not solve or prev is None or image is None or prev.shape != image.shape:
            return None
        gray_prev, gray_curr = (cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY) for rgb in (prev, image))
        R_cam, tracked, inliers = camera_rotation(gray_prev, gray_curr, self.K, self.cfg)
        self.last_quality = {"tracked": tracked, "inliers": inliers}
        if R_cam is None:
            return None
        # The body's R_prev_curr = R_body_cam R_cam R_cam_body.
        return geometry.so3_log(self.R_body_cam @ R_cam @ self.R_body_cam.T)
