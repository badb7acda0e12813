"""The global map: keyframe scans, kept voxel-downsampled in their own body frame, assembled in
the world with the latest (optimised) poses. A loop closure that moves the poses moves the map
with them the next time it is built."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from a2do_slam import geometry
from backend.scan_store import ScanStore


def voxel_downsample(points_xyz: np.ndarray, voxel_m: float, values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """One point per occupied voxel (the centroid), and the mean of `values` (N, C) per voxel."""
    if len(points_xyz) == 0:
        return points_xyz.reshape(0, 3), None if values is None else values.reshape(0, values.shape[1])
    # One scan at once: VoxelAccumulator's sums and means without its merging (the same bits).
    keys, inverse, counts = np.unique(voxel_keys(points_xyz, voxel_m), return_inverse=True, return_counts=True)

    def means(columns: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(inverse, column, len(keys)) for column in columns.T], axis=1) / counts[:, None]

    return means(points_xyz), None if values is None else means(values)


def voxel_keys(points_xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """One int64 key per voxel: 21 bits per axis."""
    cells = np.floor(points_xyz / voxel_m).astype(np.int64) + (1 << 20)
    return (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]


def camera_colors(points_xyz_body: np.ndarray, image: np.ndarray, T_body_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points the camera sees (in front, inside the image) and their RGB: (mask (N,) bool,
    (M, 3) float colours of the nearest pixel)."""
    p_cam = geometry.transform_points(geometry.inverse(T_body_cam), points_xyz_body[:, :3].astype(np.float64))
    z = p_cam[:, 2]
    front = z > 0.5
    uv = np.full((len(p_cam), 2), -1.0)
    uv[front] = (p_cam[front, :2] / z[front, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    h, w = image.shape[:2]
    seen = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return seen, image[v[seen], u[seen]].astype(np.float64)


class VoxelAccumulator:
    """Per-voxel sums and counts merged chunk by chunk, so that a map of many scans is
    downsampled without holding all their points at once."""

    def __init__(self, voxel_m: float, channels: int):
        self.voxel_m = voxel_m
        self._keys = np.zeros(0, np.int64)
        self._sums = np.zeros((0, channels))
        self._counts = np.zeros(0, np.int64)

    def add(self, points_xyz: np.ndarray, values: np.ndarray | None = None) -> None:
        """points (N, 3) and optional values (N, C - 3) to average per voxel with them."""
        rows = points_xyz if values is None else np.hstack([points_xyz, values])
        keys = np.concatenate([self._keys, voxel_keys(points_xyz, self.voxel_m)])
        rows = np.vstack([self._sums, rows])
        counts = np.concatenate([self._counts, np.ones(len(points_xyz), np.int64)])
        self._keys, inverse = np.unique(keys, return_inverse=True)
        self._sums = np.stack([np.bincount(inverse, rows[:, j], len(self._keys)) for j in range(rows.shape[1])], axis=1)
        self._counts = np.bincount(inverse, counts, len(self._keys)).astype(np.int64)

    def __len__(self) -> int:
        return len(self._keys)

    def means(self) -> np.ndarray:
        """(M, C) the mean of every occupied voxel, in key order."""
        return self._sums / np.maximum(self._counts, 1)[:, None]


class KeyframeMap:
    """Scans per keyframe (body frame, downsampled, optional RGB) and the map they make. The scans
    live in a ScanStore: in memory by default, on disk for long drives."""

    def __init__(self, scan_voxel_m: float = 0.5, max_range_m: float = 60.0, store: ScanStore | None = None, build_chunk: int = 50):
        self.scan_voxel_m = scan_voxel_m
        self.max_range_m = max_range_m
        self.store = store if store is not None else ScanStore()
        self.build_chunk = build_chunk

    def __len__(self) -> int:
        return len(self.store)

    def add(
        self, keyframe: int, points_xyz_body: np.ndarray, colors_rgb: np.ndarray | None = None,
        point_times_s: np.ndarray | None = None, deskew: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> None:
        """The keyframe's scan (N, 3+) in its body frame, cut at max_range_m and kept as the
        centroids of its scan_voxel_m voxels (with their mean colours (N, 3)). Given the points'
        times in the sweep (N,) and `deskew` (points (M, 3), times (M,) -> the points at the
        scan's stamp), each centroid is deskewed at its points' mean time: to first order in the
        motion the centroid of the deskewed points, at the cost of deskewing a few thousand."""
        if points_xyz_body is None or len(points_xyz_body) == 0:
            return
        xyz = np.asarray(points_xyz_body[:, :3], dtype=np.float64)
        keep = np.linalg.norm(xyz, axis=1) <= self.max_range_m
        values = [] if colors_rgb is None else [np.asarray(colors_rgb, dtype=np.float64)[keep]]
        timed = point_times_s is not None and deskew is not None
        if timed:
            values.append(np.asarray(point_times_s, dtype=np.float64)[keep, None])
        xyz, means = voxel_downsample(xyz[keep], self.scan_voxel_m, np.hstack(values) if values else None)
        if timed:
            xyz, means = deskew(xyz, means[:, -1]), means[:, :-1]
        self.store.put(keyframe, xyz if colors_rgb is None else np.hstack([xyz, means]))

    def tiles(self, poses_T_world_body: dict[int, np.ndarray] | np.ndarray, voxel_m: float, tile_m: float = 200.0) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        """The map tile by tile (square ground tiles of about `tile_m`, aligned with the voxel
        grid so that no voxel is split): (M, 3) world points and (M, 3) uint8 colours (None
        unless every scan has colours). A tile reads the scans that can reach it, `build_chunk`
        at a time, so memory holds one tile, not the whole map."""
        if isinstance(poses_T_world_body, np.ndarray):
            keys = [k for k in self.store.keys() if k < len(poses_T_world_body)]
        else:
            keys = [k for k in self.store.keys() if k in poses_T_world_body]
        if not keys:
            return
        colored = all(self.store.columns(k) == 6 for k in keys)
        tile_size = max(1, int(round(tile_m / voxel_m))) * voxel_m
        origin_xy = np.floor((poses_T_world_body[keys[0]][:2, 3] - tile_size / 2) / voxel_m) * voxel_m
        # Which keyframes' scans (cut at max_range_m around their pose) reach which tile.
        members: dict[tuple[int, int], list[int]] = {}
        for k in keys:
            xy = poses_T_world_body[k][:2, 3] - origin_xy
            lo = np.floor((xy - self.max_range_m) / tile_size).astype(int)
            hi = np.floor((xy + self.max_range_m) / tile_size).astype(int)
            for tx in range(lo[0], hi[0] + 1):
                for ty in range(lo[1], hi[1] + 1):
                    members.setdefault((tx, ty), []).append(k)
        for tile in sorted(members):
            accumulator = VoxelAccumulator(voxel_m, 6)
            for start in range(0, len(members[tile]), self.build_chunk):
                chunk = members[tile][start : start + self.build_chunk]
                rows = [self.store.get(k) for k in chunk]
                world = np.vstack([geometry.transform_points(poses_T_world_body[k], r[:, :3].astype(np.float64)) for k, r in zip(chunk, rows)])
                colors = np.vstack([r[:, 3:6].astype(np.float64) if r.shape[1] == 6 else np.zeros((len(r), 3)) for r in rows])
                # Voxel centres decide the tile (a point on a tile edge goes with its voxel).
                centres = (np.floor(world[:, :2] / voxel_m) + 0.5) * voxel_m - origin_xy
                inside = np.all(np.floor(centres / tile_size).astype(int) == tile, axis=1)
                if inside.any():
                    accumulator.add(world[inside], colors[inside])
            if len(accumulator):
                means = accumulator.means()
                yield means[:, :3], np.clip(np.round(means[:, 3:6]), 0, 255).astype(np.uint8) if colored else None

    def build(self, poses_T_world_body: dict[int, np.ndarray] | np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray | None]:
        """The whole map at once: (M, 3) world points and (M, 3) uint8 colours or None."""
        parts = list(self.tiles(poses_T_world_body, voxel_m))
        if not parts:
            return np.zeros((0, 3)), None
        xyz = np.vstack([p[0] for p in parts])
        return xyz, None if parts[0][1] is None else np.vstack([p[1] for p in parts])
