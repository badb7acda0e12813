"""A trajectory: poses T_world_body, keyed by stamps_ns and/or frame indices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from a2do_slam import geometry


@dataclass
class Trajectory:
    """Poses (N, 4, 4) float64 T_world_body with (N,) int64 stamps_ns and/or (N,) frame_indices.

    At least one key is present; a KITTI file without times has only frame indices.
    """

    poses_T_world_body: np.ndarray
    stamps_ns: np.ndarray | None = None
    frame_indices: np.ndarray | None = None

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses_T_world_body, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must have shape (N, 4, 4), got {poses.shape}")
        self.poses_T_world_body = poses
        n = poses.shape[0]
        if self.stamps_ns is not None:
            self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
            if self.stamps_ns.shape[0] != n:
                raise ValueError(f"{self.stamps_ns.shape[0]} stamps for {n} poses")
        if self.frame_indices is not None:
            self.frame_indices = np.asarray(self.frame_indices, dtype=np.int64).reshape(-1)
            if self.frame_indices.shape[0] != n:
                raise ValueError(f"{self.frame_indices.shape[0]} frame indices for {n} poses")
        if self.stamps_ns is None and self.frame_indices is None:
            self.frame_indices = np.arange(n, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.poses_T_world_body.shape[0])

    @property
    def positions_xyz(self) -> np.ndarray:
        return self.poses_T_world_body[:, :3, 3]

    @property
    def orientations_quat_wxyz(self) -> np.ndarray:
        return geometry.rotation_to_quat_wxyz(self.poses_T_world_body[:, :3, :3])

    @property
    def distances_m(self) -> np.ndarray:
        """Path length travelled up to each pose, starting at 0."""
        steps = np.linalg.norm(np.diff(self.positions_xyz, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def path_length_m(self) -> float:
        return float(self.distances_m[-1]) if len(self) else 0.0

    def select(self, index: np.ndarray | slice) -> "Trajectory":
        return Trajectory(
            self.poses_T_world_body[index],
            None if self.stamps_ns is None else self.stamps_ns[index],
            None if self.frame_indices is None else self.frame_indices[index],
        )

    def transformed(self, T_new_world: np.ndarray, scale: float = 1.0) -> "Trajectory":
        """The trajectory expressed in another world frame: p' = s R p + t, R' = R R_pose."""
        poses = self.poses_T_world_body.copy()
        poses[:, :3, 3] *= scale
        poses = T_new_world[None] @ poses
        return Trajectory(poses, self.stamps_ns, self.frame_indices)

    def interpolate(self, stamps_ns: np.ndarray) -> "Trajectory":
        """Poses at the given stamps (linear in position, slerp in rotation), inside the span only."""
        if self.stamps_ns is None:
            raise ValueError("interpolation needs a trajectory with stamps")
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        if np.any(stamps_ns < self.stamps_ns[0]) or np.any(stamps_ns > self.stamps_ns[-1]):
            raise ValueError("stamps outside the trajectory's time span")
        hi = np.clip(np.searchsorted(self.stamps_ns, stamps_ns, side="left"), 1, len(self) - 1)
        lo = hi - 1
        span = (self.stamps_ns[hi] - self.stamps_ns[lo]).astype(np.float64)
        alpha = np.where(span > 0, (stamps_ns - self.stamps_ns[lo]) / np.where(span > 0, span, 1.0), 0.0)
        alpha = np.clip(alpha, 0.0, 1.0)
        p = self.positions_xyz
        positions = p[lo] + alpha[:, None] * (p[hi] - p[lo])
        q = self.orientations_quat_wxyz
        quats = geometry.slerp_quat_wxyz(q[lo], q[hi], alpha)
        poses = np.tile(np.eye(4), (len(stamps_ns), 1, 1))
        poses[:, :3, :3] = geometry.quat_wxyz_to_rotation(quats)
        poses[:, :3, 3] = positions
        return Trajectory(poses, stamps_ns, None)
