"""The global map: keyframe scans, kept voxel-downsampled in their own body frame, assembled in
the world with the latest (optimised) poses. A loop closure that moves the poses moves the map
with them the next time it is built."""

from __future__ import annotations

import numpy as np

from a2do_slam import geometry


def voxel_downsample(points_xyz: np.ndarray, voxel_m: float, values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """One point per occupied voxel (the centroid), and the mean of `values` (N, C) per voxel."""
    if len(points_xyz) == 0:
        return points_xyz.reshape(0, 3), None if values is None else values.reshape(0, values.shape[1])
    # One int64 key per voxel (21 bits per axis), then per-voxel sums by bincount.
    cells = np.floor(points_xyz / voxel_m).astype(np.int64) + (1 << 20)
    keys = (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    centroids = np.stack([np.bincount(inverse, points_xyz[:, j], len(counts)) for j in range(3)], axis=1) / counts[:, None]
    mean_values = None
    if values is not None:
        mean_values = np.stack([np.bincount(inverse, values[:, j], len(counts)) for j in range(values.shape[1])], axis=1) / counts[:, None]
    return centroids, mean_values


class KeyframeMap:
    """Scans per keyframe (body frame, downsampled, optional RGB) and the map they make."""

    def __init__(self, scan_voxel_m: float = 0.5, max_range_m: float = 60.0):
        self.scan_voxel_m = scan_voxel_m
        self.max_range_m = max_range_m
        self._scans: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}

    def __len__(self) -> int:
        return len(self._scans)

    def add(self, keyframe: int, points_xyz_body: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
        if points_xyz_body is None or len(points_xyz_body) == 0:
            return
        xyz = np.asarray(points_xyz_body[:, :3], dtype=np.float64)
        keep = np.linalg.norm(xyz, axis=1) <= self.max_range_m
        xyz = xyz[keep]
        colors = None if colors_rgb is None else np.asarray(colors_rgb, dtype=np.float64)[keep]
        xyz, colors = voxel_downsample(xyz, self.scan_voxel_m, colors)
        self._scans[int(keyframe)] = (xyz.astype(np.float32), None if colors is None else colors.astype(np.float32))

    def build(self, poses_T_world_body: dict[int, np.ndarray] | np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray | None]:
        """(M, 3) world points and (M, 3) uint8 colours (None unless every scan has colours)."""
        clouds, colors = [], []
        for k, (xyz, rgb) in self._scans.items():
            if k >= len(poses_T_world_body) if isinstance(poses_T_world_body, np.ndarray) else k not in poses_T_world_body:
                continue
            clouds.append(geometry.transform_points(poses_T_world_body[k], xyz.astype(np.float64)))
            colors.append(rgb)
        if not clouds:
            return np.zeros((0, 3)), None
        xyz = np.vstack(clouds)
        rgb = np.vstack(colors) if all(c is not None for c in colors) else None
        xyz, rgb = voxel_downsample(xyz, voxel_m, rgb)
        return xyz, None if rgb is None else np.clip(np.round(rgb), 0, 255).astype(np.uint8)
