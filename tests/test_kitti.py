"""The KITTI odometry reader and the OXTS IMU on the real snippets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.info import summarize_sequence
from a2do_slam.trajectory_io import read_trajectory
from a2do_slam.types import ImuNoise


@pytest.fixture
def seq07(kitti07, oxts07, kitti_gt_poses):
    return open_sequence(
        kitti07,
        DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(oxts07), gt_file=str(kitti_gt_poses / "07.txt")),
    )


def test_info_on_seq07(kitti07):
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt")))
    s = summarize_sequence(seq)
    assert s["frames"] == 10
    assert s["image_size"] == [1226, 370]
    assert 115_000 < s["points_per_scan"]["mean"] < 125_000
    assert s["points_per_scan"]["min"] == 122297 and s["points_per_scan"]["max"] == 122662
    assert s["sensors"] == {"lidar": True, "camera": True, "imu": False}
    assert s["body"] == "lidar"


def test_frames_in_order_with_rgb_images(seq07):
    frames = list(seq07.frames)
    assert [f.index for f in frames] == list(range(10))
    assert np.all(np.diff([f.stamp_ns for f in frames]) > 0)
    assert frames[3].points.dtype == np.float32 and frames[3].points.shape[1] == 4
    assert frames[3].image.shape == (370, 1226, 3) and frames[3].image.dtype == np.uint8
    # OXTS is 10 Hz, synced: one sample per frame.
    assert all(len(f.imu) == 1 for f in frames[1:])


def test_ground_truth_is_in_the_lidar_frame(seq07):
    # The car drives forward: in the Velodyne frame that is +x. The source's ICP check gives
    # 0.087 / 0.112 / 0.161 m for frame pairs 0-1, 4-5, 8-9, the GT 0.092 / 0.114 / 0.165 m.
    G = seq07.ground_truth.poses_T_world_body
    for (a, b), want in zip([(0, 1), (4, 5), (8, 9)], [0.092, 0.114, 0.165]):
        step = geometry.relative(G[a], G[b])[:3, 3]
        assert np.linalg.norm(step) == pytest.approx(want, abs=0.001)
        assert step[0] > 0.98 * np.linalg.norm(step)
    np.testing.assert_allclose(G[0], np.eye(4), atol=1e-9)


def test_camera_model_reproduces_kitti_projection(seq07, kitti07):
    # Projecting with T_body_cam and K must equal KITTI's P2 @ Tr on the same points.
    calib = seq07.calibration
    rows = {line.split(":")[0]: np.array(line.split(":")[1].split(), float) for line in (kitti07 / "calib_with_Tr.txt").read_text().splitlines() if ":" in line}
    P2 = rows["P2"].reshape(3, 4)
    Tr = np.vstack([rows["Tr"].reshape(3, 4), [0, 0, 0, 1]])
    points = seq07[0].points[:, :3].astype(np.float64)
    points = points[points[:, 0] > 5]
    uvw = (P2 @ Tr @ np.c_[points, np.ones(len(points))].T).T
    pix_kitti = uvw[:, :2] / uvw[:, 2:]
    p_cam = geometry.transform_points(geometry.inverse(calib.T_body_cam), points)
    pix_ours = (calib.camera.K @ p_cam.T).T
    pix_ours = pix_ours[:, :2] / pix_ours[:, 2:]
    np.testing.assert_allclose(pix_ours, pix_kitti, atol=1e-4)
    inside = (pix_ours[:, 0] >= 0) & (pix_ours[:, 0] < 1226) & (pix_ours[:, 1] >= 0) & (pix_ours[:, 1] < 370)
    assert inside.mean() > 0.15


def test_oxts_speed_agrees_with_ground_truth(seq07, kitti07, kitti_gt_poses):
    # Over the whole drive (1101 GT frames): GT speed from consecutive poses and times.txt.
    gt = seq07.ground_truth
    dt_s = np.diff(gt.stamps_ns) / 1e9
    speed_gt = np.linalg.norm(np.diff(gt.positions_xyz, axis=0), axis=1) / dt_s
    imu = seq07.imu
    speed_oxts = np.linalg.norm(imu.reference_velocity_m_s, axis=1)
    # Synced OXTS: record i is frame i; compare at the middle of each GT step.
    n = len(speed_gt)
    mid_oxts = 0.5 * (speed_oxts[:n] + speed_oxts[1 : n + 1])
    diff = np.abs(mid_oxts - speed_gt)
    assert np.median(diff) < 0.1
    assert np.corrcoef(mid_oxts, speed_gt)[0, 1] > 0.99


def test_oxts_measures_gravity_and_yaw_in_the_imu_frame(seq07):
    imu = seq07.imu
    # Specific force: about +9.8 m/s^2 along z (up) of the vehicle frame.
    assert np.mean(imu.accel_m_s2[:, 2]) == pytest.approx(9.8, abs=0.15)
    # Total heading change of drive 07 is +6.47 rad (counter-clockwise, about z up).
    dt_s = np.diff(imu.stamps_ns) / 1e9
    assert np.sum(imu.gyro_rad_s[:-1, 2] * dt_s) == pytest.approx(6.47, abs=0.2)
    assert seq07.calibration.T_body_imu[0, 3] == pytest.approx(-0.8086759)


def test_seq00_with_explicit_calib(kitti00):
    seq = open_sequence(kitti00, DatasetConfig(calib_file=str(kitti00 / "calib_with_Tr.txt")))
    assert len(seq) == 10
    assert seq[0].image.shape == (376, 1241, 3)
    # The in-folder poses.txt (SemanticKITTI) is the default reference: 0.673 m for pair 0-1.
    G = seq.ground_truth.poses_T_world_body
    assert np.linalg.norm(geometry.relative(G[0], G[1])[:3, 3]) == pytest.approx(0.673, abs=0.002)
    ref = read_trajectory(kitti00 / "poses.txt")
    assert len(seq.ground_truth) == len(ref)


def test_max_frames(kitti07):
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), max_frames=4))
    assert len(seq) == 4
    assert len(list(seq.frames)) == 4


def test_images_alone_run_with_the_vio_and_an_imu_needs_tr_to_be_placed(kitti07, oxts07, kitti_gt_poses, tmp_path):
    """A KITTI folder of images without its velodyne/: with calib_with_Tr.txt and the OXTS the body
    is still the Velodyne's frame and the shipped VIO runs there (learned APE 0.06 m over the first
    10 frames); with a calib.txt without Tr an IMU cannot be placed (a DataError naming the file);
    without an IMU the body is cam0 and the network runs in a car's frame at it, its rotation the
    camera's (0.064 m; 0.42 m without a rotation, 2.07 m when it ran in cam0's own axes; the car
    moves 1.04 m)."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.errors import DataError
    from a2do_slam.pipeline import run

    images = tmp_path / "07"
    images.mkdir()
    (images / "image_2").symlink_to(kitti07 / "image_2")
    (images / "times.txt").write_text((kitti07 / "times.txt").read_text())
    (images / "calib.txt").write_text((kitti07 / "calib.txt").read_text())
    gt = f"dataset.gt_file={kitti_gt_poses / '07.txt'}"

    def learned_ape(name: str, *settings: str) -> float:
        config = load_config(None, [gt, "run.record_mcap=false", "run.write_map=false", *settings])
        run(images, config, tmp_path / name)
        assert json.loads((tmp_path / name / "timing.json").read_text())["model"]["variant"] == "vio"
        return json.loads((tmp_path / name / "metrics.json").read_text())["sources"]["learned"]["ape_rmse_m"]

    with pytest.raises(DataError, match=r"calib.txt: no 'Tr' line: the IMU's extrinsic is to the Velodyne"):
        open_sequence(images, DatasetConfig(oxts_dir=str(oxts07)))
    assert summarize_sequence(open_sequence(images, DatasetConfig()))["body"] == "camera"  # cam0
    with_tr = DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"))
    assert summarize_sequence(open_sequence(images, with_tr))["body"] == "calibration"  # the Velodyne's, without scans
    assert learned_ape("cam0") < 0.2
    assert learned_ape("velodyne", f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}", f"dataset.oxts_dir={oxts07}") < 0.2


