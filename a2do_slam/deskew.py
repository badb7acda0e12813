"""Deskewing: a sweep's points moved to where the sensor was at the scan's stamp, by the
constant-velocity motion over the frame interval (for the loop search and the map, and for the
scans a step without gyro samples aligns)."""

from __future__ import annotations

import numpy as np

from a2do_slam import geometry


def motion_compensate(points_xyz: np.ndarray, times_s: np.ndarray, T_prev_curr: np.ndarray, dt_s: float) -> np.ndarray:
    """The points of a sweep in the sensor frame at the scan's stamp: a point measured t_i after
    the stamp is moved by Exp(s_i xi), the constant-velocity motion over s_i = t_i / dt_s of the
    frame interval (xi = Log(T_prev_curr)), in closed form per point."""
    if dt_s <= 0.0:
        return points_xyz
    omega = geometry.so3_log(T_prev_curr[:3, :3])
    theta = float(np.linalg.norm(omega))
    s = np.asarray(times_s, dtype=np.float64)[:, None] / dt_s  # (N, 1)
    p = np.asarray(points_xyz, dtype=np.float64)
    if theta < 1e-9:
        return p + s * T_prev_curr[:3, 3]
    W = geometry.skew(omega)
    V = np.eye(3) + (1 - np.cos(theta)) / theta**2 * W + (theta - np.sin(theta)) / theta**3 * W @ W
    rho = np.linalg.solve(V, T_prev_curr[:3, 3])  # the twist's translation part
    k = omega / theta
    a = s * theta  # (N, 1) rotation angle of each point's motion
    cos_a, sin_a = np.cos(a), np.sin(a)
    k_cross_p = np.stack([k[1] * p[:, 2] - k[2] * p[:, 1], k[2] * p[:, 0] - k[0] * p[:, 2], k[0] * p[:, 1] - k[1] * p[:, 0]], axis=1)  # (N, 3)
    rotated = p * cos_a + k_cross_p * sin_a + np.outer(p @ k, k) * (1.0 - cos_a)
    wr, wwr = W @ rho, W @ W @ rho
    translation = s * rho + (1 - cos_a) / theta**2 * wr + (a - sin_a) / theta**3 * wwr  # V(s omega) s rho
    return rotated + translation
