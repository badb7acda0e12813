"""KISS-ICP as an odometry source on the real KITTI 07 snippet."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.spatial import cKDTree

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig, KissIcpConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.point_to_plane import surface_variation
from a2do_slam.types import Frame
from backend import kiss_icp_source
from backend.kiss_icp_source import KissIcpOdometry, point_to_plane_covariance


@pytest.fixture(scope="module")
def seq07():
    from tests.conftest import shared_path

    root = shared_path("kitti_odometry_seq07_first10", "sequences", "07")
    gt = shared_path("kitti_odometry_poses", "poses", "07.txt")
    return open_sequence(root, DatasetConfig(calib_file=str(root / "calib_with_Tr.txt"), gt_file=str(gt)))


def test_per_frame_motion_matches_ground_truth(seq07):
    odometry = KissIcpOdometry(KissIcpConfig(voxel_size_m=1.0))
    G = seq07.ground_truth.poses_T_world_body
    trans_err, rot_err = [], []
    for frame in seq07.frames:
        motion = odometry.step(frame)
        if frame.index == 0:
            assert motion is None
            continue
        T_true = geometry.relative(G[frame.index - 1], G[frame.index])
        E = geometry.inverse(T_true) @ motion.T_prev_curr
        trans_err.append(np.linalg.norm(E[:3, 3]))
        rot_err.append(np.degrees(geometry.rotation_angle_rad(E[:3, :3])))
        assert motion.source == "icp" and motion.stamp_ns == frame.stamp_ns
        # A covariance from the fit: positive definite, not a constant.
        assert np.all(np.linalg.eigvalsh(motion.covariance) > 0)
        assert motion.diagnostics["inliers"] > 500
    assert len(trans_err) == 9
    assert np.median(trans_err) < 0.03
    assert max(trans_err) <= 0.08
    assert max(rot_err) <= 0.2


def test_covariance_follows_the_geometry(seq07):
    # A scan cut down to one wall-like slab constrains the motion across it, not along it.
    frames = list(seq07.frames)[:3]
    odometry = KissIcpOdometry()
    full = [odometry.step(f) for f in frames][-1]
    sigma_full = np.sqrt(np.diag(full.covariance))
    degenerate = KissIcpOdometry()
    for f in frames:
        pts = f.points
        keep = (np.abs(pts[:, 1] - np.median(pts[pts[:, 1] > 4, 1])) < 3.0) & (pts[:, 1] > 4)
        cut = Frame(f.index, f.stamp_ns, points=pts[keep])
        m = degenerate.step(cut)
    sigma_cut = np.sqrt(np.diag(m.covariance))
    assert np.all(sigma_cut[3:] >= sigma_full[3:])
    assert sigma_cut[3:].max() > 3 * sigma_full[3:].max()


def test_deskew_only_with_valid_point_times(seq07, caplog):
    frames = list(seq07.frames)[:3]
    odometry = KissIcpOdometry(KissIcpConfig(deskew=True))
    for f in frames:
        f.point_times_s = np.zeros(len(f.points), dtype=np.float32)  # equal times would abort KISS-ICP
        m = odometry.step(f)
    assert m is not None and m.diagnostics["deskewed"] is False
    # Times recovered from azimuth (a 0.1 s sweep) are valid and deskewing runs.
    odometry = KissIcpOdometry(KissIcpConfig(deskew=True))
    for f in frames:
        azimuth = np.arctan2(f.points[:, 1], f.points[:, 0])
        f.point_times_s = ((np.pi - azimuth) / (2 * np.pi) * 0.1).astype(np.float32)
        m = odometry.step(f)
    assert m.diagnostics["deskewed"] is True


def test_empty_scan_is_skipped_with_a_warning(seq07, caplog):
    odometry = KissIcpOdometry()
    frames = list(seq07.frames)[:3]
    odometry.step(frames[0])
    with caplog.at_level(logging.WARNING):
        assert odometry.step(Frame(1, frames[1].stamp_ns, points=np.zeros((0, 4), np.float32))) is None
    assert any("frame 1" in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)
    m = odometry.step(frames[2])
    # The next valid frame gives the motion since the last registered one (frames 0 to 2).
    G = seq07.ground_truth.poses_T_world_body
    assert np.linalg.norm(m.T_prev_curr[:3, 3] - geometry.relative(G[0], G[2])[:3, 3]) < 0.05


def test_real_clear_scans_reach_as_far_as_a_full_one(seq07):
    """The reach factors are for scans that see less far than any clear simulated street: the
    real KITTI 07 scans (about 20 m) are beyond it, so with the exponents bench.kiss_icp_sigma
    fitted their covariance stays the point-to-plane one with covariance_scale."""
    from tests.conftest import FITTED_REACH_EXPONENT

    config = KissIcpConfig(full_reach_m=17.0, reach_exponent=FITTED_REACH_EXPONENT)
    with_factors, without = KissIcpOdometry(config), KissIcpOdometry(KissIcpConfig(reach_exponent=(0.0,) * 6))
    for frame in list(seq07.frames)[:4]:
        motion, plain = with_factors.step(frame), without.step(frame)
        if motion is None:
            continue
        assert motion.diagnostics["reach_m"] > config.full_reach_m
        assert motion.diagnostics["sigma_factors"] == [1.0] * 6
        np.testing.assert_allclose(motion.covariance, plain.covariance, rtol=1e-9)  # KISS-ICP threads: last bits


def test_a_real_street_is_mostly_planes(seq07):
    # On the real KITTI 07 scans 40-46 % of the correspondences are on planes, and the covariance
    # from them alone stays within a factor 3 of the one from every correspondence (measured
    # 0.6-2.3 per DoF).
    every, planes = KissIcpOdometry(KissIcpConfig()), KissIcpOdometry(KissIcpConfig(covariance_max_surface_variation=0.01))
    for frame in list(seq07.frames)[:5]:
        motion, planar = every.step(frame), planes.step(frame)
        if motion is None:
            continue
        assert 0.3 < planar.diagnostics["planar"] / planar.diagnostics["inliers"] < 0.7
        ratio = np.sqrt(np.diag(planar.covariance) / np.diag(motion.covariance))
        assert np.all((ratio > 1 / 3) & (ratio < 3))


def _corridor(clutter_points: int, walls: bool = True, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A map of a straight street (road at z = 0, walls at y = +-5 m, 0.25 m apart) and, if asked,
    a blob of clutter round the sensor like fog's backscatter; and a scan of it with 2 cm noise."""
    rng = np.random.default_rng(seed)
    s = np.arange(-20.0, 20.0, 0.25)
    gx, gy = np.meshgrid(s, np.arange(-4.75, 5.0, 0.25))
    road = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    wx, wz = np.meshgrid(s, np.arange(0.25, 3.0, 0.25))
    walls = [np.stack([wx.ravel(), np.full(wx.size, y), wz.ravel()], axis=1) for y in (-5.0, 5.0) if walls]
    direction = rng.normal(size=(clutter_points, 3))
    blob = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(1.0, 3.0, (clutter_points, 1))
    blob[:, 2] = np.abs(blob[:, 2]) + 0.5
    map_points = np.concatenate([road, *walls, blob])
    near = np.linalg.norm(map_points[:, :2], axis=1) < 15.0
    scan = map_points[near] + rng.normal(scale=0.02, size=(int(near.sum()), 3))
    return map_points, scan


