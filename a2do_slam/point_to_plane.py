"""Point-to-plane geometry shared by KISS-ICP's covariance (backend.kiss_icp_source) and the
LiDAR's standstill test (a2do_slam.datasets.standstill): local planes of a point cloud, the
Gauss-Newton Jacobian of point-to-plane residuals, the covariance of a fit, and a small
point-to-plane alignment of a scan to a fixed reference scan.

Tangent order is rotation first, as in GTSAM's Pose3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from a2do_slam import geometry
from backend.mapping import voxel_keys

# No spinning LiDAR returns from farther (a bound that keeps voxel keys inside their 21 bits an axis).
MAX_EXTENT_M = 1000.0


def surface_variation(neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals (M, 3) and surface variation (M,) of (M, k, 3) neighbourhoods: lambda_0 / (lambda_0
    + lambda_1 + lambda_2) of their scatter (Pauly et al., 2002), 0 on a plane, 1/3 in a blob."""
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    eigval, eigvec = np.linalg.eigh(np.einsum("mki,mkj->mij", centred, centred))
    variation = eigval[:, 0] / np.maximum(eigval.sum(axis=1), 1e-12)
    return eigvec[:, :, 0], variation  # the smallest eigenvalue's direction is the normal


def jacobian(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(M, 6) derivative of the residuals n_i . p_i by a small motion [rotation, translation] of
    the points (M, 3), their planes' normals (M, 3) in the same frame: [(p x n)^T, n^T]."""
    return np.hstack([np.cross(points, normals), normals])


def covariance(J: np.ndarray, sigma2: float) -> np.ndarray:
    """sigma2 (J^T J)^-1 (6x6) with a floor on the eigenvalues: a direction nothing constrains gets
    a huge variance, not the zero a pseudo-inverse would give it."""
    eigval, eigvec = np.linalg.eigh(J.T @ J)
    eigval = np.maximum(eigval, eigval[-1] * 1e-12)
    return sigma2 * (eigvec / eigval) @ eigvec.T


def constraint_share(points: np.ndarray, normals: np.ndarray) -> float:
    """How well pairs, points (M, 3) on planes with normals (M, 3), hold the least constrained
    motion: the smallest eigenvalue of the mean of n n^T (translations) and of (p/|p| x n)(p/|p| x
    n)^T (rotations), each as if that share of the pairs faced that direction squarely. The
    simulated streets' first scans give 0.095-0.14, KITTI 07's 0.15; open ground 0.0002 (its
    normals' noise alone holds a drive along it or a turn), a tunnel as little along it. A covariance from J^T J counts such noise as constraint."""
    if len(points) == 0:
        return 0.0
    lever = np.cross(points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-9), normals)
    weakest_translation = np.linalg.eigvalsh(normals.T @ normals / len(normals))[0]
    weakest_rotation = np.linalg.eigvalsh(lever.T @ lever / len(lever))[0]
    return float(min(weakest_translation, weakest_rotation))


@dataclass(frozen=True)
class Alignment:
    """A scan's pose in the reference scan's frame (R, t: p_ref = R p + t), the marginal sigmas
    of its fit (rotation rad (3,), translation m (3,)), the pairs it used and their RMS residual,
    and the weakest direction's share of them (constraint_share)."""

    R: np.ndarray
    t: np.ndarray
    rot_sigma_rad: np.ndarray
    trans_sigma_m: np.ndarray
    pairs: int
    residual_rms_m: float
    constraint_share: float

    @property
    def angle_rad(self) -> float:
        return float(np.linalg.norm(geometry.so3_log(self.R)))


def first_point_per_voxel(points_xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """The first point (in scan order) of each voxel_m cube that holds any, (N', 3) float64
    (backend.mapping.voxel_downsample gives their centroids instead); points that are not finite
    or lie beyond MAX_EXTENT_M are left out."""
    xyz = np.asarray(points_xyz[:, :3], dtype=np.float64)
    xyz = xyz[np.all(np.abs(xyz) < MAX_EXTENT_M, axis=1)]  # NaN compares false too
    _, first = np.unique(voxel_keys(xyz, voxel_m), return_index=True)
    return xyz[np.sort(first)]


class PlaneReference:
    """A scan's planar points with their normals, for aligning later scans to it.

    A point counts where its `neighbours` nearest points (within `max_neighbour_m`) have a surface
    variation under `max_surface_variation`: a wall, the road, a car's side; not foliage, rain
    drops or a corner.
    """

    def __init__(self, points_xyz: np.ndarray, voxel_m: float = 0.2, neighbours: int = 10,
                 max_neighbour_m: float = 1.0, max_surface_variation: float = 0.02):
        xyz = first_point_per_voxel(points_xyz, voxel_m)
        k = min(neighbours, len(xyz))
        if k < 3:
            self.points, self.normals = np.zeros((0, 3)), np.zeros((0, 3))
        else:
            dist, idx = cKDTree(xyz).query(xyz, k=k)
            normals, variation = surface_variation(xyz[idx])  # (N', k, 3) neighbourhoods
            planar = (variation < max_surface_variation) & (dist[:, -1] < max_neighbour_m)
            self.points, self.normals = xyz[planar], normals[planar]
        self._tree = cKDTree(self.points) if len(self.points) else None

    def __len__(self) -> int:
        return len(self.points)

    def align(self, points_xyz: np.ndarray, R: np.ndarray | None = None, t: np.ndarray | None = None,
              max_pair_m: float = 0.5, max_residual_m: float = 0.1, iterations: int = 10) -> Alignment | None:
        """Point-to-plane Gauss-Newton of points (N, 3) onto the reference from (R, t) (identity);
        pairs farther apart than max_pair_m, or off their plane by more than max_residual_m
        (something that moved, or no surface there), are left out. None with fewer than 6 pairs."""
        if self._tree is None:
            return None
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
        for _ in range(iterations):
            moved = points_xyz @ R.T + t
            dist, idx = self._tree.query(moved, distance_upper_bound=max_pair_m)
            paired = np.isfinite(dist)
            p, q, n = moved[paired], self.points[idx[paired]], self.normals[idx[paired]]
            residual = np.einsum("mi,mi->m", p - q, n)
            inside = np.abs(residual) < max_residual_m
            if inside.sum() < 6:
                return None
            p, n, residual = p[inside], n[inside], residual[inside]
            J = jacobian(p, n)
            step = -np.linalg.lstsq(J, residual, rcond=None)[0]  # [rotation, translation]
            dR = geometry.so3_exp(step[:3])
            R, t = dR @ R, dR @ t + step[3:]
            if np.linalg.norm(step) < 1e-7:
                break
        sigma2 = float(np.mean(residual**2))
        sigmas = np.sqrt(np.diag(covariance(J, sigma2)))
        return Alignment(R, t, sigmas[:3], sigmas[3:], int(len(residual)), float(np.sqrt(sigma2)), constraint_share(p, n))
