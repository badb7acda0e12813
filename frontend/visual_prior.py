"""The camera's translation between two frames, from the road it sees: the VIO's prior.

One camera alone cannot tell how far it moved, but a car's camera sits at a known height over the
road, and that fixes the scale. Corners in the road area (below the horizon) are tracked from the
previous image into the current one (pyramidal Lucas-Kanade, checked forwards and backwards).
Each previous corner, taken to lie on the road plane, gives a 3-D point; with the rotation taken
from the gyro (frontend.imu_prior), where each point lands in the current image is linear in the
translation, two equations a point. RANSAC on pairs of points leaves out corners that are not on
the road (cars, kerbs, walls) and tracks that slipped; the inliers give the least-squares
translation.

What the network needs to judge it comes with it: how many corners were tracked, how many agreed
and how well. In fog the road's texture fades with distance, at night it is lit only by the
headlights, and rain blurs it; there the corners grow few and the prior fails, which is what the
temporal filter has to learn to see.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from a2do_slam import geometry
from a2do_slam.types import CameraIntrinsics, Sequence

# Quality features that go with a prior (their order after the translation).
QUALITY_NAMES = ("inlier_share", "log_inliers", "residual_px", "tracked_share")
VISUAL_PRIOR_FEATURES = 3 + len(QUALITY_NAMES)
VISUAL_QUALITY_COLUMN = {name: 3 + i for i, name in enumerate(QUALITY_NAMES)}
VISUAL_INLIER_SHARE = VISUAL_QUALITY_COLUMN["inlier_share"]


# The camera's height over the road where a dataset's body is its camera: KITTI's cameras' (and
# the simulator's), 1.65 m; a run sets its own with dataset.camera_height_m.
DEFAULT_CAMERA_HEIGHT_M = 1.65


@dataclass(frozen=True)
class VisualPriorConfig:
    body_height_m: float = 1.73  # the body frame's height over the road (the LiDAR's, KITTI-style)
    corners: int = 400
    corner_quality: float = 0.005  # relative to the strongest corner (cv2.goodFeaturesToTrack)
    # The weakest corner taken at all, as cv2.cornerMinEigenVal (3x3 block and Sobel) of the 8-bit
    # image gives it. In dense fog the strongest corner is faint, so the relative floor above lets
    # in corners of the camera's noise, which track to nearly nowhere in a textureless veil and
    # agree on a near-zero translation. Noise of 2.7 grey levels (the simulator's in bright fog)
    # makes corners up to 2.9e-4 in a 620x188 image; the held-out town's road by day gives corners
    # of 1.1e-3, in rain by day 2.5e-4 (medians; bench.visual_prior_floor).
    min_corner_eigenvalue: float = 3e-4
    corner_spacing_px: float = 6.0
    horizon_margin_px: int = 10  # corners only this far below the principal point's row
    max_depth_m: float = 40.0  # road points farther than this say little about the motion
    lk_window_px: int = 21
    lk_levels: int = 3
    max_forward_backward_px: float = 0.5
    ransac_iterations: int = 100
    inlier_px: float = 1.0
    min_inliers: int = 8


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack([z, -v[:, 2], v[:, 1], v[:, 2], z, -v[:, 0], -v[:, 1], v[:, 0], z], axis=1).reshape(-1, 3, 3)


def _road_system(rays_curr: np.ndarray, X_prev: np.ndarray, R_prev_curr_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (N, 3, 3), b (N, 3)) of the translation's equations A t = b, one block per road point:
    X_curr = R^T (X_prev - t) lies on the current ray, [x_curr]_x R^T t = [x_curr]_x R^T X_prev."""
    A = _skew(rays_curr) @ R_prev_curr_cam.T  # (N, 3, 3), rank 2 each
    return A, np.einsum("nij,nj->ni", A, X_prev)