def test_only_planes_constrain_the_fit():
    # Along a street between two walls nothing fixes the forward motion; a blob of clutter seems
    # to, through normals that point anywhere, unless only planar neighbourhoods count.
    map_points, scan = _corridor(clutter_points=400)
    every, _ = point_to_plane_covariance(scan, scan, np.eye(3), map_points, 1.0, 8)
    planes, counts = point_to_plane_covariance(scan, scan, np.eye(3), map_points, 1.0, 8, max_surface_variation=0.01)
    sigma_every, sigma_planes = np.sqrt(np.diag(every)), np.sqrt(np.diag(planes))
    assert counts["planar"] < counts["inliers"]
    assert sigma_every[3] < 0.01  # the clutter's false confidence
    # Forward barely held (by the odd blob of clutter that happens to look flat), sideways held
    # by the walls.
    assert sigma_planes[3] > 0.1 and sigma_planes[3] > 50 * sigma_every[3]
    assert sigma_planes[3] > 100 * sigma_planes[4]
    assert sigma_planes[5] == pytest.approx(sigma_every[5], rel=0.5)


def test_the_covariance_tree_finds_the_neighbours_of_scipys_default_tree(monkeypatch):
    # The tree is built for speed (midpoint splits, bigger leaves); its exact neighbours, and so
    # the covariance, must be those of the default tree.
    map_points, scan = _corridor(clutter_points=400)
    fast = point_to_plane_covariance(scan, scan, np.eye(3), map_points, 1.0, 8)
    monkeypatch.setattr(kiss_icp_source, "cKDTree", lambda points, **options: cKDTree(points))
    default = point_to_plane_covariance(scan, scan, np.eye(3), map_points, 1.0, 8)
    assert fast[1] == default[1] and fast[1]["inliers"] > 1000
    np.testing.assert_array_equal(fast[0], default[0])


def test_an_unconstrained_direction_gets_a_huge_variance_not_zero():
    # An open flat field: the road alone fixes roll, pitch and height, nothing else.
    map_points, scan = _corridor(clutter_points=0, walls=False)
    cov, _ = point_to_plane_covariance(scan, scan, np.eye(3), map_points, 1.0, 8)
    sigma = np.sqrt(np.diag(cov))
    assert np.all(np.isfinite(sigma))
    assert min(sigma[2], sigma[3], sigma[4]) > 1000 * max(sigma[0], sigma[1], sigma[5])


def test_surface_variation_of_a_plane_and_of_a_blob():
    rng = np.random.default_rng(1)
    plane = np.concatenate([rng.uniform(-1, 1, (50, 8, 2)), np.zeros((50, 8, 1))], axis=2)
    normals, variation = surface_variation(plane)
    assert np.allclose(variation, 0.0, atol=1e-12) and np.allclose(np.abs(normals[:, 2]), 1.0)
    _, variation = surface_variation(rng.normal(size=(50, 8, 3)))
    assert np.median(variation) > 0.1