def test_oxts_gyro_that_disagrees_with_its_attitude_is_dropped():
    """A 10 Hz stream turning at 0.2 rad/s about z, its gyro the attitude's own rate: nothing is
    flagged; with 0.15 rad/s (8.6 deg/s) added to wx over records 40-49 those records and the
    windows reaching them are, and the samples far from them are kept."""
    from a2do_slam.datasets import oxts

    n = 100
    stamps_ns = np.arange(n, dtype=np.int64) * 100_000_000
    t_s = stamps_ns * 1e-9
    roll_pitch_yaw = np.stack([np.zeros(n), np.zeros(n), 0.2 * t_s], axis=1)
    gyro = np.tile([0.0, 0.0, 0.2], (n, 1))
    agreeing_deg = oxts.gyro_disagreement_deg(stamps_ns, gyro, roll_pitch_yaw)
    assert np.nanmax(agreeing_deg) < 1e-3  # arccos of a trace: about 1e-6 deg is its precision
    assert not oxts.faulty_gyro_records(stamps_ns, agreeing_deg).any()
    gyro[40:50, 0] += 0.15
    faulty = oxts.faulty_gyro_records(stamps_ns, oxts.gyro_disagreement_deg(stamps_ns, gyro, roll_pitch_yaw))
    assert faulty[40:50].all()
    assert not faulty[:25].any() and not faulty[65:].any()
    imu = oxts.ImuSamples(stamps_ns, gyro, np.tile([0.0, 0.0, 9.81], (n, 1)))
    kept = oxts.attach_oxts_clock(imu, np.arange(n), stamps_ns, faulty=faulty)
    assert len(kept) == n - int(faulty.sum()) and not np.isin(stamps_ns[40:50], kept.stamps_ns).any()


