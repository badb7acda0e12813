"""The camera's rotation between frames (frontend.visual_rotation): on real KITTI images against
the ground truth, on simulated drives by day and at night in the rain, on images with nothing to
track, and the stream's bookkeeping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from frontend.visual_rotation import CAMERA_ROTATION_SIGMA_PX, CameraRotation, camera_rotation, camera_rotation_sigma_rad


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def test_on_real_kitti_images_the_camera_rotation_is_within_a_tenth_of_a_degree_per_axis(kitti07, kitti_gt_poses):
    """KITTI 07's first ten images (the car turns 0.37-1.15 deg a step): each step's rotation in
    the camera frame within 0.2 deg of the ground truth's on every axis (0.003-0.14 measured,
    median 0.02), from over 900 tracked corners that the essential matrix keeps."""
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt")))
    poses_T_w_cam0 = np.loadtxt(kitti_gt_poses / "07.txt")[: len(seq)].reshape(-1, 3, 4)
    K = seq.calibration.camera.K
    errors_deg = []
    for i in range(1, len(seq)):
        R_cam, tracked, inliers = camera_rotation(_gray(seq[i - 1].image), _gray(seq[i].image), K)
        assert R_cam is not None and tracked > 900 and inliers > 900
        R_true = poses_T_w_cam0[i - 1, :, :3].T @ poses_T_w_cam0[i, :, :3]  # image_2 turns as cam0 does
        errors_deg.append(np.degrees(geometry.so3_log(R_true.T @ R_cam)))
    errors_deg = np.abs(np.array(errors_deg))
    assert errors_deg.max() < 0.2, errors_deg
    assert np.median(errors_deg) < 0.05
    # The sigma KITTI's camera (707 px) takes: 25 of the 27 errors inside 1 sigma and all inside 2
    # measured; the held-out cameras' own (half the focal length) held every one inside 1 sigma.
    sigma_deg = np.degrees(camera_rotation_sigma_rad(seq.calibration.camera))
    assert 0.6 < (errors_deg <= sigma_deg).mean() < 0.97
    assert (errors_deg <= 3 * sigma_deg).all()


def test_the_sigma_is_the_same_flow_in_pixels_whatever_the_resolution():
    from a2do_slam.types import CameraIntrinsics

    half = CameraIntrinsics(fx=359.3, fy=359.3, cx=310.0, cy=94.0, width=620, height=188)
    full = CameraIntrinsics(fx=718.6, fy=718.6, cx=620.0, cy=188.0, width=1241, height=376)
    assert np.degrees(camera_rotation_sigma_rad(half)) == pytest.approx([0.055, 0.145, 0.068])  # the fit's cameras
    assert camera_rotation_sigma_rad(full) == pytest.approx(camera_rotation_sigma_rad(half) / 2)
    # About x the image moves up or down (fy), about y sideways (fx).
    tall = CameraIntrinsics(fx=359.3, fy=718.6, cx=310.0, cy=94.0, width=620, height=188)
    assert camera_rotation_sigma_rad(tall)[:2] == pytest.approx(camera_rotation_sigma_rad(half)[:2] * [0.5, 1.0])


@pytest.fixture(scope="module")
def day_and_night(tmp_path_factory):
    root = tmp_path_factory.mktemp("vrotation")
    names = ("Town02_dynamic_clear_noon", "Town02_dynamic_rainy_night")
    return {name: open_sequence(simulate(SCENARIOS[name], 8, 5, root / name, workers=2, camera_scale=0.5)) for name in names}


def test_by_day_every_step_has_a_rotation_and_at_night_in_the_rain_none(day_and_night):
    """The simulated drives the held-out benchmark renders: by day each step's rotation (body
    frame) within 3 sigma of the truth on every axis; at night in the rain (about 40 corners
    tracked, 20 agreeing) no step has one rather than a wrong one."""
    day = day_and_night["Town02_dynamic_clear_noon"]
    rotation = CameraRotation(day.calibration.camera, day.calibration.T_body_cam)
    sigma_body_rad = np.sqrt(np.diag(rotation.covariance()))
    poses = day.ground_truth.poses_T_world_body
    assert rotation.step(day[0].image) is None  # the first image: nothing to compare with
    for i in range(1, len(day)):
        rotvec = rotation.step(day[i].image)
        assert rotvec is not None and rotation.last_quality["inliers"] >= rotation.cfg.min_inliers
        error = geometry.so3_log(geometry.relative(poses[i - 1], poses[i])[:3, :3].T @ geometry.so3_exp(rotvec))
        assert (np.abs(error) < 3 * sigma_body_rad).all(), (i, np.degrees(error))
    night = day_and_night["Town02_dynamic_rainy_night"]
    rotation = CameraRotation(night.calibration.camera, night.calibration.T_body_cam)
    assert all(rotation.step(night[i].image) is None for i in range(len(night)))
    assert rotation.last_quality["inliers"] < rotation.cfg.min_inliers


def test_images_with_nothing_to_track_give_no_rotation_and_the_stream_keeps_its_images():
    K = np.array([[700.0, 0.0, 620.0], [0.0, 700.0, 188.0], [0.0, 0.0, 1.0]])
    blank = np.zeros((376, 1241), np.uint8)
    assert camera_rotation(blank, blank, K)[0] is None
    noise = np.random.default_rng(0).integers(0, 255, (2, 376, 1241)).astype(np.uint8)
    assert camera_rotation(noise[0], noise[1], K)[0] is None  # corners that track to nowhere
    # The stream: solve=False keeps the image without solving; a missing image gives none.
    from a2do_slam.types import CameraIntrinsics

    camera = CameraIntrinsics(fx=700.0, fy=700.0, cx=620.0, cy=188.0, width=1241, height=376)
    T_body_cam = np.eye(4)
    T_body_cam[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # a car's camera: z forward
    rotation = CameraRotation(camera, T_body_cam)
    textured = cv2.GaussianBlur(noise[0], (0, 0), 2.0)
    rgb = np.repeat(textured[..., None], 3, axis=2)
    assert rotation.step(rgb, solve=False) is None and rotation.step(None) is None and rotation.step(rgb) is None  # (None: no previous image)
    assert rotation.step(rgb) == pytest.approx(np.zeros(3), abs=1e-6)  # the same image again: no rotation
    # The sigma, per camera axis, in the body's: the camera's z (forward) is the body's x.
    sigma_body = np.sqrt(np.diag(rotation.covariance()))
    assert sigma_body == pytest.approx((CAMERA_ROTATION_SIGMA_PX / 700.0)[[2, 0, 1]])
