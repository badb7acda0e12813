"""The gyro's bias from a start at rest (a2do_slam.datasets.gyro_bias) on synthetic IMU streams."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from a2do_slam.datasets.gyro_bias import estimate_gyro_bias_at_rest, without_gyro_bias
from a2do_slam.errors import DataError
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Calibration, ImuNoise, ImuSamples, Sequence

RATE_HZ = 200
BIAS_RAD_S = np.array([-0.002, 0.02, 0.078])  # about EuRoC's


def standing_imu(seconds: float, rng, vibration_m_s2: float = 0.8, rate_rad_s=(0.0, 0.0, 0.0), accel_m_s2=(0.0, 0.0, 0.0)) -> ImuSamples:
    """A body standing level (z up) with a biased gyro and a vibrating frame, from stamp 0."""
    n = int(seconds * RATE_HZ)
    stamps_ns = np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE_HZ)
    gyro = BIAS_RAD_S + np.asarray(rate_rad_s) + rng.normal(0.0, 0.06, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + np.asarray(accel_m_s2) + rng.normal(0.0, vibration_m_s2, (n, 3))
    return ImuSamples(stamps_ns, gyro, accel)


def test_the_mean_rate_of_a_vibrating_body_at_rest_is_the_bias():
    imu = standing_imu(3.0, np.random.default_rng(0))
    at_rest = estimate_gyro_bias_at_rest(imu, 0, 1.0, 9.81, "drive", 0)
    assert at_rest.samples == 201
    np.testing.assert_allclose(at_rest.bias_gyro_rad_s, BIAS_RAD_S, atol=0.015)  # 0.06 / sqrt(201) is 1 sigma: 0.004
    np.testing.assert_allclose(at_rest.accel_m_s2, [0.0, 0.0, 9.81], atol=0.2)  # 0.8 / sqrt(201) is 1 sigma: 0.06


@pytest.mark.parametrize(
    "seconds, window_s, motion, match",
    [
        (3.0, 0.02, {}, r"drive \(frame 7\): 5 IMU samples in the first 0.02 s from the first frame; the gyro's bias at rest needs at least 10"),
        (3.0, 1.0, {"accel_m_s2": (4.0, 0.0, 0.0)}, r"drive \(frame 7\): the mean specific force over the first 1 s is 10.[56]\d m/s\^2, not gravity's 9.81: the body is not at rest"),
        (3.0, 1.0, {"rate_rad_s": (0.0, 0.0, np.radians(15.0))}, r"drive \(frame 7\): the gyro reads 1[89].\d deg/s on average over the first 1 s, more than a gyro's bias \(10 deg/s\): the body turns"),
    ],
)
def test_a_window_that_is_no_standstill_is_refused_naming_the_data_and_frame(seconds, window_s, motion, match):
    imu = standing_imu(seconds, np.random.default_rng(1), **motion)
    with pytest.raises(DataError, match=match):
        estimate_gyro_bias_at_rest(imu, 0, window_s, 9.81, "drive", 7)


def test_the_window_starts_at_the_runs_first_frame():
    imu = standing_imu(3.0, np.random.default_rng(2))
    # Before 1 s the body turns at 30 deg/s, after it stands still.
    imu.gyro_rad_s[: RATE_HZ] += np.radians([0.0, 0.0, 30.0])
    at_rest = estimate_gyro_bias_at_rest(imu, 1_000_000_000, 1.0, 9.81, "drive", 10)
    np.testing.assert_allclose(at_rest.bias_gyro_rad_s, BIAS_RAD_S, atol=0.015)


def test_removing_the_bias_leaves_the_sequence_given_as_it_was():
    imu = standing_imu(1.0, np.random.default_rng(3))
    raw_gyro = imu.gyro_rad_s.copy()
    sequence = Sequence("drive", Calibration(), imu.stamps_ns[::20], imu)
    corrected = without_gyro_bias(sequence, BIAS_RAD_S)
    np.testing.assert_array_equal(sequence.imu.gyro_rad_s, raw_gyro)
    np.testing.assert_allclose(corrected.imu.gyro_rad_s, raw_gyro - BIAS_RAD_S)
    np.testing.assert_array_equal(corrected.imu.accel_m_s2, imu.accel_m_s2)
    assert corrected.name == "drive" and corrected.stamps_ns is sequence.stamps_ns


def test_a_fused_path_that_moves_in_the_window_is_warned_of(caplog):
    from a2do_slam.pipeline import _check_at_rest

    at_rest = estimate_gyro_bias_at_rest(standing_imu(3.0, np.random.default_rng(4)), 0, 1.0, 9.81, "drive", 0)
    stamps_ns = np.arange(30, dtype=np.int64) * 100_000_000
    poses = np.tile(np.eye(4), (30, 1, 1))
    poses[:, 0, 3] = np.r_[np.zeros(10), np.arange(20) * 1.0]  # still for 1 s, then 10 m/s
    with caplog.at_level(logging.WARNING):
        _check_at_rest(Trajectory(poses, stamps_ns), at_rest)
    assert at_rest.moved_m == 0.0 and not caplog.records
    poses[:, 0, 3] = np.arange(30) * 0.5  # 5 m/s from the start
    with caplog.at_level(logging.WARNING):
        _check_at_rest(Trajectory(poses, stamps_ns), at_rest)
    assert at_rest.moved_m == pytest.approx(5.0)
    assert "the fused path moves 5.00 m in the first 1 s, where dataset.gyro_bias_at_rest_s says the body stands still" in caplog.text


def test_a_reference_velocity_that_moves_refuses_the_window():
    imu = standing_imu(3.0, np.random.default_rng(5))
    imu.reference_velocity_m_s = np.zeros((len(imu), 3))
    estimate_gyro_bias_at_rest(imu, 0, 1.0, 9.81, "drive", 0)
    imu.reference_velocity_m_s[150:, 0] = 0.5  # creeping forward from 0.75 s
    with pytest.raises(DataError, match=r"drive \(frame 0\): the IMU's reference velocity reaches 0.5 m/s in the first 1 s: the body is not at rest"):
        estimate_gyro_bias_at_rest(imu, 0, 1.0, 9.81, "drive", 0)


def test_kitti_07_drives_off_at_its_start_as_its_oxts_says(kitti07, oxts07, tmp_path):
    """KITTI 07 starts in a curve at 6.3 deg/s that the IMU alone cannot tell from a bias; the
    OXTS's velocity (1.5 m/s within the first second) can."""
    from a2do_slam.config import load_config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.info import format_summary, summarize_sequence
    from a2do_slam.pipeline import run

    settings = [f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}", f"dataset.oxts_dir={oxts07}"]
    config = load_config(None, [*settings, "dataset.gyro_bias_at_rest_s=1.0"])
    with pytest.raises(DataError, match=r"07 \(frame 0\): the IMU's reference velocity reaches 1.5 m/s in the first 1 s"):
        run(kitti07, config, tmp_path / "run")
    assert not (tmp_path / "run").exists()
    summary = format_summary(summarize_sequence(open_sequence(kitti07, config.dataset)))
    assert "mean rate 6.29 deg/s" in summary and "reference speed up to 1.5 m/s" in summary
    assert "gyro_bias_at_rest_s removes it" not in summary and "about the mean over the first second" not in summary  # a moving car's samples are no noise
    assert "standstill at the start: none (the camera's view moved 0.37 deg by frame 1" in summary
    assert "calibration 0.001 / 0.01; second differences not measured (below 50 Hz" in summary  # the OXTS at 10 Hz
