"""KISS-ICP as an odometry source on the real KITTI 07 snippet."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig, KissIcpConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.types import Frame
from backend.kiss_icp_source import KissIcpOdometry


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
    """The reach factors (configs/kiss_icp_dense_fog.yaml) are for scans that see less far than
    any clear simulated street: the real KITTI 07 scans (about 20 m) are beyond it, so their
    covariance stays the point-to-plane one with covariance_scale."""
    from pathlib import Path

    from a2do_slam.config import load_config

    config = load_config(Path(__file__).resolve().parents[1] / "configs" / "kiss_icp_dense_fog.yaml").kiss_icp
    assert max(config.reach_exponent) > 0
    with_factors, without = KissIcpOdometry(config), KissIcpOdometry(KissIcpConfig())
    for frame in list(seq07.frames)[:4]:
        motion, plain = with_factors.step(frame), without.step(frame)
        if motion is None:
            continue
        assert motion.diagnostics["reach_m"] > config.full_reach_m
        assert motion.diagnostics["sigma_factors"] == [1.0] * 6
        np.testing.assert_allclose(motion.covariance, plain.covariance, rtol=1e-9)  # KISS-ICP threads: last bits
