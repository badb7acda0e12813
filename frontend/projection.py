"""The data processor: spherical projection of a scan into vertex and normal images
(RangeNet++ style), RGB normalisation and resizing, and IMU resampling, all as tensors."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

# ImageNet statistics, the usual normalisation for ResNet encoders.
RGB_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
RGB_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
IMU_ACCEL_SCALE_M_S2 = 9.81
IMU_GYRO_SCALE_RAD_S = 1.0


@dataclass(frozen=True)
class ProjectionConfig:
    height: int = 64
    width: int = 1024
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0
    max_range_m: float = 120.0


def spherical_projection(points: np.ndarray, cfg: ProjectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Vertex image (H, W, 3) float32 (x, y, z per pixel, 0 where empty) and mask (H, W) bool.

    Column 0 looks backwards and columns advance clockwise (KITTI's Velodyne order); row 0 is
    the top of the field of view. Where several points fall in a pixel the nearest wins.
    """
    H, W = cfg.height, cfg.width
    vertex = np.zeros((H, W, 3), np.float32)
    mask = np.zeros((H, W), bool)
    if points is None or len(points) == 0:
        return vertex, mask
    xyz = points[:, :3].astype(np.float32)
    r = np.linalg.norm(xyz, axis=1)
    keep = (r > 1e-3) & (r < cfg.max_range_m)
    xyz, r = xyz[keep], r[keep]
    yaw = np.arctan2(xyz[:, 1], xyz[:, 0])
    pitch = np.arcsin(np.clip(xyz[:, 2] / r, -1.0, 1.0))
    fov_up, fov_down = np.radians(cfg.fov_up_deg), np.radians(cfg.fov_down_deg)
    u = np.floor(0.5 * (1.0 - yaw / np.pi) * W).astype(np.int64) % W
    v = np.floor((fov_up - pitch) / (fov_up - fov_down) * H).astype(np.int64)
    inside = np.flatnonzero((v >= 0) & (v < H))
    order = inside[np.argsort(-r[inside])]  # far first, so the nearest point is written last
    pixel = v[order] * W + u[order]  # (M,) into the flattened image
    flat = vertex.reshape(H * W, 3)
    for axis in range(3):  # one axis at a time: a 1-D scatter, several times faster than one of rows
        flat[pixel, axis] = xyz[order, axis]
    mask.reshape(H * W)[pixel] = True
    return vertex, mask


def normals_from_vertex(vertex: np.ndarray, mask: np.ndarray, one_sided: bool = False) -> np.ndarray:
    """Normal image (H, W, 3): cross product of the horizontal and vertical neighbour
    differences, oriented towards the sensor; zero where a neighbour is missing (with
    `one_sided`, where both horizontal or both vertical ones are: a missing one is replaced by
    the pixel itself)."""
    right = np.roll(vertex, -1, axis=1)
    left = np.roll(vertex, 1, axis=1)
    down = np.pad(vertex[1:], ((0, 1), (0, 0), (0, 0)))
    up = np.pad(vertex[:-1], ((1, 0), (0, 0), (0, 0)))
    m_right, m_left = np.roll(mask, -1, axis=1), np.roll(mask, 1, axis=1)
    m_down = np.pad(mask[1:], ((0, 1), (0, 0)))
    m_up = np.pad(mask[:-1], ((1, 0), (0, 0)))
    if one_sided:
        right, left = np.where(m_right[..., None], right, vertex), np.where(m_left[..., None], left, vertex)
        down, up = np.where(m_down[..., None], down, vertex), np.where(m_up[..., None], up, vertex)
        m_right = m_left = m_right | m_left
        m_down = m_up = m_down | m_up
    n = np.cross(right - left, down - up)  # (H, W, 3)
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)  # (H, W)
    valid = mask & m_right & m_left & m_down & m_up & (norm > 1e-9)
    n /= np.maximum(norm, 1e-9)[..., None]
    np.copyto(n, 0.0, where=~valid[..., None])
    # Towards the sensor: turned where it points away from it (n . p > 0).
    away = nx * vertex[..., 0] + ny * vertex[..., 1] + nz * vertex[..., 2] > 0
    n *= np.where(away, np.float32(-1.0), np.float32(1.0))[..., None]
    return n.astype(np.float32, copy=False)