def test_kitti00_oxts_gyro_transient_is_dropped(oxts00, oxts07, caplog):
    """The OXTS of KITTI 00's drive starts with wx and wy at 10-11 deg/s, falling to 0 over 1.4 s,
    while its roll and pitch barely change: its first 18 records are dropped with a warning that
    names the folder (and four stretches further on); KITTI 07's drive keeps every record."""
    from a2do_slam.datasets import oxts

    with caplog.at_level("WARNING", logger="a2do_slam.datasets.oxts"):
        faulty = oxts.read_oxts(oxts00)[2]
    assert faulty[:18].all() and not faulty[18:30].any()
    assert 50 < faulty.sum() < 200
    assert "2011_10_03_drive_0027_oxts" in caplog.text and "0-17" in caplog.text
    assert not oxts.read_oxts(oxts07)[2].any()


def test_the_records_the_synced_oxts_interpolated_are_dropped(oxts00, oxts07, caplog):
    """KITTI 00's synced OXTS fills lost packets by interpolation: 134 records in 9 stretches whose
    GPS modes are -1, each record's every field on the straight line in time between its
    neighbours (a gyro rate ramping evenly while the attitude turns at one rate); no measured
    record is. They are dropped with the gyro check's; KITTI 07's has none."""
    from a2do_slam.datasets import oxts

    stamps_ns, rows = oxts.read_oxts_rows(oxts.find_oxts_dir(oxts00))
    interpolated = oxts.interpolated_records(rows)
    assert interpolated.sum() == 134 and oxts._ranges(np.nonzero(interpolated)[0], most=9).count("-") == 9
    t_s = (stamps_ns - stamps_ns[0]) * 1e-9
    columns = [oxts.COL_ROLL, oxts.COL_PITCH, oxts.COL_YAW, oxts.COL_AX, oxts.COL_AY, oxts.COL_AZ, oxts.COL_WX, oxts.COL_WY, oxts.COL_WZ]
    slopes = np.diff(rows[:, columns], axis=0) / np.diff(t_s)[:, None]  # (N - 1, 9) their rates between records
    # Record r (1..N-2) on the line through its neighbours: the same rate before and after it.
    on_a_line = np.all(np.abs(np.diff(slopes, axis=0)) <= 1e-3 * (np.abs(slopes[1:]) + np.abs(slopes[:-1])) + 1e-7, axis=1)
    np.testing.assert_array_equal(on_a_line, interpolated[1:-1])
    with caplog.at_level("WARNING", logger="a2do_slam.datasets.oxts"):
        dropped = oxts.read_oxts(oxts00)[2]
    assert dropped[interpolated].all() and "134 of 4544 records" in caplog.text and "347-361" in caplog.text
    assert not oxts.interpolated_records(oxts.read_oxts_rows(oxts.find_oxts_dir(oxts07))[1]).any()