def _road_points(pixels_prev: np.ndarray, pixels_curr: np.ndarray, K: np.ndarray, n_cam: np.ndarray, height_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The current rays (N, 3), the previous corners on the road plane (N, 3) and which lie ahead on it (N,)."""
    K_inv = np.linalg.inv(K)
    rays_prev = np.c_[pixels_prev, np.ones(len(pixels_prev))] @ K_inv.T  # (N, 3), z = 1
    rays_curr = np.c_[pixels_curr, np.ones(len(pixels_curr))] @ K_inv.T
    down = rays_prev @ n_cam
    on_road = down > 0.05
    return rays_curr, rays_prev * (height_m / np.where(on_road, down, 1.0))[:, None], on_road


def translation_shift_per_rotation_sigma(
    pixels_prev: np.ndarray, pixels_curr: np.ndarray, R_prev_curr_cam: np.ndarray, K: np.ndarray, n_cam: np.ndarray, height_m: float,
    inliers: np.ndarray, sigma_rad_cam: np.ndarray,
) -> np.ndarray:
    """(3, 3): row k, the change of ground_translation's least-squares translation on `inliers`
    (camera frame) when the rotation it was solved with turns by its sigma about the camera's
    axis k (sigma_rad_cam (3,), central differences): the Jacobian's columns times the sigma, so
    that rows.T @ rows is the covariance a rotation known to that sigma brings into the solve."""
    rays_curr, X_prev, _ = _road_points(pixels_prev[inliers], pixels_curr[inliers], K, n_cam, height_m)

    def solve(R: np.ndarray) -> np.ndarray:
        A, b = _road_system(rays_curr, X_prev, R)
        return np.linalg.lstsq(A.reshape(-1, 3), b.reshape(-1), rcond=None)[0]

    turns = [geometry.so3_exp(np.eye(3)[axis] * sigma_rad_cam[axis]) for axis in range(3)]
    return np.stack([(solve(R_prev_curr_cam @ turn) - solve(R_prev_curr_cam @ turn.T)) / 2.0 for turn in turns])


def ground_translation(
    pixels_prev: np.ndarray, pixels_curr: np.ndarray, R_prev_curr_cam: np.ndarray, K: np.ndarray, n_cam: np.ndarray, height_m: float,
    cfg: VisualPriorConfig = VisualPriorConfig(), seed: int = 0,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Translation t (3,) of T_prev_curr in the camera frame from tracked road corners, or None.

    pixels_prev, pixels_curr: (N, 2) the same corners in both images; R_prev_curr_cam (3, 3) taken
    as known; the road is the plane n_cam . X = height_m in the previous camera frame (n_cam a
    unit vector pointing down to it). Returns (t, inlier mask over the N corners, reprojection
    errors in pixels)."""
    n = len(pixels_prev)
    rays_curr, X_prev, on_road = _road_points(pixels_prev, pixels_curr, K, n_cam, height_m)
    usable = on_road & (X_prev[:, 2] < cfg.max_depth_m)
    errors = np.full(n, np.inf)
    if usable.sum() < cfg.min_inliers:
        return None, np.zeros(n, bool), errors
    Rt = R_prev_curr_cam.T
    A, b = _road_system(rays_curr, X_prev, R_prev_curr_cam)

    def solve(idx: np.ndarray) -> np.ndarray:
        return np.linalg.lstsq(A[idx].reshape(-1, 3), b[idx].reshape(-1), rcond=None)[0]

    def reprojection_px(t: np.ndarray) -> np.ndarray:
        X_curr = (X_prev - t) @ Rt.T
        z = X_curr[:, 2]
        uv = (X_curr @ K.T)[:, :2] / np.maximum(z, 1e-3)[:, None]
        e = np.linalg.norm(uv - pixels_curr, axis=1)
        return np.where(usable & (z > 0.5), e, np.inf)

    # RANSAC on pairs (two points fix three unknowns), then least squares on the inliers.
    rng = np.random.default_rng(seed)
    candidates = np.flatnonzero(usable)
    best = np.zeros(n, bool)
    for _ in range(cfg.ransac_iterations):
        inliers = reprojection_px(solve(rng.choice(candidates, 2, replace=False))) < cfg.inlier_px
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < cfg.min_inliers:
        return None, best, errors
    for _ in range(3):
        t = solve(np.flatnonzero(best))
        errors = reprojection_px(t)
        best = errors < cfg.inlier_px
        if best.sum() < cfg.min_inliers:
            return None, best, errors
    return solve(np.flatnonzero(best)), best, errors


def track_corners(gray_prev: np.ndarray, gray_curr: np.ndarray, horizon_row: int, cfg: VisualPriorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Corners below the horizon row tracked from the previous image into the current:
    (pixels_prev (N, 2), pixels_curr (N, 2))."""
    mask = np.zeros_like(gray_prev)
    mask[max(0, horizon_row) :, :] = 255
    # The absolute floor, as a quality relative to the strongest corner below the horizon.
    strength = cv2.cornerMinEigenVal(gray_prev, 3, 3)[max(0, horizon_row) :]
    strongest = float(strength.max()) if strength.size else 0.0
    if strongest <= 0.0 or strongest < cfg.min_corner_eigenvalue:
        return np.zeros((0, 2)), np.zeros((0, 2))
    quality = max(cfg.corner_quality, cfg.min_corner_eigenvalue / strongest)
    found = cv2.goodFeaturesToTrack(gray_prev, cfg.corners, quality, cfg.corner_spacing_px, mask=mask)
    return track_forward_backward(gray_prev, gray_curr, found, cfg.lk_window_px, cfg.lk_levels, cfg.max_forward_backward_px)


def track_forward_backward(
    gray_prev: np.ndarray, gray_curr: np.ndarray, found: np.ndarray | None, window_px: int, levels: int, max_forward_backward_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Corners found (M, 1, 2) float32 in the previous image (cv2.goodFeaturesToTrack's, or None)
    tracked into the current by pyramidal Lucas-Kanade, kept where the track back lands within
    max_forward_backward_px of where it began: (pixels_prev (N, 2), pixels_curr (N, 2))."""
    if found is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    lk = dict(winSize=(window_px, window_px), maxLevel=levels)
    ahead, ok_ahead, _ = cv2.calcOpticalFlowPyrLK(gray_prev, gray_curr, found, None, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(gray_curr, gray_prev, ahead, None, **lk)
    good = (ok_ahead[:, 0] == 1) & (ok_back[:, 0] == 1) & (np.linalg.norm(back - found, axis=2)[:, 0] < max_forward_backward_px)
    return found[good, 0].astype(np.float64), ahead[good, 0].astype(np.float64)


class VisualTranslationPrior:
    """Streaming: `step(image, rotvec_prev_curr) -> (7,)` float32 [t (3) of the body's T_prev_curr,
    quality (4)] (zeros when either image is missing, for the first, or where too few corners
    agreed). The rotation is the body's, as frontend.imu_prior gives it."""

    def __init__(self, camera: CameraIntrinsics, T_body_cam: np.ndarray, cfg: VisualPriorConfig = VisualPriorConfig(), height_m: float | None = None):
        self.cfg = cfg
        self.K = camera.K
        self.horizon_row = int(camera.cy) + cfg.horizon_margin_px
        self.T_body_cam = np.asarray(T_body_cam, np.float64)
        self.R_cam_body = self.T_body_cam[:3, :3].T
        self.n_cam = self.R_cam_body @ np.array([0.0, 0.0, -1.0])  # down (the body's -z) in the camera frame
        # The camera's height over the road: given, or the body's plus the camera's offset above it.
        self.height_m = float(height_m) if height_m is not None else cfg.body_height_m + self.T_body_cam[2, 3]
        self._prev: np.ndarray | None = None
        self._steps = 0
        self.last_rotation_covariance = np.zeros((3, 3))

    def reset(self) -> None:
        self._prev, self._steps = None, 0

    def step(self, image: np.ndarray | None, rotvec_prev_curr: np.ndarray, rotation_sigma_rad_cam: np.ndarray | None = None) -> np.ndarray:
        """The row of the step; with rotation_sigma_rad_cam (3,), the sigma of a rotation known
        less well than the gyro's (the camera's own, per camera axis), last_rotation_covariance
        (3, 3) is what that rotation's error brings into the translation (body frame; zeros
        otherwise)."""
        self.last_rotation_covariance = np.zeros((3, 3))
        out = np.zeros(VISUAL_PRIOR_FEATURES, np.float32)
        current = None if image is None else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        prev, self._prev = self._prev, current
        if prev is None or current is None or prev.shape != current.shape:
            return out
        self._steps += 1
        pixels_prev, pixels_curr = track_corners(prev, current, self.horizon_row, self.cfg)
        tracked = len(pixels_prev)
        out[VISUAL_QUALITY_COLUMN["tracked_share"]] = tracked / max(self.cfg.corners, 1)
        if tracked < self.cfg.min_inliers:
            return out
        R_body = geometry.so3_exp(np.asarray(rotvec_prev_curr, np.float64))
        R_cam = self.R_cam_body @ R_body @ self.R_cam_body.T
        t_cam, inliers, errors = ground_translation(pixels_prev, pixels_curr, R_cam, self.K, self.n_cam, self.height_m, self.cfg, seed=self._steps)
        if t_cam is None:
            return out
        # T_body = T_body_cam T_cam T_cam_body: t_body = R_bc t_cam + t_bc - R_body t_bc.
        R_bc, t_bc = self.T_body_cam[:3, :3], self.T_body_cam[:3, 3]
        out[:3] = R_bc @ t_cam + t_bc - R_body @ t_bc
        if rotation_sigma_rad_cam is not None:
            # The rotation's error, into t_body: through the road solve (translation_shift_per_rotation_sigma) and the lever arm t_bc.
            rows_cam = translation_shift_per_rotation_sigma(pixels_prev, pixels_curr, R_cam, self.K, self.n_cam, self.height_m, inliers, rotation_sigma_rad_cam)
            lever = np.stack([R_bc @ R_cam @ geometry.skew(np.eye(3)[k] * rotation_sigma_rad_cam[k]) @ R_bc.T @ t_bc for k in range(3)])
            rows_body = rows_cam @ R_bc.T - lever  # (3, 3): row k, t_body's change for axis k
            self.last_rotation_covariance = rows_body.T @ rows_body
        count = int(inliers.sum())
        out[VISUAL_INLIER_SHARE] = count / tracked
        out[VISUAL_QUALITY_COLUMN["log_inliers"]] = np.log1p(count)
        out[VISUAL_QUALITY_COLUMN["residual_px"]] = float(np.sqrt(np.mean(errors[inliers] ** 2)))
        return out


def sequence_visual_priors(seq: Sequence, rot_priors: np.ndarray, cfg: VisualPriorConfig = VisualPriorConfig()) -> np.ndarray:
    """(N, 7) float32: row i is the prior of the motion from frame i - 1 to frame i (zeros for
    frame 0 and where an image is missing), given the gyro rotations of the same steps."""
    cal = seq.calibration
    if cal.camera is None or cal.T_body_cam is None:
        raise ValueError(f"sequence {seq.name} has no camera calibration (intrinsics and T_body_cam) for the visual prior")
    prior = VisualTranslationPrior(cal.camera, cal.T_body_cam, cfg)
    return np.stack([prior.step(frame.image, rot_priors[i]) for i, frame in enumerate(seq.frames)])


def with_failures(prior: torch.Tensor, share: float) -> torch.Tensor:
    """Training augmentation: priors (..., 7) with `share` of the steps, drawn at random, turned
    into failed ones, as the solve returns them when too few corners agree (zeros but for the
    share of corners tracked). In the training drives every dark drive is rainy too and every
    failure falls in the dark, so without it the filter can learn "dark: drop" from the image
    instead of "failed: drop" from the prior's quality."""
    failed = torch.rand(prior.shape[:-1], device=prior.device) < share  # (...,)
    kept_columns = torch.zeros(prior.shape[-1], dtype=prior.dtype, device=prior.device)
    kept_columns[VISUAL_QUALITY_COLUMN["tracked_share"]] = 1.0
    return torch.where(failed[..., None], prior * kept_columns, prior)


def visual_prior_features(prior: torch.Tensor) -> torch.Tensor:
    """(..., VISUAL_PRIOR_FEATURES) network input from priors [t, quality], scaled to about unit size."""
    scale = torch.tensor([1.0, 1.0, 1.0, 1.0, 0.2, 1.0, 1.0], device=prior.device, dtype=prior.dtype)
    return prior * scale
