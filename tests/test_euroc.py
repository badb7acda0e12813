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
    assert s["body"] == "camera"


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


def test_a_run_without_a_lidar_takes_the_shipped_vio_in_a_cars_frame_and_sees_the_mav_at_rest(euroc_micro, tmp_path):
    """The 4.7 s of V1_01 are the MAV standing on the floor (it moves 2 mm). Without a LiDAR the run
    takes the shipped VIO, which runs in a car's frame at the camera: taken as level, the
    trajectory stays within 0.5 m of the truth (0.375 m); levelled by gravity (the camera is
    pitched 22 degrees down), within 0.2 m (0.102 m). The shipped LVIO there, or the VIO in the
    camera's own axes, ran off at 16 m/s (APE 21.7 and 19.5 m). The gyro as recorded, its bias
    (4.6 deg/s) in it: what the run does without a standstill (test_standstill)."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run

    def learned_ape(name: str, *settings: str) -> float:
        gt = f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}"
        run(euroc_micro, load_config(None, [gt, "run.record_mcap=false", "run.write_map=false", "dataset.gyro_bias_at_rest_s=0", *settings]), tmp_path / name)
        assert json.loads((tmp_path / name / "timing.json").read_text())["model"]["variant"] == "vio"
        assert "the learned odometry is the shipped VIO" in (tmp_path / name / "run.log").read_text()
        return json.loads((tmp_path / name / "metrics.json").read_text())["sources"]["learned"]["ape_rmse_m"]

    assert learned_ape("level", "dataset.level_camera_by_gravity=false") < 0.5
    assert learned_ape("levelled", "dataset.level_camera_by_gravity=true") < 0.2
    assert "takes its translation from one" not in (tmp_path / "level" / "run.log").read_text()


def test_a_lidar_model_named_for_a_sequence_without_a_lidar_is_warned_of(euroc_micro, tmp_path):
    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run
    from frontend.checkpoint import SHIPPED_MODEL

    config = load_config(None, [f"run.checkpoint={SHIPPED_MODEL}", "run.mode=learned", "dataset.max_frames=3", "run.record_mcap=false", "run.write_map=false"])
    run(euroc_micro, config, tmp_path / "run")
    assert "has no LiDAR, and a2do_compact_lvio.pt (LVIO) takes its translation from one" in (tmp_path / "run" / "run.log").read_text()


def test_training_refuses_a_sequence_whose_body_is_its_camera(v101):
    from frontend.data import prepare_sequence
    from frontend.model import A2doConfig

    with pytest.raises(ValueError, match="its body is its camera"):
        prepare_sequence(v101, "euroc", A2doConfig.compact(variant="vio"), None)


def test_a_road_prior_model_on_a_camera_without_intrinsics_is_a_clear_error_before_the_first_frame(euroc_micro, tmp_path):
    import dataclasses

    from a2do_slam.config import load_config
    from a2do_slam.errors import ConfigError
    from a2do_slam.pipeline import run

    seq = open_sequence(euroc_micro, DatasetConfig())
    seq.calibration = dataclasses.replace(seq.calibration, camera=None)
    with pytest.raises(ConfigError, match=r"a2do_compact_vio.pt takes the camera's translation from the road, and euroc_v101_micro has no camera intrinsics"):
        run(euroc_micro, load_config(None, ["run.record_mcap=false"]), tmp_path / "run", sequence=seq)
    assert "takes the camera's translation" in (tmp_path / "run" / "run.log").read_text()


def test_the_gyros_bias_taken_at_rest_keeps_the_mav_in_place(euroc_micro, tmp_path):
    """V1_01's gyro reads 4.6 deg/s while the MAV stands still; the network takes its rotation from
    the gyro, so the run turns 21 degrees in 4.7 s and walks off (0.375 m learned, 0.453 m fused,
    the camera taken as level). With the first 0.5 s taken as a standstill the bias is removed from
    every sample: 0.034 m learned, 0.025 m fused, and turns of hundredths of a degree per frame."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run

    gt = f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}"
    run(euroc_micro, load_config(None, [gt, "run.record_mcap=false", "run.write_map=false", "dataset.gyro_bias_at_rest_s=0.5"]), tmp_path / "run")
    at_rest = json.loads((tmp_path / "run" / "timing.json").read_text())["gyro_bias_at_rest"]
    assert at_rest["samples"] == 101
    assert 4.0 < at_rest["bias_deg_s"] < 5.0
    assert at_rest["moved_m"] < 0.1
    assert "gyro bias at rest over the first 0.5 s (101 samples; a standstill by dataset.gyro_bias_at_rest_s)" in (tmp_path / "run" / "run.log").read_text()
    sources = json.loads((tmp_path / "run" / "metrics.json").read_text())["sources"]
    for name in ("learned", "fused"):
        assert sources[name]["ape_rmse_m"] < 0.06, name
        assert sources[name]["rpe_rot"]["mean"] < 0.05, name  # deg per frame (0.22 with the bias)


