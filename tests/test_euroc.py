"""The EuRoC reader on the real V1_01 micro data."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.info import summarize_sequence
from a2do_slam.metrics import associate
from a2do_slam.trajectory import Trajectory


@pytest.fixture
def v101(euroc_micro):
    return open_sequence(euroc_micro, DatasetConfig(gt_file=str(euroc_micro / "evo_trajectories" / "V101_gt.txt")))


def test_counts_and_rates(v101):
    s = summarize_sequence(v101)
    assert s["frames"] == 95
    assert s["image_size"] == [752, 480]
    assert s["imu_samples"] == 29120
    assert s["imu_rate_hz"] == pytest.approx(200.0, abs=0.1)
    assert s["sensors"] == {"lidar": False, "camera": True, "imu": True}


def test_imu_between_frames(v101):
    # 20 Hz camera, 200 Hz IMU: 10 samples between consecutive frames, all inside the interval.
    for i in (1, 10, 94):
        frame = v101[i]
        assert len(frame.imu) == 10
        assert frame.imu.stamps_ns[0] > v101.stamps_ns[i - 1] and frame.imu.stamps_ns[-1] <= frame.stamp_ns
    # Nearly static start: mean |acc| of the first 200 samples is 9.838 m/s^2 (SOURCE.md).
    assert np.linalg.norm(v101.imu.accel_m_s2[:200], axis=1).mean() == pytest.approx(9.838, abs=0.002)


def test_ground_truth_aligned_by_time(v101):
    # Every image has a GT pose at its stamp (to 1 ms).
    frames = Trajectory(np.tile(np.eye(4), (len(v101), 1, 1)), v101.stamps_ns)
    ref_idx, est_idx = associate(v101.ground_truth, frames, max_diff_ns=1_000_000)
    assert len(est_idx) == 95
    assert np.all(np.abs(v101.ground_truth.stamps_ns[ref_idx] - v101.stamps_ns) < 1_000_000)
    # Interpolation at the frame stamps agrees with the matched GT poses.
    at_frames = v101.ground_truth.interpolate(v101.stamps_ns)
    np.testing.assert_allclose(at_frames.positions_xyz, v101.ground_truth.positions_xyz[ref_idx], atol=1e-3)


def test_body_is_cam0(v101, euroc_micro):
    # T_body_imu = inv(T_BS of cam0): cam0 sits about 6.5 cm from the IMU.
    T_imu_cam = geometry.inverse(v101.calibration.T_body_imu)
    assert T_imu_cam[:3, 3] == pytest.approx([-0.0216401454975, -0.064676986768, 0.00981073058949])
    assert v101.calibration.camera.fx == pytest.approx(458.654)
    assert v101[0].image.shape == (480, 752, 3)
