"""The map's building blocks: the scan store (memory and disk), chunked voxel downsampling."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry
from backend.mapping import KeyframeMap, voxel_downsample
from backend.scan_store import ScanStore


def test_scan_store_on_disk_reads_back_what_memory_holds(tmp_path):
    rng = np.random.default_rng(0)
    memory, disk = ScanStore(), ScanStore(tmp_path / "scans" / "map.f32")
    clouds = {k: rng.normal(size=(int(rng.integers(1, 500)), 3 if k % 2 else 6)).astype(np.float32) for k in range(20)}
    for k, rows in clouds.items():
        memory.put(k, rows)
        disk.put(k, rows)
    assert len(disk) == len(memory) == 20 and 7 in disk and 20 not in disk
    for k, rows in clouds.items():
        np.testing.assert_array_equal(disk.get(k), rows)
        np.testing.assert_array_equal(memory.get(k), rows)
    # Only the index is in memory: the points are in the file.
    assert (tmp_path / "scans" / "map.f32").stat().st_size == sum(r.nbytes for r in clouds.values())
    with pytest.raises(KeyError, match="already stored"):
        disk.put(3, clouds[3])
    disk.close(delete=True)
    assert not (tmp_path / "scans" / "map.f32").exists()


def test_the_map_built_in_chunks_equals_one_downsampling_of_all_points(tmp_path):
    """Chunks of 3 scans merged voxel by voxel give the centroids of all points at once."""
    rng = np.random.default_rng(1)
    scans = [rng.uniform(-20, 20, (2000, 3)) for _ in range(10)]
    poses = np.array([geometry.make_pose(geometry.so3_exp([0, 0, 0.1 * k]), [3.0 * k, 0.5 * k, 0]) for k in range(10)])
    chunked = KeyframeMap(scan_voxel_m=0.05, max_range_m=100.0, store=ScanStore(tmp_path / "map.f32"), build_chunk=3)
    for k, pts in enumerate(scans):
        chunked.add(k, pts)
    xyz, rgb = chunked.build(poses, voxel_m=1.0)
    stored = [geometry.transform_points(poses[k], chunked.store.get(k).astype(np.float64)) for k in range(10)]
    expected, _ = voxel_downsample(np.vstack(stored), 1.0)
    assert rgb is None and len(xyz) == len(expected)
    np.testing.assert_allclose(np.sort(xyz, axis=0), np.sort(expected, axis=0), atol=1e-9)
    # Colours average with their points.
    coloured = KeyframeMap(scan_voxel_m=0.05, max_range_m=100.0, build_chunk=4)
    for k, pts in enumerate(scans):
        coloured.add(k, pts, np.full((len(pts), 3), 10.0 * k))
    _, rgb = coloured.build(poses, voxel_m=1.0)
    assert rgb is not None and rgb.dtype == np.uint8 and rgb.min() >= 0 and rgb.max() <= 90


def test_map_tiles_split_no_voxel_and_cover_the_map():
    """Small tiles over a 300 m drive: every voxel appears in exactly one tile, and the tiles
    together are the one-shot downsampling of all points."""
    rng = np.random.default_rng(2)
    poses = np.array([geometry.make_pose(np.eye(3), [10.0 * k, 2.0 * k, 0.0]) for k in range(30)])
    keyframe_map = KeyframeMap(scan_voxel_m=0.05, max_range_m=30.0, build_chunk=4)
    for k in range(30):
        keyframe_map.add(k, rng.uniform(-30, 30, (3000, 3)))
    tiles = list(keyframe_map.tiles(poses, voxel_m=0.5, tile_m=40.0))
    assert len(tiles) > 10
    xyz = np.vstack([t[0] for t in tiles])
    stored = np.vstack([geometry.transform_points(poses[k], keyframe_map.store.get(k).astype(np.float64)) for k in range(30)])
    expected, _ = voxel_downsample(stored, 0.5)
    assert len(xyz) == len(expected)
    np.testing.assert_allclose(np.sort(xyz, axis=0), np.sort(expected, axis=0), atol=1e-9)


@pytest.mark.parametrize(("yaw_rad", "atol_m"), [(0.0, 1e-5), (0.02, 0.01)])
def test_map_deskews_each_voxel_at_its_mean_time_as_the_mean_of_its_deskewed_points(yaw_rad, atol_m):
    # A sweep of 0.1 s driving 1.2 m: a voxel's centroid deskewed at its points' mean time is the
    # mean of its deskewed points, exactly for a translation, to a few mm with a turn of 0.02 rad.
    from a2do_slam.deskew import motion_compensate

    rng = np.random.default_rng(3)
    xyz = np.column_stack([rng.uniform(-30, 30, (60000, 2)), rng.normal(-1.7, 0.05, 60000)])  # a road, 4 points a voxel
    times_s = rng.uniform(0.0, 0.1, len(xyz))
    T_prev_curr = geometry.make_pose(geometry.so3_exp(np.array([0.0, 0.0, yaw_rad])), np.array([1.2, 0.05, 0.0]))
    keyframe_map = KeyframeMap(scan_voxel_m=0.5, max_range_m=60.0)
    keyframe_map.add(0, xyz, point_times_s=times_s, deskew=lambda p, t: motion_compensate(p, t, T_prev_curr, 0.1))
    # The same voxels (those of the points as measured), each the mean of its points deskewed.
    _, expected = voxel_downsample(xyz, 0.5, motion_compensate(xyz, times_s, T_prev_curr, 0.1))
    kept = keyframe_map.store.get(0).astype(np.float64)
    assert kept.shape == expected.shape
    np.testing.assert_allclose(kept, expected, rtol=0, atol=atol_m)
    assert np.abs(kept - voxel_downsample(xyz, 0.5)[0]).max() > 0.5  # the motion did move them


def test_motion_compensation_puts_a_sweep_back_at_its_stamp():
    """A static scene swept over 0.1 s while driving 1.2 m and turning 3 degrees: each point seen
    from where the sensor was at its own time comes back to where the sensor was at the stamp."""
    import gtsam

    from a2do_slam.deskew import motion_compensate

    rng = np.random.default_rng(3)
    scene = rng.uniform(-40, 40, (5000, 3))
    twist = np.r_[0.0, 0.0, np.radians(3.0), 1.2, 0.05, 0.0]  # over dt = 0.1 s, GTSAM order
    T_prev_curr = gtsam.Pose3.Expmap(twist).matrix()
    times = rng.uniform(-0.05, 0.05, len(scene))
    measured = np.array([geometry.transform_points(geometry.inverse(gtsam.Pose3.Expmap(twist * t / 0.1).matrix()), p[None])[0] for p, t in zip(scene, times)])
    compensated = motion_compensate(measured, times, T_prev_curr, 0.1)
    raw_error = np.linalg.norm(measured - scene, axis=1)
    error = np.linalg.norm(compensated - scene, axis=1)
    assert np.median(raw_error) > 0.3 and error.max() < 1e-6, (np.median(raw_error), error.max())