def test_the_imus_white_noise_from_its_samples_keeps_the_levelled_fused_run_with_the_network(euroc_micro, tmp_path):
    """The levelled camera's network holds the MAV in place (0.011 m APE), yet the fused run held
    to the calibration's accelerometer noise, 0.002 m/s^2/sqrt(Hz) (the bench's), sank 0.35 m in
    4.4 s (0.137 m APE): at rest the rotors shake the samples 17 times that. Taken from the
    standstill or from the samples' second differences (dataset.imu_noise), the smoother weighs
    the IMU by what it reads."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run

    settings = [f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}", "run.record_mcap=false", "run.write_map=false",
                "dataset.gyro_bias_at_rest_s=0.5", "dataset.level_camera_by_gravity=true"]
    apes, noises = {}, {}
    for setting in ("auto", "stream", "calibration"):
        out = tmp_path / setting
        run(euroc_micro, load_config(None, settings + [f"dataset.imu_noise={setting}"]), out)
        noises[setting] = json.loads((out / "timing.json").read_text())["imu_noise"]
        sources = json.loads((out / "metrics.json").read_text())["sources"]
        apes[setting] = {name: sources[name]["ape_rmse_m"] for name in ("learned", "fused")}
    auto = noises["auto"]
    assert 0.02 < auto["standstill"]["accel_noise_density_m_s2_sqrt_hz"] < 0.05 and 0.015 < auto["stream"]["accel_noise_density_m_s2_sqrt_hz"] < 0.035
    assert auto["taken_from"] == {"gyro": "standstill", "accelerometer": "standstill"}  # the louder of the two
    assert auto["used"]["accel_noise_density_m_s2_sqrt_hz"] == auto["standstill"]["accel_noise_density_m_s2_sqrt_hz"]
    assert noises["stream"]["used"]["accel_noise_density_m_s2_sqrt_hz"] == auto["stream"]["accel_noise_density_m_s2_sqrt_hz"]
    assert noises["calibration"]["used"] == auto["calibration"] and auto["calibration"]["accel_noise_density_m_s2_sqrt_hz"] == 0.002
    assert auto["used"]["accel_random_walk_m_s3_sqrt_hz"] == 0.003  # the calibration's
    log = (tmp_path / "auto" / "run.log").read_text()
    assert "accelerometer white noise: calibration 0.002 m/s^2/sqrt(Hz), the samples' standstill 0.034, stream 0.02" in log
    assert apes["auto"]["learned"] == apes["calibration"]["learned"] < 0.03  # the network does not see the noise model
    assert apes["auto"]["fused"] < 0.03 and apes["stream"]["fused"] < 0.03
    assert apes["calibration"]["fused"] > 0.1


def test_info_says_what_the_gyro_reads_over_the_first_second(euroc_micro):
    from a2do_slam.info import format_summary

    s = summarize_sequence(open_sequence(euroc_micro, DatasetConfig()))
    assert s["imu_first_second"]["samples"] == 201
    assert s["imu_first_second"]["mean_rate_deg_s"] == pytest.approx(4.67, abs=0.01)
    assert "dataset.gyro_bias_at_rest_s removes it" in format_summary(s)
    # The rotors' vibration, 23 times the calibration's accelerometer noise at rest, 11 times over the frames.
    assert s["imu_first_second"]["accel_noise_density_m_s2_sqrt_hz"] == pytest.approx(0.046, abs=0.001)
    assert s["imu_noise"]["calibration"]["accel_noise_density_m_s2_sqrt_hz"] == 0.002
    assert s["imu_noise"]["stream"]["accel_noise_density_m_s2_sqrt_hz"] == pytest.approx(0.023, abs=0.001)
    assert "calibration 0.00017 / 0.002; second differences over the frames 0.0011 / 0.023; about the mean over the first second 0.0035 / 0.046 (more than twice" in format_summary(s)
