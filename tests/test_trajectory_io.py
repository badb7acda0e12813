import os
import stat

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.errors import DataError, TrajectoryFormatError
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import detect_format, parse_seconds_ns, read_trajectory, write_trajectory


def random_trajectory(n=20, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.stack([geometry.make_pose(geometry.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 5) for _ in range(n)])
    stamps_ns = 1_403_715_273_262_142_976 + np.arange(n, dtype=np.int64) * 50_000_123
    return Trajectory(poses, stamps_ns, np.arange(n) + 3)


@pytest.mark.parametrize("fmt", ["kitti", "kitti-indexed", "tum"])
def test_round_trip(tmp_path, fmt):
    traj = random_trajectory()
    path = tmp_path / f"t.{fmt}.txt"
    write_trajectory(path, traj, fmt)
    assert detect_format(path) == fmt
    back = read_trajectory(path)
    np.testing.assert_allclose(back.poses_T_world_body, traj.poses_T_world_body, atol=1e-8)
    if fmt == "tum":
        # Stamps survive exactly: they are written and parsed as decimal text.
        np.testing.assert_array_equal(back.stamps_ns, traj.stamps_ns)
    if fmt == "kitti-indexed":
        np.testing.assert_array_equal(back.frame_indices, traj.frame_indices)


def test_kitti_with_times(tmp_path):
    traj = random_trajectory(5)
    write_trajectory(tmp_path / "t.txt", traj, "kitti")
    (tmp_path / "times.txt").write_text("\n".join(f"{0.1 * i:.6f}" for i in range(5)) + "\n")
    back = read_trajectory(tmp_path / "t.txt", times_path=tmp_path / "times.txt")
    np.testing.assert_array_equal(back.stamps_ns, [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000])


def test_tum_values_that_round_to_zero_have_no_sign(tmp_path):
    # A coordinate of -1e-16 m is 0.000000000, not -0.000000000; -4e-9 m keeps its sign.
    T = geometry.make_pose(np.eye(3), np.array([-1e-16, 1e-16, -4e-9]))
    write_trajectory(tmp_path / "t.tum.txt", Trajectory(T[None], np.array([0], np.int64)), "tum")
    assert (tmp_path / "t.tum.txt").read_text().splitlines()[1] == "0.000000000 0.000000000 0.000000000 -0.000000004 0.000000000 0.000000000 0.000000000 1.000000000"


def test_parse_seconds_exact():
    assert parse_seconds_ns("1403715273.26214") == 1_403_715_273_262_140_000
    assert parse_seconds_ns("0.103736") == 103_736_000
    assert parse_seconds_ns("1.0e-03") == 1_000_000


def test_bad_files_name_the_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(TrajectoryFormatError, match=r"bad.txt: line 2: 11 columns"):
        read_trajectory(bad)
    bad.write_text("1 0 0 nan 0 1 0 0 0 0 1 0\n")
    with pytest.raises(TrajectoryFormatError, match="line 1: NaN or Inf"):
        read_trajectory(bad)
    bad.write_text("1 2 3\n")
    with pytest.raises(TrajectoryFormatError, match="3 columns"):
        read_trajectory(bad)
    with pytest.raises(DataError, match="not found"):
        read_trajectory(tmp_path / "absent.txt")


def test_failed_write_leaves_nothing(tmp_path):
    traj = random_trajectory(3)
    traj.stamps_ns = None
    with pytest.raises(ValueError):
        write_trajectory(tmp_path / "x.tum", traj, "tum")
    assert list(tmp_path.iterdir()) == []


def test_written_files_get_the_mode_a_plain_open_gives(tmp_path):
    # The atomic write goes through a private temporary file; what lands must not stay private.
    old = os.umask(0o022)
    try:
        write_trajectory(tmp_path / "x.kitti", random_trajectory(3), "kitti")
        (tmp_path / "plain.txt").write_text("x")
        os.umask(0o027)
        write_trajectory(tmp_path / "y.kitti", random_trajectory(3), "kitti")
    finally:
        os.umask(old)
    mode = lambda name: stat.S_IMODE((tmp_path / name).stat().st_mode)  # noqa: E731
    assert mode("x.kitti") == mode("plain.txt") == 0o644
    assert mode("y.kitti") == 0o640


def test_interpolation_is_exact_at_samples_and_between():
    traj = random_trajectory(10)
    mid = traj.interpolate(traj.stamps_ns[:-1] // 2 + traj.stamps_ns[1:] // 2)
    at = traj.interpolate(traj.stamps_ns)
    np.testing.assert_allclose(at.poses_T_world_body, traj.poses_T_world_body, atol=1e-9)
    np.testing.assert_allclose(mid.positions_xyz, 0.5 * (traj.positions_xyz[:-1] + traj.positions_xyz[1:]), atol=1e-6)
