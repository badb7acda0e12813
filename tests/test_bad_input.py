"""Bad input: one clear line naming the file and the problem, no traceback, nothing half-written."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import DataError


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "a2do_slam.cli", *map(str, args)], capture_output=True, text=True)


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def make_sequence(tmp_path: Path, source: Path, n: int = 3) -> Path:
    """A small KITTI sequence of links to the real snippet's files (nothing copied into the repo)."""
    seq = tmp_path / "07"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "image_2").mkdir()
    for i in range(n):
        (seq / "velodyne" / f"{i:06d}.bin").symlink_to(source / "velodyne" / f"{i:06d}.bin")
        (seq / "image_2" / f"{i:06d}.png").symlink_to(source / "image_2" / f"{i:06d}.png")
    (seq / "calib.txt").symlink_to(source / "calib_with_Tr.txt")
    (seq / "times.txt").symlink_to(source / "times.txt")
    return seq


def test_a_frame_without_its_image_is_warned_once_and_runs_without_the_camera(tmp_path, kitti07, caplog):
    seq = make_sequence(tmp_path, kitti07, n=4)
    (seq / "image_2" / "000002.png").unlink()
    with caplog.at_level(logging.WARNING):
        sequence = open_sequence(seq)
    assert "image_2/ lacks 1 of the 4 frames (the first: 000002); they run without that sensor" in caplog.text
    assert len(sequence) == 4
    assert sequence[2].image is None and sequence[2].points is not None and sequence[3].image is not None


def test_bin_size_not_multiple_of_16(tmp_path, kitti07):
    seq = make_sequence(tmp_path, kitti07)
    bad = seq / "velodyne" / "000001.bin"
    bad.unlink()
    bad.write_bytes(b"\0" * 100)
    assert_one_line_error(run_cli("info", seq), "000001.bin", "frame 1", "not a multiple of 16")


def test_missing_times(tmp_path, kitti07):
    seq = make_sequence(tmp_path, kitti07)
    (seq / "times.txt").unlink()
    assert_one_line_error(run_cli("info", seq), "times.txt", "missing")


def test_fewer_poses_than_frames(tmp_path, kitti07):
    seq = make_sequence(tmp_path, kitti07)
    short_gt = tmp_path / "short.txt"
    short_gt.write_text("\n".join((kitti07 / "poses.txt").read_text().splitlines()[:2]) + "\n")
    assert_one_line_error(run_cli("info", seq, "--gt", short_gt), "short.txt", "2 poses", "fewer poses than frames")


def test_calib_without_tr(tmp_path, kitti07):
    seq = make_sequence(tmp_path, kitti07)
    (seq / "calib.txt").unlink()
    (seq / "calib.txt").symlink_to(kitti07 / "calib.txt")
    assert_one_line_error(run_cli("info", seq), "calib.txt", "no 'Tr' line", "--calib")
    # Given explicitly, a calibration with Tr is used.
    assert run_cli("info", seq, "--calib", kitti07 / "calib_with_Tr.txt").returncode == 0


def test_nan_points_are_dropped_counted_and_warned(tmp_path, kitti07, caplog):
    seq = make_sequence(tmp_path, kitti07)
    points = np.fromfile(kitti07 / "velodyne" / "000002.bin", dtype="<f4").reshape(-1, 4).copy()
    points[::1000, 0] = np.nan
    points[5::1000, 2] = np.inf
    expected_dropped = len(points[::1000]) + len(points[5::1000])
    target = seq / "velodyne" / "000002.bin"
    target.unlink()
    points.tofile(target)
    sequence = open_sequence(seq, DatasetConfig())
    with caplog.at_level(logging.WARNING):
        frame = sequence[2]
    assert frame.dropped_points == expected_dropped
    assert np.all(np.isfinite(frame.points))
    assert len(frame.points) == len(points) - expected_dropped
    assert any("000002.bin (frame 2)" in r.getMessage() and f"dropped {expected_dropped}" in r.getMessage() for r in caplog.records)
    # The CLI goes on and says so on stderr.
    result = run_cli("info", seq)
    assert result.returncode == 0
    assert f"dropped {expected_dropped} points with NaN/Inf" in result.stderr