def lidar_tensor(points: np.ndarray | None, cfg: ProjectionConfig) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """(vertex (3, H, W), normal (3, H, W)) tensors scaled for the network, and whether the scan
    had any point. Vertex coordinates are divided by the max range."""
    vertex, mask = spherical_projection(points if points is not None else np.zeros((0, 4), np.float32), cfg)
    normal = normals_from_vertex(vertex, mask)
    v = torch.from_numpy(np.ascontiguousarray(vertex.transpose(2, 0, 1) / cfg.max_range_m))
    n = torch.from_numpy(np.ascontiguousarray(normal.transpose(2, 0, 1)))
    return v, n, bool(mask.any())


def rgb_tensor(image: np.ndarray | None, height: int, width: int) -> tuple[torch.Tensor, bool]:
    """(3, height, width) normalised RGB, and whether there was an image (zeros when not)."""
    if image is None:
        return torch.zeros(3, height, width), False
    resized = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    normed = (resized - RGB_MEAN) / RGB_STD
    return torch.from_numpy(np.ascontiguousarray(normed.transpose(2, 0, 1))), True


def imu_tensor(stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t0_ns: int, t1_ns: int, count: int) -> tuple[torch.Tensor, bool]:
    """The IMU samples of (t0, t1] resampled to `count` evenly spaced instants by linear
    interpolation and normalised: (count, 6) = gyro / 1 rad/s, accel / g. Zeros without samples."""
    if len(stamps_ns) == 0:
        return torch.zeros(count, 6), False
    t = np.linspace(t0_ns, t1_ns, count + 1)[1:]
    s = stamps_ns.astype(np.float64)
    g = np.stack([np.interp(t, s, gyro[:, k]) for k in range(3)], axis=1) / IMU_GYRO_SCALE_RAD_S
    a = np.stack([np.interp(t, s, accel[:, k]) for k in range(3)], axis=1) / IMU_ACCEL_SCALE_M_S2
    return torch.from_numpy(np.concatenate([g, a], axis=1).astype(np.float32)), True


def frame_inputs(
    frame, prev_stamp_ns: int | None, lidar: ProjectionConfig, rgb_hw: tuple[int, int], imu_samples: int, R_net_imu: np.ndarray | None = None,
) -> dict[str, torch.Tensor]:
    """One frame's network inputs: vertex, normal (3, H, W), rgb (3, h, w), imu (S, 6) over
    (prev_stamp, stamp] (the 0.1 s before a first frame) with its axes turned by R_net_imu (3, 3)
    into the network's frame (None: as the IMU measured them), and present (3,) for
    lidar/visual/imu."""
    vertex, normal, has_lidar = lidar_tensor(frame.points, lidar)
    rgb, has_image = rgb_tensor(frame.image, *rgb_hw)
    t0 = prev_stamp_ns if prev_stamp_ns is not None else frame.stamp_ns - 100_000_000
    gyro, accel = frame.imu.gyro_rad_s, frame.imu.accel_m_s2
    if R_net_imu is not None and not np.array_equal(R_net_imu, np.eye(3)):
        gyro, accel = gyro @ np.asarray(R_net_imu).T, accel @ np.asarray(R_net_imu).T  # (N, 3) each
    imu, has_imu = imu_tensor(frame.imu.stamps_ns, gyro, accel, t0, frame.stamp_ns, imu_samples)
    return {"vertex": vertex, "normal": normal, "rgb": rgb, "imu": imu, "present": torch.tensor([has_lidar, has_image, has_imu], dtype=torch.float32)}
