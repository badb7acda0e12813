"""Point-to-plane geometry (a2do_slam.point_to_plane): the alignment of a scan to a reference
scan's planes and how well a scene holds each direction, on synthetic scenes whose motion is known."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.point_to_plane import PlaneReference, constraint_share, first_point_per_voxel


def street(rng, points: int = 30_000, noise_m: float = 0.01) -> np.ndarray:
    """(N, 3) points on a 50 x 16 m street: the road 1.7 m below the sensor, a facade 8 m to
    each side, a wall 25 m ahead and behind; each call samples the surfaces afresh."""
    n = points // 5
    road = np.c_[rng.uniform(-25, 25, 2 * n), rng.uniform(-8, 8, 2 * n), np.full(2 * n, -1.7)]
    facades = np.c_[rng.uniform(-25, 25, 2 * n), rng.choice([-8.0, 8.0], 2 * n), rng.uniform(-1.7, 4.0, 2 * n)]
    ends = np.c_[rng.choice([-25.0, 25.0], n), rng.uniform(-8, 8, n), rng.uniform(-1.7, 4.0, n)]
    return np.vstack([road, facades, ends]) + rng.normal(0.0, noise_m, (5 * n, 3))


def open_ground(rng, points: int = 30_000, noise_m: float = 0.01) -> np.ndarray:
    """(N, 3) points on a flat field 1.7 m below the sensor, 30 m around it."""
    xy = rng.uniform(-30, 30, (points, 2))
    return np.c_[xy, np.full(points, -1.7)] + rng.normal(0.0, noise_m, (points, 3))


def seen_from(world_xyz: np.ndarray, R_world_sensor: np.ndarray, t_world_sensor: np.ndarray) -> np.ndarray:
    """The world points (N, 3) in the frame of a sensor at (R, t)."""
    return (world_xyz - t_world_sensor) @ R_world_sensor


def test_a_scan_is_aligned_to_the_reference_within_a_millimetre_and_a_hundredth_of_a_degree():
    rng = np.random.default_rng(0)
    reference = PlaneReference(street(rng))
    R_true, t_true = geometry.so3_exp(np.radians([0.3, -0.2, 1.5])), np.array([0.25, -0.1, 0.03])
    fit = reference.align(first_point_per_voxel(seen_from(street(rng), R_true, t_true), 0.5))
    assert fit is not None and fit.pairs > 1000
    assert np.linalg.norm(fit.t - t_true) < 0.001
    assert np.degrees(np.linalg.norm(geometry.so3_log(fit.R.T @ R_true))) < 0.01
    assert fit.residual_rms_m == pytest.approx(0.01 * np.sqrt(2), rel=0.3)  # two scans' noise
    assert fit.trans_sigma_m.max() < 0.001 and np.degrees(fit.rot_sigma_rad.max()) < 0.01
    assert fit.constraint_share > 0.05


def test_open_ground_holds_neither_a_drive_along_it_nor_a_turn_though_its_covariance_says_it_does():
    """Turned 2 degrees and moved 0.5 m over a flat field: the fit finds neither, yet its
    covariance (the normals' noise counted as constraint) puts both errors beyond 10 sigma."""
    rng = np.random.default_rng(1)
    reference = PlaneReference(open_ground(rng))
    R_true, t_true = geometry.so3_exp(np.radians([0, 0, 2.0])), np.array([0.5, 0, 0])
    fit = reference.align(first_point_per_voxel(seen_from(open_ground(rng), R_true, t_true), 0.5))
    assert fit is not None
    assert constraint_share(reference.points, reference.normals) < 0.001 and fit.constraint_share < 0.001
    assert abs(fit.t[0] - t_true[0]) > 10 * fit.trans_sigma_m[0]
    yaw_error_rad = abs(geometry.so3_log(fit.R.T @ R_true)[2])
    assert yaw_error_rad > np.radians(1.5) and yaw_error_rad > 10 * fit.rot_sigma_rad[2]


def test_a_reference_without_planes_aligns_nothing():
    rng = np.random.default_rng(2)
    blob = PlaneReference(rng.normal(0.0, 3.0, (5000, 3)))  # scattered returns: rain, foliage
    assert len(blob) < 50
    assert PlaneReference(np.zeros((2, 3))).align(np.zeros((10, 3))) is None


def test_voxel_downsampling_keeps_the_first_point_of_each_voxel_and_leaves_out_what_is_not_a_return():
    xyz = np.array([[0.1, 0.1, 0.1], [0.2, 0.3, 0.1], [1.2, 0.1, 0.1], [np.nan, 0, 0], [1e9, 0, 0], [-0.1, 0.1, 0.1]])
    np.testing.assert_array_equal(first_point_per_voxel(xyz, 0.5), xyz[[0, 2, 5]])
    assert first_point_per_voxel(np.zeros((0, 4)), 0.5).shape == (0, 3)
