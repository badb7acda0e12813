"""Metrics against synthetic truth and against published results on real KITTI trajectories."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from a2do_slam import geometry, metrics
from a2do_slam.errors import EvaluationError
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_trajectory
from tests.conftest import shared_path


def circle_drive(n=600, step_m=1.0, radius_m=80.0):
    """A planar drive with known geometry: n poses, step_m apart on a circle, heading tangent."""
    angles = np.arange(n) * step_m / radius_m
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = radius_m * np.sin(angles)
    poses[:, 1, 3] = radius_m * (1 - np.cos(angles))
    for i, a in enumerate(angles):
        poses[i, :3, :3] = geometry.so3_exp([0, 0, a])
    return Trajectory(poses, np.arange(n, dtype=np.int64) * 100_000_000, np.arange(n))


def test_identical_trajectories_have_zero_error():
    traj = circle_drive()
    m = metrics.evaluate(traj, traj, "none")
    assert m["ape_rmse_m"] == pytest.approx(0, abs=1e-9)
    assert m["rpe_trans_m"] == pytest.approx(0, abs=1e-9)
    assert m["t_rel_pct"] == pytest.approx(0, abs=1e-7)


def test_alignment_undoes_a_similarity_only_with_sim3():
    ref = circle_drive()
    T = geometry.make_pose(geometry.so3_exp([0.1, -0.2, 0.7]), [5, -3, 2])
    est = ref.transformed(T, scale=0.5)
    assert metrics.evaluate(ref, est, "sim3")["ape_rmse_m"] == pytest.approx(0, abs=1e-8)
    assert metrics.evaluate(ref, est, "se3")["ape_rmse_m"] > 1.0
    assert metrics.evaluate(ref, ref.transformed(T), "se3")["ape_rmse_m"] == pytest.approx(0, abs=1e-8)


def test_scale_drift_gives_the_expected_t_rel():
    # A straight 599 m drive in 1 m steps, every step 1 % too long. A segment of length L ends at
    # the first pose beyond L, i.e. L + 1 m away, so its error is 1 % of (L + 1) over L.
    n = 600
    ref = Trajectory(np.tile(np.eye(4), (n, 1, 1)), None, np.arange(n))
    ref.poses_T_world_body[:, 0, 3] = np.arange(n)
    est_poses = ref.poses_T_world_body.copy()
    est_poses[:, :3, 3] *= 1.01
    m = metrics.kitti_relative_errors(ref, Trajectory(est_poses, None, ref.frame_indices))
    expected = []
    for length in (100, 200, 300, 400, 500):
        segments = len([f for f in range(0, n, 10) if f + length + 1 < n])
        expected += [1.0 * (length + 1) / length] * segments
        assert m.per_length[str(length)]["segments"] == segments
    assert m.t_rel_pct == pytest.approx(np.mean(expected), rel=1e-9)
    assert m.r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-6)
    assert set(m.per_length) == {"100", "200", "300", "400", "500"}


def test_yaw_drift_gives_the_expected_rpe():
    ref = circle_drive(n=50)
    rel = geometry.relative(ref.poses_T_world_body[:-1], ref.poses_T_world_body[1:])
    extra = geometry.make_pose(geometry.so3_exp([0, 0, np.radians(0.1)]), [0, 0, 0])
    poses = [ref.poses_T_world_body[0]]
    for T in rel:
        poses.append(poses[-1] @ T @ extra)
    est = Trajectory(np.stack(poses), ref.stamps_ns, ref.frame_indices)
    t_stats, r_stats = metrics.rpe_by_frames(ref, est)
    assert r_stats.mean == pytest.approx(0.1, rel=1e-6)
    assert t_stats.max == pytest.approx(0.0, abs=1e-9)


def test_association_by_stamp_and_no_overlap():
    ref = circle_drive(n=100)
    est = ref.select(slice(10, 60))
    est.frame_indices = None
    est.stamps_ns = est.stamps_ns + 3_000_000  # 3 ms late, within the 10 ms window
    ref_idx, est_idx = metrics.associate(Trajectory(ref.poses_T_world_body, ref.stamps_ns), est)
    np.testing.assert_array_equal(ref_idx, np.arange(10, 60))
    far = Trajectory(est.poses_T_world_body, est.stamps_ns + 10**12)
    with pytest.raises(EvaluationError, match="no estimated pose matches"):
        metrics.associate(Trajectory(ref.poses_T_world_body, ref.stamps_ns), far)


# Published by kitti-odom-eval for its example_0 (--align 7dof), see the data's SOURCE.md.
KITTI_ODOM_EVAL_EXAMPLE0 = {
    "09": (2.884112511407129, 0.24905618674615418, 8.38661922878607, 0.34341307706920193, 0.0633886066529585),
    "10": (3.297839536933298, 0.3045899519453301, 6.630158107185018, 0.04735256371856307, 0.06626406473816236),
}


@pytest.mark.parametrize("seq", ["09", "10"])
def test_reproduces_kitti_odom_eval_example(seq):
    traj_ref = read_trajectory(shared_path("kitti_odometry_poses", "poses", f"{seq}.txt"))
    traj_est = read_trajectory(shared_path("kitti_odom_eval_example0", "results", f"{seq}.txt"))
    m = metrics.evaluate(traj_ref, traj_est, align="sim3")
    ours = (m["t_rel_pct"], m["r_rel_deg_per_100m"], m["ape_rmse_m"], m["rpe_trans_m"], m["rpe_rot_deg"])
    for name, got, want in zip(("t_err", "r_err", "ATE", "RPE m", "RPE deg"), ours, KITTI_ODOM_EVAL_EXAMPLE0[seq]):
        assert f"{got:.4g}" == f"{want:.4g}", name
        assert got == pytest.approx(want, rel=1e-5), name


@pytest.mark.parametrize("name, archive", [("ORB", "orb_ape.zip"), ("SPTAM", "sptam_ape.zip")])
def test_reproduces_evo_ape(name, archive):
    traj_ref = read_trajectory(shared_path("kitti_odometry_poses", "poses", "00.txt"))
    traj_est = read_trajectory(shared_path("kitti00_evo_trajectories", f"KITTI_00_{name}.txt"))
    with zipfile.ZipFile(shared_path("kitti00_evo_trajectories", "evo_results", archive)) as z:
        evo_stats = json.loads(z.read("stats.json"))
    aligned, _ = metrics.align_trajectory(traj_ref, traj_est, "se3")
    ape = metrics.ape_translation(traj_ref, aligned)
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert getattr(ape, key) == pytest.approx(evo_stats[key], abs=1e-6), key


def test_coverage_counts_rotation_errors_against_the_rotation_sigma(tmp_path):
    from a2do_slam.coverage import coverage
    from a2do_slam.trajectory_io import write_trajectory

    # Each step 1 m ahead; the estimate's step turns about z as well, by 0.001, 0.003 and 0.005 rad
    # in turn; every sigma 0.002 rad (rotation) and 0.01 m (translation).
    steps, gt, est = 21, [np.eye(4)], [np.eye(4)]
    for k in range(1, steps + 1):
        M_true = geometry.make_pose(np.eye(3), np.array([1.0, 0.0, 0.0]))
        M_err = geometry.make_pose(geometry.so3_exp(np.array([0.0, 0.0, (0.001, 0.003, 0.005)[k % 3]])), np.zeros(3))
        gt.append(gt[-1] @ M_true)
        est.append(est[-1] @ M_true @ M_err)
    stamps = np.arange(steps + 1, dtype=np.int64) * 100_000_000
    write_trajectory(tmp_path / "ground_truth.tum.txt", Trajectory(np.array(gt), stamps), "tum")
    write_trajectory(tmp_path / "trajectory_learned.tum.txt", Trajectory(np.array(est), stamps), "tum")
    rows = [{"sigmas": {}}] + [{"sigmas": {"learned": [0.002] * 3 + [0.01] * 3}}] * steps
    (tmp_path / "diagnostics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    c = coverage(tmp_path, "learned")
    assert c["motions"] == steps
    # x and y never err; z inside 1 sigma on a third of the steps, inside 2 on two thirds.
    assert c["rotation_coverage_1sigma"] == pytest.approx((2 * steps + steps / 3) / (3 * steps), abs=1e-9)
    assert c["rotation_coverage_2sigma"] == pytest.approx((2 * steps + 2 * steps / 3) / (3 * steps), abs=1e-9)
    assert c["median_rotation_error_rad"] == 0.0 and c["median_rotation_sigma_rad"] == 0.002
    # The turn after each step's translation leaves the relative translations as they are.
    assert c["coverage_1sigma"] == 1.0 and c["median_error_m"] < 1e-6
