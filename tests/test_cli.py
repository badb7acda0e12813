"""The CLI's happy paths: info and evaluate print what the user asked for."""

from __future__ import annotations

import json
import re

import pytest

from tests.conftest import shared_path
from tests.test_bad_input import run_cli


def test_evaluate_json_keys_and_values(tmp_path):
    gt = shared_path("kitti_odometry_poses", "poses", "10.txt")
    est = shared_path("kitti_odom_eval_example0", "results", "10.txt")
    out = tmp_path / "m.json"
    result = run_cli("evaluate", "--gt", gt, "--est", est, "--align", "sim3", "--json", "--out", out)
    assert result.returncode == 0, result.stderr
    printed = json.loads(result.stdout)
    assert json.loads(out.read_text()) == printed
    for key in ("ape_rmse_m", "rpe_trans_m", "rpe_rot_deg", "t_rel_pct", "r_rel_deg_per_100m"):
        assert isinstance(printed[key], float), key
    assert printed["t_rel_pct"] == pytest.approx(3.297839536933298, rel=1e-5)
    assert printed["matched_poses"] == 1197


def test_evaluate_tum_against_tum(tmp_path):
    gt = shared_path("euroc_v101_micro", "evo_trajectories", "V101_gt.txt")
    est = shared_path("euroc_v101_micro", "evo_trajectories", "V101_openvins.txt")
    result = run_cli("evaluate", "--gt", gt, "--est", est, "--json", "--plot", tmp_path / "ape.png")
    assert result.returncode == 0, result.stderr
    m = json.loads(result.stdout)
    # OpenVINS starts after the 95 images; its poses at 10 Hz-ish match GT stamps within 10 ms.
    assert m["matched_poses"] > 2000
    assert 0.0 < m["ape_rmse_m"] < 0.5
    assert (tmp_path / "ape.png").stat().st_size > 20_000
    unwritable = run_cli("evaluate", "--gt", gt, "--est", est, "--plot", tmp_path / "no" / "such" / "ape.png")
    assert unwritable.returncode != 0 and "ape.png: cannot write the plot" in unwritable.stderr and "Traceback" not in unwritable.stderr


def test_info_json(tmp_path):
    seq = shared_path("kitti_odometry_seq07_first10", "sequences", "07")
    result = run_cli("info", seq, "--calib", seq / "calib_with_Tr.txt", "--json")
    assert result.returncode == 0, result.stderr
    s = json.loads(result.stdout)
    assert s["frames"] == 10 and s["image_size"] == [1226, 370]
    assert s["provenance"] is None  # recorded data, not a render


def test_help_lists_commands():
    result = run_cli("--help")
    assert result.returncode == 0
    for command in ("info", "evaluate", "dump-config"):
        assert command in result.stdout


def test_evaluate_warns_when_plain_kitti_files_differ_in_length(tmp_path):
    """Plain KITTI lines carry no frame number: an estimate with a frame fewer is matched line by
    line, which is wrong after a skipped frame, so the command says so (and still evaluates)."""
    gt = shared_path("kitti_odometry_poses", "poses", "10.txt")
    lines = gt.read_text().splitlines()
    ref = tmp_path / "gt.txt"
    ref.write_text("\n".join(lines[:50]) + "\n")
    est = tmp_path / "est.txt"
    est.write_text("\n".join(lines[:20] + lines[21:50]) + "\n")
    result = run_cli("evaluate", "--gt", ref, "--est", est, "--json")
    assert result.returncode == 0, result.stderr
    assert "has 50 poses" in result.stderr and "49: plain KITTI files are matched line by line" in result.stderr
    assert json.loads(result.stdout)["matched_poses"] == 49
    same = run_cli("evaluate", "--gt", ref, "--est", ref, "--json")
    assert same.returncode == 0 and "matched line by line" not in same.stderr


def test_run_prints_the_gyro_bias_it_removed(tmp_path, euroc_micro):
    result = run_cli("run", euroc_micro, "--out", tmp_path / "run", "--set", "dataset.gyro_bias_at_rest_s=0.5", "--set", "dataset.max_frames=12",
                     "--set", "run.record_mcap=false", "--set", "run.write_map=false", "--no-plots")
    assert result.returncode == 0, result.stderr
    assert "gyro bias at rest: 4.63 deg/s over the first 0.5 s (a standstill by dataset.gyro_bias_at_rest_s), removed (the fused path moved 0.0" in result.stdout
    assert "plots:" not in result.stdout and not list((tmp_path / "run").glob("*.png"))
    assert re.search(r"\n  a frame's stages \(median\): read [\d.]+, learned [\d.]+, smoother [\d.]+, loops [\d.]+, map [\d.]+, record [\d.]+ ms\n", result.stdout), result.stdout
    assert "IMU white noise from its samples (more than twice the calibration's): gyro 0.0026 rad/s/sqrt(Hz) (standstill), accelerometer 0.034 m/s^2/sqrt(Hz) (standstill)" in result.stdout