def test_unknown_config_key(tmp_path):
    cfg = tmp_path / "typo.yaml"
    cfg.write_text("evaluation:\n  algin: sim3\n")
    assert_one_line_error(run_cli("dump-config", "--config", cfg), "typo.yaml", "unknown config key 'evaluation.algin'")


@pytest.mark.parametrize("device, fragment", [("gpu", "'gpu' is not a torch device"), ("cuda:7", "cuda:7, but")])
def test_a_device_torch_cannot_use_is_one_line_before_anything_is_written(tmp_path, kitti07, device, fragment):
    import torch

    if device.startswith("cuda") and torch.cuda.device_count() > 7:
        pytest.skip("this machine has that device")
    seq = make_sequence(tmp_path, kitti07)
    result = run_cli("run", seq, "--out", tmp_path / "run", "--set", f"run.device={device}")
    assert_one_line_error(result, "run.device", fragment)
    assert not (tmp_path / "run").exists()
    from a2do_slam.config import load_config
    from a2do_slam.errors import ConfigError
    from frontend.train import train

    cfg = load_config(None, [f"training.device={device}", f"training.out_dir={tmp_path / 'train'}"]).training
    with pytest.raises(ConfigError, match="training.device"):
        train(cfg)


def test_a_gyro_bias_window_too_short_is_one_line_before_anything_is_written(tmp_path, euroc_micro):
    result = run_cli("run", euroc_micro, "--out", tmp_path / "run", "--set", "dataset.gyro_bias_at_rest_s=0.02")
    assert_one_line_error(result, "euroc_v101_micro (frame 0): 5 IMU samples in the first 0.02 s", "dataset.gyro_bias_at_rest_s")
    assert not (tmp_path / "run").exists()


def test_an_unknown_simulated_lidar_is_one_line(tmp_path):
    result = run_cli("simulate", "--scenario", "demo", "--frames", "2", "--out", tmp_path / "drive", "--lidar", "os1")
    assert_one_line_error(result, "unknown --lidar 'os1'; choose one of hdl64e, pandar_xt32, vlp16")
    assert not (tmp_path / "drive").exists()


def test_an_out_folder_that_cannot_be_made_is_one_line(tmp_path, kitti07):
    (tmp_path / "a_file").write_text("")
    out = tmp_path / "a_file" / "run"
    result = run_cli("run", kitti07, "--out", out, "--set", "run.mode=icp", "--set", f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}")
    assert_one_line_error(result, f"{tmp_path / 'a_file'}", "Not a directory")


def test_non_existent_path(tmp_path):
    assert_one_line_error(run_cli("info", tmp_path / "nowhere"), "nowhere", "no such file or directory")
    assert_one_line_error(
        run_cli("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt"), "gt.txt", "not found"
    )


def test_evaluate_writes_nothing_on_bad_input(tmp_path, kitti_gt_poses):
    bad_est = tmp_path / "est.txt"
    bad_est.write_text("0 1 2\n")
    out = tmp_path / "metrics.json"
    assert_one_line_error(run_cli("evaluate", "--gt", kitti_gt_poses / "07.txt", "--est", bad_est, "--out", out), "est.txt")
    assert not out.exists()


def test_unreadable_image_names_frame_and_the_frame_runs_on_its_scan(tmp_path, kitti07, caplog):
    seq = make_sequence(tmp_path, kitti07)
    bad = seq / "image_2" / "000002.png"
    bad.unlink()
    bad.write_bytes(b"not a png")
    sequence = open_sequence(seq, DatasetConfig())
    with caplog.at_level(logging.WARNING):
        frame = sequence[2]
    assert frame.image is None and frame.points is not None and len(frame.points) > 100_000
    assert "000002.png (frame 2): cannot decode image; the frame runs without the camera" in caplog.text
    assert sequence[1].image is not None
    # Without a scan nothing of the frame is left: the error names the file and the frame.
    for scan in (seq / "velodyne").iterdir():
        scan.unlink()
    (seq / "velodyne").rmdir()
    sequence = open_sequence(seq, DatasetConfig())
    with pytest.raises(DataError, match=r"000002.png \(frame 2\): cannot decode image"):
        sequence[2]
