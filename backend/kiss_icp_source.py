"""KISS-ICP (kiss_icp 1.3 as a library) as a geometric odometry source.

The adapter runs KISS-ICP's own steps (deskew, voxelise, adaptive threshold, point-to-point ICP
against the local voxel map, map update) and, before the map takes the new scan, measures the fit:
each registered source point is matched to its nearest map point and a plane is fitted to that
point's map neighbours. The covariance is the point-to-plane Gauss-Newton one,
    cov = sigma2 * (sum_i J_i^T J_i)^-1 * covariance_scale,   J_i = n_i^T R [-[p_i]x, I],
with sigma2 the mean squared point-to-plane residual of the inliers. It grows where the geometry
leaves a direction unconstrained (a tunnel, a flat field) and where the fit is poor. Rotation
comes first, as in GTSAM's Pose3 tangent. A neighbourhood that is no plane (fog's backscatter,
foliage, a corner) has a "normal" that points anywhere and seems to constrain every direction:
with `covariance_max_surface_variation` only planar neighbourhoods count, and in fog that leaves
the road and the walls along it, which do not hold the forward motion. Where the scan reaches
less far than a clear one, the sigma can also be widened by factors per DoF fitted on simulated
drives (`sigma_factors`, backend.icp_sigma).

Deskewing needs per-point times that differ: equal times abort KISS-ICP, so a frame without
valid times is registered without deskewing.
"""

from __future__ import annotations

import logging

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP
from scipy.spatial import cKDTree

from a2do_slam import geometry, point_to_plane
from a2do_slam.config import KissIcpConfig
from a2do_slam.types import Frame, Motion

log = logging.getLogger(__name__)

SOURCE_NAME = "icp"
MIN_POINTS = 100


def kiss_config(config: KissIcpConfig, deskew: bool) -> KISSConfig:
    kc = KISSConfig()
    kc.data.max_range = config.max_range_m
    kc.data.min_range = config.min_range_m
    kc.data.deskew = deskew
    kc.mapping.voxel_size = config.voxel_size_m
    kc.mapping.max_points_per_voxel = config.max_points_per_voxel
    kc.registration.max_num_threads = config.max_threads
    return kc


def scan_reach_m(xyz: np.ndarray, quantile: float) -> float:
    """How far the scan sees: the `quantile` quantile of its ranges (m), points (N, 3)."""
    return float(np.quantile(np.linalg.norm(xyz, axis=1), quantile))


def reach_shortfall(reach_m: float | np.ndarray, full_reach_m: float) -> np.ndarray:
    """full_reach_m / reach_m, at least 1 (a scan that reaches as far as a full one falls short
    by nothing); of one reach or of an array of them."""
    return np.maximum(1.0, full_reach_m / np.maximum(reach_m, 1e-3))


def sigma_factors(reach_m: float | np.ndarray, config: KissIcpConfig) -> np.ndarray:
    """Factors on the sigma per DoF, (6,) for one reach or (N, 6) for (N,) of them:
    (full_reach_m / reach_m) ** reach_exponent below a full scan's reach, 1 beyond it."""
    shortfall = np.asarray(reach_shortfall(reach_m, config.full_reach_m))
    return shortfall[..., None] ** np.asarray(config.reach_exponent)


def point_to_plane_covariance(
    source_world: np.ndarray, source_local: np.ndarray, R_world_curr: np.ndarray, map_points: np.ndarray,
    max_distance_m: float, neighbours: int, max_surface_variation: float = 0.0, workers: int = 1,
) -> tuple[np.ndarray, dict]:
    """Covariance (6x6, rotation first) of the registered pose from its point-to-plane fit, over
    the correspondences whose map neighbourhood is a plane (surface variation at most
    max_surface_variation; 0 takes every one); the neighbour search on `workers` threads (-1:
    every core; the same neighbours)."""
    # Midpoint splits without shrunk node boxes, 64 points a leaf: two fifths of the default
    # tree's build time on a local map of 76k points, the same exact neighbours (bench.icp_covariance_tree).
    tree = cKDTree(map_points, leafsize=64, balanced_tree=False, compact_nodes=False)
    k = min(neighbours, len(map_points))
    dist, idx = tree.query(source_world, k=k, distance_upper_bound=max_distance_m, workers=workers)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    inlier = np.isfinite(dist[:, 0]) & np.all(idx < len(map_points), axis=1)
    nb = map_points[idx[inlier]]  # (M, k, 3) neighbours of each inlier
    normals, variation = point_to_plane.surface_variation(nb)
    planar = variation <= max_surface_variation if max_surface_variation > 0 else np.ones(len(nb), dtype=bool)
    counts = {"inliers": int(inlier.sum()), "planar": int(planar.sum())}
    if planar.sum() < MIN_POINTS:
        return np.diag([1.0, 1.0, 1.0, 100.0, 100.0, 100.0]), counts
    source_world, source_local = source_world[inlier][planar], source_local[inlier][planar]
    nb, normals = nb[planar], normals[planar]
    residual = np.einsum("mi,mi->m", source_world - nb[:, 0], normals)
    # J = n^T R [-[p]x, I] = [ (p x (R^T n))^T , (R^T n)^T ] with n in the world frame.
    J = point_to_plane.jacobian(source_local, normals @ R_world_curr)  # (M, 6)
    sigma2 = float(np.mean(residual**2))
    cov = point_to_plane.covariance(J, sigma2)
    return cov, {**counts, "residual_rms_m": float(np.sqrt(sigma2))}


