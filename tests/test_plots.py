"""A run folder's plots (a2do_slam.plots) where the run is short or its files do not pair line by line."""

from __future__ import annotations

import numpy as np
import pytest

import a2do_slam.plots as plots
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import write_trajectory


@pytest.fixture
def figures(monkeypatch):
    drawn = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, dpi=110: drawn.append(fig) or path)
    return drawn


def _write_run(run_dir, frames_ref, frames_est, offset_m=(5.0, 0.0, 0.0)):
    """Ground truth along x at 1 m per frame; the fused estimate the same path shifted by offset_m."""
    run_dir.mkdir()
    for name, frames, shift in (("ground_truth", frames_ref, (0.0, 0.0, 0.0)), ("trajectory", frames_est, offset_m)):
        poses = np.tile(np.eye(4), (len(frames), 1, 1))
        poses[:, 0, 3] = np.asarray(frames, float)
        poses[:, :3, 3] += shift
        stamps_ns = np.asarray(frames, np.int64) * 100_000_000
        write_trajectory(run_dir / f"{name}.tum.txt", Trajectory(poses, stamps_ns), "tum")


def test_the_error_along_the_path_pairs_poses_by_stamp(tmp_path, figures):
    # The estimate lacks frame 4 (a skipped frame): its errors still sit at their own distances.
    run_dir = tmp_path / "run"
    _write_run(run_dir, range(10), [0, 1, 2, 3, 5, 6, 7, 8, 9])
    assert plots.plot_errors(run_dir) == run_dir / "errors.png"
    (line,) = figures[0].axes[0].get_lines()
    assert list(line.get_xdata()) == pytest.approx([0, 1, 2, 3, 5, 6, 7, 8, 9])
    assert np.max(line.get_ydata()) < 1e-6  # a pure shift, taken out by the alignment


def test_a_run_too_short_to_align_draws_its_path_as_estimated(tmp_path, figures):
    run_dir = tmp_path / "run"
    _write_run(run_dir, [0, 1], [0, 1])
    plots.plot_trajectories(run_dir)
    assert figures[0].axes[0].get_title() == "run: top-down"  # not "SE(3)-aligned"
    fused = [line for line in figures[0].axes[0].get_lines() if line.get_label() == "fused"][0]
    assert list(fused.get_xdata()) == pytest.approx([5.0, 6.0])
    assert plots.plot_errors(run_dir) is None


def test_the_evaluation_plot_draws_the_estimate_after_the_evaluations_alignment(tmp_path, figures):
    run_dir = tmp_path / "run"
    _write_run(run_dir, range(10), range(10))
    traj_ref, trajs = plots.load_run_trajectories(run_dir)
    plots.plot_evaluation(traj_ref, trajs["fused"], tmp_path / "ape.png", "se3", est_label="trajectory.tum.txt")
    paths, errors = figures[0].axes
    assert paths.get_title() == "top-down, SE(3)-aligned"
    (estimate,) = [line for line in paths.get_lines() if line.get_label() == "trajectory.tum.txt"]
    assert list(estimate.get_xdata()) == pytest.approx(list(range(10)), abs=1e-6)  # the shift taken out
    plots.plot_evaluation(traj_ref, trajs["fused"], tmp_path / "ape.png", "none")
    paths, errors = figures[1].axes
    assert paths.get_title() == "top-down"
    assert np.asarray(errors.get_lines()[0].get_ydata()) == pytest.approx(np.full(10, 5.0))  # unaligned: 5 m off throughout


def test_the_top_down_view_is_the_plane_the_path_spreads_over():
    rng = np.random.default_rng(0)
    ground = rng.uniform(-100, 100, (50, 2))
    height = rng.normal(0.0, 0.5, 50)
    assert plots.ground_plane(np.c_[ground, height]) == (0, 1)  # z up: x, y
    assert plots.ground_plane(np.c_[ground[:, 0], height, ground[:, 1]]) == (0, 2)  # KITTI's camera frame (y down): x, z