def test_kitti00_with_its_oxts_runs_without_the_faulty_gyro(kitti00, oxts00, tmp_path):
    """The default run on KITTI 00's first 10 frames with its OXTS: fused APE 0.008 m, the run
    without the OXTS's as well; with the gyro's transient taken (before it was dropped) the learned
    rotation erred 0.5-1.4 deg a step, the cross-check dropped KISS-ICP in 8 of 9 steps and the
    fused APE was 0.097 m. The stretch without samples is warned of once by the smoother."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run

    config = load_config(None, [f"dataset.calib_file={kitti00 / 'calib_with_Tr.txt'}", f"dataset.oxts_dir={oxts00}", "run.record_mcap=false", "run.write_map=false"])
    run(kitti00, config, tmp_path / "run")
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["sources"]["fused"]["ape_rmse_m"] < 0.03
    log_text = (tmp_path / "run" / "run.log").read_text()
    assert "1 gap in the IMU stream" in log_text  # the dropped records, said where the run's log has it
    assert log_text.count("smoother: imu_gap") == 1  # its 9 keyframes without samples, warned of once
    assert "the smoother holds each IMU sample over the interval before it (smoother.imu_sample_rule: auto)" in log_text  # an OXTS's records


def test_over_the_whole_kitti_drives_the_gyros_sigma_holds_for_the_oxts(oxts07, oxts00):
    """The shipped model's sigma for a gyro's step (fitted on the simulated gyro) against the OXTS
    gyro's errors over the whole drives of KITTI 07 and 00 (bench.kitti_oxts): 58-90 % inside 1
    sigma per axis and 82-98 % inside 2 measured; the mean of a step's two records, which a
    record's rate (the mean over the interval that ends at it) does not call for, 21-54 %."""
    import torch

    from bench.kitti_oxts import drive_figures

    blob = torch.load(Path(__file__).parents[1] / "frontend" / "models" / "a2do_compact_lvio.pt", map_location="cpu", weights_only=False)
    sigma_rad = np.asarray(blob["gyro_rotation_sigma_rad"], np.float64)
    for sequence in ("07", "00"):
        figures = drive_figures(oxts07.parents[1], sequence, sigma_rad)
        assert figures["steps"] > 1000
        inside_1, inside_2 = np.array(figures["stream_rule"]["inside_1_sigma"]), np.array(figures["stream_rule"]["inside_2_sigma"])
        assert (inside_1 > 0.5).all() and (inside_1 < 0.95).all(), (sequence, inside_1)
        assert (inside_2 > 0.75).all(), (sequence, inside_2)
        assert (np.array(figures["mean_of_two_records"]["inside_1_sigma"]) < 0.6).all()
        assert 4e-4 < figures["gyro_noise_density_rad_s_sqrt_hz"] < 2e-3
        # The accelerometer's records are their interval's mean as well: the held rule's change of
        # velocity over 5 and 10 steps errs less than the mean of two on every axis (measured 8-38 %).
        for window in ("5_steps", "10_steps"):
            change = figures["accelerometer_velocity_change"][window]
            assert (np.array(change["held"]["q68_m_s"]) < np.array(change["midpoint"]["q68_m_s"])).all(), (sequence, window, change)
            assert abs(change["held"]["gravity_m_s2"] - 9.81) < 0.05


def test_the_smoother_over_kitti_00s_dropped_oxts_records_holds_no_sample_across_them(oxts00):
    """bench.kitti_oxts_fusion: KITTI 00's whole drive, its OXTS beside a synthetic odometry (the
    ground truth's steps with 0.03 deg and 2 cm of noise). Holding the last record across the
    stretches the reader drops put the fused APE at 275 m, above the odometry alone (4.6 m); now
    2.8 m: the 171 dropped records' keyframes take no IMU factor, and so does the first after each
    of the 8 stretches past the first (its record's interval spans the gap)."""
    from bench.kitti_oxts_fusion import drive_figures

    figures = drive_figures(oxts00.parents[1], "00", np.radians(0.03), 0.02, ImuNoise())
    assert figures["keyframes_without_imu_factor"] == 171 + 8
    assert figures["ape_fused_m"] < figures["ape_odometry_alone_m"], figures