class KissIcpOdometry:
    """`step(frame) -> Motion | None`: KISS-ICP's motion of the body since the previous frame.

    Returns None on the first frame and on frames with too few points (skipped with a warning;
    the next valid frame then gives the motion since the last registered one).
    """

    name = SOURCE_NAME

    def __init__(self, config: KissIcpConfig | None = None, T_body_lidar: np.ndarray | None = None):
        self.config = config or KissIcpConfig()
        self.T_body_lidar = np.eye(4) if T_body_lidar is None else T_body_lidar
        self._with_deskew = KissICP(kiss_config(self.config, deskew=self.config.deskew))
        self._without_deskew_pre = KissICP(kiss_config(self.config, deskew=False)).preprocessor
        self.icp = self._with_deskew
        self.frames_registered = 0
        self.last_stamp_ns: int | None = None
        self.poses_T_map_lidar: list[np.ndarray] = []

    def _timestamps(self, frame: Frame) -> np.ndarray | None:
        times = frame.point_times_s
        if not self.config.deskew or times is None or len(times) != len(frame.points):
            return None
        times = np.asarray(times, dtype=np.float64)
        if not np.all(np.isfinite(times)) or np.ptp(times) <= 0.0:
            return None
        return times

    def step(self, frame: Frame) -> Motion | None:
        points = frame.points
        if points is None or len(points) < MIN_POINTS:
            log.warning("kiss-icp: frame %d has %d points; skipped", frame.index, 0 if points is None else len(points))
            return None
        xyz = np.ascontiguousarray(points[:, :3], dtype=np.float64)
        icp = self.icp
        times = self._timestamps(frame)
        # Motion compensation (only with valid per-point times), then KISS-ICP's two voxel grids.
        if times is not None:
            deskewed = icp.preprocessor.preprocess(xyz, times, icp.last_delta)
        else:
            deskewed = self._without_deskew_pre.preprocess(xyz, np.zeros(0), icp.last_delta)
        source, frame_downsample = icp.voxelize(deskewed)
        if len(source) < MIN_POINTS:
            log.warning("kiss-icp: frame %d has %d points after range filtering; skipped", frame.index, len(source))
            return None
        sigma = icp.adaptive_threshold.get_threshold()
        initial_guess = icp.last_pose @ icp.last_delta
        first = icp.local_map.empty()
        new_pose = initial_guess if first else icp.registration.align_points_to_map(
            points=source, voxel_map=icp.local_map, initial_guess=initial_guess,
            max_correspondance_distance=3 * sigma, kernel=sigma,
        )
        motion = None
        if not first:
            cov, diag = point_to_plane_covariance(
                geometry.transform_points(new_pose, source), source, new_pose[:3, :3],
                icp.local_map.point_cloud(), 3 * sigma, self.config.covariance_neighbours,
                self.config.covariance_max_surface_variation, workers=self.config.max_threads or -1,
            )
            T_prev_curr_lidar = geometry.inverse(icp.last_pose) @ new_pose
            # Into the body frame: T_prev_curr_body = T_body_lidar T_lidar T_lidar_body.
            T_lidar_body = geometry.inverse(self.T_body_lidar)
            T_prev_curr = self.T_body_lidar @ T_prev_curr_lidar @ T_lidar_body
            Ad = adjoint(self.T_body_lidar)
            cov_body = Ad @ cov @ Ad.T * self.config.covariance_scale
            # Wider where the scan does not reach as far as a clear one (factors per DoF).
            reach_m = scan_reach_m(xyz, self.config.reach_quantile)
            factors = sigma_factors(reach_m, self.config)
            cov_body = factors[:, None] * cov_body * factors[None, :]
            diag.update({
                "threshold_m": float(sigma), "source_points": int(len(source)), "deskewed": times is not None,
                "reach_m": reach_m, "sigma_factors": factors.tolist(),
            })
            motion = Motion(T_prev_curr, cov_body, SOURCE_NAME, int(frame.stamp_ns), diag)
        # KISS-ICP's update step: threshold model, local map, constant-velocity prediction.
        icp.adaptive_threshold.update_model_deviation(np.linalg.inv(initial_guess) @ new_pose)
        icp.local_map.update(frame_downsample, new_pose)
        icp.last_delta = np.linalg.inv(icp.last_pose) @ new_pose
        icp.last_pose = new_pose
        self.poses_T_map_lidar.append(new_pose)
        self.frames_registered += 1
        self.last_stamp_ns = int(frame.stamp_ns)
        return motion


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of a pose in rotation-first tangent order: maps a tangent vector at the identity of
    frame b into frame a for T = T_a_b."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = geometry.skew(t) @ R
    return Ad
