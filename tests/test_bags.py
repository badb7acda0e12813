"""ROS 1 bags, ROS 2 bags (sqlite3, mcap) and plain MCAP: written from simulated and real data,
read back identical; per-point times in every unit; NaN points; clear errors."""

from __future__ import annotations

import logging
import re
import subprocess
import sys

import numpy as np
import pytest

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.datasets.bag_writer import BagWriter, write_sequence_bag
from a2do_slam.errors import DataError
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.types import ImuNoise
from tests.conftest import shared_path


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory):
    return simulate(SCENARIOS["Town05_dynamic_clear_noon"], 4, 11, tmp_path_factory.mktemp("sim") / "drive")


def assert_same_frames(a, b):
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)
    for fa, fb in zip(a.frames, b.frames):
        if fa.points is not None:
            np.testing.assert_array_equal(fa.points, fb.points)
        if fa.point_times_s is not None:
            np.testing.assert_allclose(fa.point_times_s, fb.point_times_s, atol=1e-6)
        if fa.image is not None:
            np.testing.assert_array_equal(fa.image, fb.image)
        np.testing.assert_array_equal(fa.imu.stamps_ns, fb.imu.stamps_ns)
        np.testing.assert_allclose(fa.imu.gyro_rad_s, fb.imu.gyro_rad_s)
        np.testing.assert_allclose(fa.imu.accel_m_s2, fb.imu.accel_m_s2)


@pytest.mark.parametrize("ros1, storage", [(True, None), (False, "sqlite3"), (False, "mcap")])
def test_simulated_drive_round_trips(sim_drive, tmp_path, ros1, storage):
    source = open_sequence(sim_drive, DatasetConfig())
    bag = tmp_path / ("drive.bag" if ros1 else "drive_bag")
    write_sequence_bag(source, bag, ros1=ros1, storage=storage or "mcap")
    back = open_sequence(bag, DatasetConfig())
    assert_same_frames(source, back)
    np.testing.assert_allclose(back.calibration.T_body_imu, source.calibration.T_body_imu, atol=1e-9)
    np.testing.assert_allclose(back.calibration.T_body_cam, source.calibration.T_body_cam, atol=1e-9)
    assert back.calibration.camera == source.calibration.camera  # the intrinsics, from /camera_info
    np.testing.assert_allclose(back.ground_truth.poses_T_world_body, source.ground_truth.poses_T_world_body, atol=1e-9)


def test_plain_mcap_file(sim_drive, tmp_path):
    source = open_sequence(sim_drive, DatasetConfig())
    folder = tmp_path / "drive_bag"
    write_sequence_bag(source, folder, storage="mcap")
    mcap_file = next(folder.glob("*.mcap"))
    back = open_sequence(mcap_file, DatasetConfig())
    assert_same_frames(source, back)


@pytest.mark.parametrize(
    "field, unit, absolute",
    [(("t", "u4", "ns"), "ns", False), (("time", "f4", "s"), "s", False), (("timestamp", "f8", "s"), "s", True), (("offset_time", "u4", "us"), "us", False)],
)
def test_point_times_in_every_unit_and_nan_points(tmp_path, field, unit, absolute, caplog):
    rng = np.random.default_rng(0)
    path = tmp_path / "cloud.bag"
    stamps = [1_700_000_000_000_000_000 + k * 100_000_000 for k in range(3)]
    clouds = []
    with BagWriter(path, ros1=True) as w:
        for s in stamps:
            pts = np.c_[rng.uniform(-20, 20, (500, 3)), rng.uniform(0, 1, 500)].astype(np.float32)
            times = np.sort(rng.uniform(0.0, 0.1, 500))  # after the header stamp (sweep start), as drivers write them
            clouds.append((pts, times))
            w.write("/lidar", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, pts, times, field, nan_rows=37, absolute=absolute))
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(path, DatasetConfig())
    for k, frame in enumerate(seq.frames):
        pts, times = clouds[k]
        np.testing.assert_array_equal(frame.points, pts)  # NaN points gone, the rest in order
        assert frame.dropped_points == 37
        tol = {"ns": 1e-8, "us": 1e-6, "s": 1e-6}[unit]
        np.testing.assert_allclose(frame.point_times_s, times, atol=tol)
    assert any("dropped 37 non-finite points" in r.getMessage() for r in caplog.records)


def test_euroc_micro_bag_equals_the_direct_reader(euroc_micro, tmp_path):
    direct = open_sequence(euroc_micro, DatasetConfig())
    write_sequence_bag(direct, tmp_path / "v101")
    back = open_sequence(tmp_path / "v101", DatasetConfig())
    assert_same_frames(direct, back)
    np.testing.assert_allclose(back.calibration.T_body_imu, direct.calibration.T_body_imu, atol=1e-9)
    np.testing.assert_array_equal(back.calibration.T_body_cam, np.eye(4))  # no LiDAR: the body is the camera
    assert back.calibration.camera == direct.calibration.camera


def test_a_bag_takes_its_ground_truth_from_a_file_and_runs_as_the_dataset_it_was_made_from(euroc_micro, tmp_path):
    """dataset.gt_file: the body's poses with stamps, instead of a /ground_truth topic; a camera-only
    bag (images, camera_info, IMU) runs with the shipped VIO as the EuRoC folder does (levelled by
    gravity: 0.10 m, test_euroc)."""
    import json

    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run
    from a2do_slam.trajectory_io import write_trajectory

    direct = open_sequence(euroc_micro, DatasetConfig(gt_file=str(euroc_micro / "evo_trajectories" / "V101_gt.txt")))
    write_sequence_bag(open_sequence(euroc_micro, DatasetConfig()), tmp_path / "v101")
    gt_file = tmp_path / "cam0_gt.tum.txt"
    write_trajectory(gt_file, direct.ground_truth, fmt="tum")
    back = open_sequence(tmp_path / "v101", DatasetConfig(gt_file=str(gt_file)))
    np.testing.assert_allclose(back.ground_truth.poses_T_world_body, direct.ground_truth.poses_T_world_body, atol=1e-6)
    with pytest.raises(DataError, match="needs stamps"):
        open_sequence(tmp_path / "v101", DatasetConfig(gt_file=str(shared_path("kitti_odometry_poses", "poses", "07.txt"))))
    with pytest.raises(DataError, match="not found"):
        open_sequence(tmp_path / "v101", DatasetConfig(gt_file=str(tmp_path / "missing.txt")))
    config = load_config(None, [f"dataset.gt_file={gt_file}", "dataset.level_camera_by_gravity=true", "run.record_mcap=false", "run.write_map=false"])
    run(tmp_path / "v101", config, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "timing.json").read_text())["model"]["variant"] == "vio"
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["sources"]["learned"]["ape_rmse_m"] < 0.2


def _imu_only_bag(path):
    with BagWriter(path, ros1=True) as w:
        for k in range(5):
            s = 1_000_000_000 + k * 10_000_000
            w.write("/imu", "sensor_msgs/msg/Imu", s, w.factory.imu(s, [0, 0, 0], [0, 0, 9.8]))


def test_errors_are_clear(tmp_path, sim_drive):
    _imu_only_bag(tmp_path / "imu.bag")
    with pytest.raises(DataError, match="no point cloud topic and no image topic"):
        open_sequence(tmp_path / "imu.bag", DatasetConfig())
    # Two candidate point cloud topics without a choice; then with one.
    path = tmp_path / "two.bag"
    pts = np.zeros((200, 4), np.float32) + 1.0
    with BagWriter(path, ros1=True) as w:
        for topic in ("/velodyne_front", "/velodyne_rear"):
            w.write(topic, "sensor_msgs/msg/PointCloud2", 1_000, w.factory.pointcloud2(1_000, pts))
    with pytest.raises(DataError, match=r"2 candidate lidar topics \(/velodyne_front, /velodyne_rear\)"):
        open_sequence(path, DatasetConfig())
    assert len(open_sequence(path, DatasetConfig(lidar_topic="/velodyne_rear"))) == 1
    # A named topic of the wrong type.
    with pytest.raises(DataError, match="topic '/imu' is sensor_msgs/msg/Imu, not a lidar type"):
        open_sequence(tmp_path / "imu.bag", DatasetConfig(lidar_topic="/imu"))
    with pytest.raises(DataError, match="no topic '/nothing'"):
        open_sequence(path, DatasetConfig(lidar_topic="/nothing"))


def test_truncated_bag_keeps_what_was_readable(sim_drive, tmp_path, caplog):
    source = open_sequence(sim_drive, DatasetConfig())
    folder = tmp_path / "drive_bag"
    write_sequence_bag(source, folder, storage="mcap")
    mcap_file = next(folder.glob("*.mcap"))
    data = mcap_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(cut, DatasetConfig())
    assert 1 <= len(seq) < len(source)
    assert any("stopped after" in r.getMessage() and "unreadable" in r.getMessage() for r in caplog.records)


def test_convert_cli(euroc_micro, tmp_path):
    out = tmp_path / "v101_bag"
    r = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "convert", str(euroc_micro), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "metadata.yaml").is_file() and list(out.glob("*.mcap"))
    # EuRoC's IMU noise (its sensor.yaml) is no ROS message's: the YAML that convert prints brings it back.
    block = re.search(r"imu: \{.*\}", r.stdout).group(0)
    euroc_noise = open_sequence(euroc_micro, DatasetConfig()).calibration.imu_noise
    assert open_sequence(out, DatasetConfig()).calibration.imu_noise == ImuNoise()
    (tmp_path / "calib.yaml").write_text(block + "\n")
    assert open_sequence(out, DatasetConfig(calib_file=str(tmp_path / "calib.yaml"))).calibration.imu_noise == euroc_noise
    r = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "info", str(out), "--json"], capture_output=True, text=True)
    assert r.returncode == 0 and '"frames": 95' in r.stdout
    r = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "convert", str(euroc_micro), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "already exists" in r.stderr


def test_truncated_ros1_bag_is_read_sequentially(tmp_path, caplog):
    rng = np.random.default_rng(3)
    path = tmp_path / "full.bag"
    with BagWriter(path, ros1=True) as w:
        for k in range(20):
            s = 1_000_000_000 + k * 100_000_000
            w.write("/points", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, rng.uniform(-10, 10, (20000, 4)).astype(np.float32)))
    data = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(cut, DatasetConfig())
    full = open_sequence(path, DatasetConfig())
    assert 1 <= len(seq) < len(full)
    for i in range(len(seq)):
        np.testing.assert_array_equal(seq[i].points, full[i].points)
    messages = [r.getMessage() for r in caplog.records]
    assert any("index is missing or damaged" in m for m in messages)
    assert any(f"read {len(seq)} messages sequentially" in m for m in messages)


def _xt32_scan(rng) -> np.ndarray:
    """A PandarXT-32-like scan: 32 beams 1 degree apart from +15 to -16, 360 columns, walls 20 m off."""
    elevation = np.radians(np.repeat(np.arange(15.0, -17.0, -1.0), 360))
    azimuth = np.radians(np.tile(np.arange(360.0), 32))
    r = 20.0 + rng.uniform(-0.05, 0.05, elevation.shape)
    xyz = np.c_[r * np.cos(elevation) * np.cos(azimuth), r * np.cos(elevation) * np.sin(azimuth), r * np.sin(elevation)]
    return np.c_[xyz, np.ones(len(xyz))].astype(np.float32)


def _snail_like_bag(path, rng):
    """The snail_radar preset's topics, with a second camera beside the left one."""
    with BagWriter(path, ros1=True) as w:
        for k in range(3):
            s = 1_700_000_000_000_000_000 + k * 100_000_000
            w.write("/hesai/pandar", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, _xt32_scan(rng)))
            for topic, grey in (("/zed2i/zed_node/left_raw/image_raw_gray/compressed", 60), ("/zed2i/zed_node/right_raw/image_raw_gray/compressed", 200)):
                w.write(topic, "sensor_msgs/msg/Image", s, w.factory.image(s, np.full((8, 12, 3), grey, np.uint8)))
            for j in range(10):
                w.write("/x36d/imu_raw", "sensor_msgs/msg/Imu", s - 90_000_000 + j * 10_000_000, w.factory.imu(s - 90_000_000 + j * 10_000_000, [0, 0, 0], [0, 0, 9.8]))


def test_the_snail_radar_preset_takes_the_left_camera_and_the_pandar_xt32s_geometry(tmp_path, caplog):
    from a2do_slam.config import load_config
    from a2do_slam.datasets.lidar_fov import scan_elevations
    from a2do_slam.pipeline import frame_window, warn_on_lidar_model

    path = tmp_path / "snail.bag"
    _snail_like_bag(path, np.random.default_rng(0))
    with pytest.raises(DataError, match=r"2 candidate image topics .*: choose one with dataset.image_topic"):
        open_sequence(path, DatasetConfig())
    seq = open_sequence(path, DatasetConfig(bag_preset="snail_radar"))
    assert seq[0].image[0, 0, 0] == 60  # the left camera's
    lidar = seq.calibration.lidar
    assert (lidar.beams, lidar.fov_up_deg, lidar.fov_down_deg, lidar.horizontal_resolution) == (32, 15.0, -16.0, 2000)
    assert scan_elevations(seq[0].points, lidar).share_outside == 0.0
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        warn_on_lidar_model(seq, frame_window(len(seq), DatasetConfig()), load_config(None, []))
    assert "outside the LiDAR model" not in caplog.text  # the scan fits its model
    assert "the shipped model's confidence was calibrated on the HDL-64E; on this 32-beam LiDAR its sigmas do not hold" in caplog.text
    # The same bag with the image topic named and no preset: KITTI's HDL-64E, which the scan does not fit.
    plain = open_sequence(path, DatasetConfig(image_topic="/zed2i/zed_node/left_raw/image_raw_gray/compressed"))
    assert plain.calibration.lidar.beams == 64
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        elevations = warn_on_lidar_model(plain, frame_window(len(plain), DatasetConfig()), load_config(None, []))
    assert elevations.share_outside == pytest.approx(13 / 32)  # the beams from +3 to +15 degrees
    assert "frame 0: 41 % of the scan's returns lie outside the LiDAR model's elevations (+2.0 to -24.8 deg, 64 beams), the scan spans +15.0 to -16.0 deg" in caplog.text
    assert "shipped model's confidence" not in caplog.text  # (the HDL-64E, as far as the run knows)
    assert "name the sensor with dataset.lidar_sensor (hdl64e, pandar_xt32, vlp16) or as lidar: {beams, fov_up_deg, fov_down_deg} in a calibration YAML" in caplog.text
    named = open_sequence(path, DatasetConfig(image_topic="/zed2i/zed_node/left_raw/image_raw_gray/compressed", lidar_sensor="pandar_xt32"))
    assert named.calibration.lidar == lidar  # the setting names it where the bag cannot
    from a2do_slam.info import format_summary, summarize_sequence

    assert "lidar model: 64 beams, +2.0 to -24.8 deg; a scan spans +15.0 to -16.0 deg (41 % of the scan's returns" in format_summary(summarize_sequence(plain))
    assert "lidar model: 32 beams, +15.0 to -16.0 deg; a scan spans +15.0 to -16.0 deg\n" in format_summary(summarize_sequence(seq))


def test_a_calibration_yaml_names_the_lidar(tmp_path):
    path = tmp_path / "snail.bag"
    _snail_like_bag(path, np.random.default_rng(1))
    calib = tmp_path / "calib.yaml"
    calib.write_text("lidar: {beams: 32, fov_up_deg: 15.0, fov_down_deg: -16.0, max_range_m: 80}\n")
    seq = open_sequence(path, DatasetConfig(calib_file=str(calib), image_topic="/zed2i/zed_node/left_raw/image_raw_gray/compressed"))
    assert (seq.calibration.lidar.beams, seq.calibration.lidar.max_range_m, seq.calibration.lidar.horizontal_resolution) == (32, 80.0, 2048)
    calib.write_text("imu: {accelerometer_noise_density: 0.002, gyroscope_random_walk: 2.0e-5}\n")
    noise = open_sequence(path, DatasetConfig(calib_file=str(calib), image_topic="/zed2i/zed_node/left_raw/image_raw_gray/compressed")).calibration.imu_noise
    assert noise == ImuNoise(accel_noise_density_m_s2_sqrt_hz=0.002, gyro_random_walk_rad_s2_sqrt_hz=2.0e-5)  # the defaults for the rest
    for text, fragment in (
        ("lidar: {beams: 32}\n", "lidar needs beams, fov_up_deg, fov_down_deg"),
        ("lidar: {beams: 32, fov_up_deg: 15, fov_down_deg: -16, rings: 4}\n", "lidar: unknown keys rings"),
        ("lidar: {beams: 32, fov_up_deg: -16, fov_down_deg: 15}\n", "fov_up_deg above fov_down_deg"),
        ("lidar: {beams: many, fov_up_deg: 15, fov_down_deg: -16}\n", "every value must be a number"),
        ("imu: {gyroscope_noise_density: 1.0e-4, gyro_bias: 2}\n", "imu: unknown keys gyro_bias"),
        ("imu: {accelerometer_noise_density: -0.002}\n", "imu: every noise density and random walk must be positive"),
        ("imu: {accelerometer_noise_density: low}\n", "imu: every value must be a number"),
        ("imu: 0.002\n", "imu needs one or more of gyroscope_noise_density"),
    ):
        calib.write_text(text)
        with pytest.raises(DataError, match=fragment) as err:
            open_sequence(path, DatasetConfig(calib_file=str(calib), image_topic="/zed2i/zed_node/left_raw/image_raw_gray/compressed"))
        assert str(calib) in str(err.value)


def test_a_converted_pandar_xt32_drive_reads_back_with_the_yaml_convert_prints(tmp_path):
    from a2do_slam.types import PANDAR_XT32
    from tests.test_bad_input import run_cli

    drive = simulate(SCENARIOS["Town03_static_clear_noon"], 3, 1, tmp_path / "xt32", camera=False, lidar_sensor="pandar_xt32")
    result = run_cli("convert", drive, "--out", tmp_path / "xt32_bag")
    assert result.returncode == 0, result.stderr
    block = re.search(r"lidar: \{.*\}", result.stdout).group(0)
    assert open_sequence(tmp_path / "xt32_bag", DatasetConfig()).calibration.lidar.beams == 64  # no ROS message carries it
    (tmp_path / "calib.yaml").write_text(block + "\n")
    back = open_sequence(tmp_path / "xt32_bag", DatasetConfig(calib_file=str(tmp_path / "calib.yaml")))
    assert back.calibration.lidar == PANDAR_XT32
    np.testing.assert_allclose(back.calibration.T_body_imu, open_sequence(drive, DatasetConfig()).calibration.T_body_imu, atol=1e-9)  # still from /tf_static
    assert_same_frames(open_sequence(drive, DatasetConfig()), back)


def test_the_named_lidar_sensors_are_the_settings_choices():
    import typing

    from a2do_slam.types import LIDAR_SENSORS

    choices = typing.get_args(DatasetConfig.model_fields["lidar_sensor"].annotation)
    assert choices == ("auto", *LIDAR_SENSORS)


def test_a_message_that_does_not_decode_is_left_out_and_said_once_per_topic(tmp_path, caplog):
    """A truncated cloud or image among good ones is left out with one warning per topic (the
    frames go on without it); a topic none of whose messages decodes is an error naming it."""
    from dataclasses import replace

    rng = np.random.default_rng(5)
    path = tmp_path / "damaged.bag"
    scans = [rng.uniform(-20, 20, (3000, 4)).astype(np.float32) for _ in range(6)]
    with BagWriter(path, ros1=True) as w:
        for k in range(6):
            s = 1_000_000_000 + k * 100_000_000
            cloud = w.factory.pointcloud2(s, scans[k])
            image = w.factory.image(s, np.full((8, 12, 3), 10 * k, np.uint8))
            if k == 2:
                cloud = replace(cloud, data=cloud.data[: len(cloud.data) // 2])  # a cut message
            if k == 4:
                image = replace(image, data=image.data[:100])
            w.write("/points", "sensor_msgs/msg/PointCloud2", s, cloud)
            w.write("/image", "sensor_msgs/msg/Image", s, image)
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(path, DatasetConfig())
    assert len(seq) == 5
    np.testing.assert_array_equal(seq[2].points, scans[3])  # the cut scan's frame is left out
    assert seq[3].image is None and seq[2].image[0, 0, 0] == 30 and seq[4].image[0, 0, 0] == 50
    messages = [r.getMessage() for r in caplog.records]
    assert any("/points: 1 of 6 messages do not decode and are left out (the first, after 2 that decoded: PointCloud2 data holds" in m for m in messages)
    assert any("/image: 1 of 6 messages do not decode and are left out (the first, after 4 that decoded: Image data holds 100 bytes" in m for m in messages)

    broken = tmp_path / "broken_jpegs.bag"
    with BagWriter(broken, ros1=True) as w:
        for k in range(3):
            s = 1_000_000_000 + k * 100_000_000
            jpeg = w.factory.T["sensor_msgs/msg/CompressedImage"](header=w.factory.header(s, "camera"), format="jpeg", data=np.frombuffer(b"not a jpeg", np.uint8))
            w.write("/camera/compressed", "sensor_msgs/msg/CompressedImage", s, jpeg)
    with pytest.raises(DataError, match=r"broken_jpegs.bag \(frame 0\): /camera/compressed: no message decodes \(3 tried; the first: CompressedImage does not decode\)"):
        open_sequence(broken, DatasetConfig())


def test_the_temporary_frame_store_gives_back_what_it_was_given_from_any_thread():
    from concurrent.futures import ThreadPoolExecutor

    from a2do_slam.datasets.spill import SpillFile

    rng = np.random.default_rng(2)
    arrays = [rng.normal(size=(1000, 4)).astype(np.float32), np.zeros((0, 4), np.float32), rng.integers(0, 255, (8, 12, 3), dtype=np.uint8), rng.normal(size=777)]
    spill = SpillFile(memory_budget_bytes=20_000)  # the first three in memory (16 288 bytes), the last past it in the file
    keys = [spill.add(a) for a in arrays]
    assert spill.memory_bytes == sum(a.nbytes for a in arrays[:3]) and spill.file_bytes == arrays[3].nbytes
    for k, a in zip(keys, arrays):
        back = spill[k]
        np.testing.assert_array_equal(back, a)
        assert back.dtype == a.dtype and back.flags.writeable
    spill[keys[0]][:] = 0.0  # a copy: the store keeps its own
    np.testing.assert_array_equal(spill[keys[0]], arrays[0])
    with ThreadPoolExecutor(4) as pool:
        backs = list(pool.map(lambda k: spill[k], [keys[0], keys[2], keys[3]] * 20))
    for back, a in zip(backs, [arrays[0], arrays[2], arrays[3]] * 20):
        np.testing.assert_array_equal(back, a)
    k = spill.add(np.arange(5))  # adding after reading goes on at the end
    np.testing.assert_array_equal(spill[k], np.arange(5))
    np.testing.assert_array_equal(spill[keys[3]], arrays[3])


def test_an_open_bag_keeps_its_clouds_and_images_in_memory_only_up_to_its_budget(tmp_path):
    """30 scans of 60 000 points and their images (about 30 MB decoded): opened with no memory for
    them, the sequence holds under a tenth of that (they are in its temporary file); with 10 MiB,
    about that; and either gives the frames back."""
    import tracemalloc

    rng = np.random.default_rng(4)
    path = tmp_path / "long.bag"
    scans = []
    with BagWriter(path, ros1=True) as w:
        for k in range(30):
            s = 1_000_000_000 + k * 100_000_000
            scans.append(rng.uniform(-30, 30, (60_000, 4)).astype(np.float32))
            w.write("/points", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, scans[-1]))
            w.write("/image", "sensor_msgs/msg/Image", s, w.factory.image(s, np.full((120, 160, 3), k, np.uint8)))
    decoded_bytes = sum(scan.nbytes for scan in scans) + 30 * 120 * 160 * 3
    for budget_mb, most in ((0, 0.1 * decoded_bytes), (10, 10 * 2**20 + 0.1 * decoded_bytes)):
        tracemalloc.start()
        try:
            seq = open_sequence(path, DatasetConfig(bag_frames_memory_mb=budget_mb))
            held, _ = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert held < most, (budget_mb, held, decoded_bytes)
        assert len(seq) == 30
        for i in (0, 17, 29):
            np.testing.assert_array_equal(seq[i].points, scans[i])
            assert seq[i].image.shape == (120, 160, 3) and seq[i].image[0, 0, 0] == i
    assert held > 8 * 2**20  # the budget is used


def test_a_full_temporary_folder_is_an_error_that_names_it_and_its_setting(tmp_path, monkeypatch):
    import errno

    from a2do_slam.datasets.spill import SpillFile

    spill = SpillFile(directory=str(tmp_path))

    class FullDisk:
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def tell(self):
            return 0

    monkeypatch.setattr(spill, "_file", FullDisk())
    with pytest.raises(OSError) as raised:
        spill.add(np.ones(10))
    assert raised.value.filename == str(tmp_path) and raised.value.errno == errno.ENOSPC
    assert "No space left on device" in str(raised.value) and "TMPDIR" in str(raised.value)


def test_opening_a_bag_says_how_far_it_has_read(sim_drive, tmp_path):
    """progress(done, total) after each message of the topics taken: the bag folder's index gives
    the total, a plain .mcap file read without one gives none."""
    source = open_sequence(sim_drive, DatasetConfig())
    folder = tmp_path / "drive_bag"
    write_sequence_bag(source, folder, storage="mcap")
    calls = []
    seq = open_sequence(folder, DatasetConfig(), progress=lambda done, total: calls.append((done, total)))
    assert len(seq) == len(source)
    done, totals = [c[0] for c in calls], {c[1] for c in calls}
    assert done == list(range(len(calls))) and totals == {len(calls) - 1}  # from (0, total) on
    assert len(calls) > len(source) * 3  # clouds, images, IMU samples, poses, ...
    calls.clear()
    open_sequence(next(folder.glob("*.mcap")), DatasetConfig(), progress=lambda done, total: calls.append((done, total)))
    assert calls and {c[1] for c in calls} == {None}


def test_a_bag_with_max_frames_is_read_only_as_far_as_those_frames(tmp_path):
    """dataset.max_frames: the first frames, their images and IMU samples as a whole read gives
    them, from a read that stops about 2 s of record time past them."""
    rng = np.random.default_rng(6)
    path = tmp_path / "drive.bag"
    with BagWriter(path, ros1=True) as w:
        for k in range(60):  # 6 s at 10 Hz, IMU at 100 Hz
            s = 1_000_000_000 + k * 100_000_000
            w.write("/points", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, rng.uniform(-10, 10, (500, 4)).astype(np.float32)))
            w.write("/image", "sensor_msgs/msg/Image", s + 5_000_000, w.factory.image(s, np.full((8, 12, 3), k, np.uint8)))
            for j in range(10):
                t = s + j * 10_000_000
                w.write("/imu", "sensor_msgs/msg/Imu", t, w.factory.imu(t, [0.01 * k, 0, 0], [0, 0, 9.8]))
    counts = {}
    full = open_sequence(path, DatasetConfig(), progress=lambda done, total: counts.__setitem__("full", done))
    first = open_sequence(path, DatasetConfig(max_frames=5), progress=lambda done, total: counts.__setitem__("first", done))
    assert len(full) == 60 and len(first) == 5
    for i in range(5):
        np.testing.assert_array_equal(first[i].points, full[i].points)
        np.testing.assert_array_equal(first[i].image, full[i].image)
        np.testing.assert_array_equal(first[i].imu.stamps_ns, full[i].imu.stamps_ns)
    assert counts["first"] < 0.5 * counts["full"]
    # first_frame counts in: the frames up to first_frame + max_frames.
    assert len(open_sequence(path, DatasetConfig(first_frame=10, max_frames=5))) == 15


def test_compressed_images_are_kept_as_they_came_and_one_that_does_not_decode_leaves_its_frame_without_the_camera(tmp_path, caplog):
    """A bag's PNG images are stored compressed (far under their pixels) and decoded as their frame
    is read, to the pixels written; the one that is garbage is found then: its frame runs on its
    scan without the camera, with a warning naming the topic and the frame."""
    import cv2

    rng = np.random.default_rng(8)
    path = tmp_path / "png.bag"
    pictures = []
    with BagWriter(path, ros1=True) as w:
        for k in range(6):
            s = 1_000_000_000 + k * 100_000_000
            w.write("/points", "sensor_msgs/msg/PointCloud2", s, w.factory.pointcloud2(s, rng.uniform(-10, 10, (500, 4)).astype(np.float32)))
            pictures.append(np.full((120, 160, 3), 20 * k, np.uint8))
            data = b"not a png" if k == 3 else cv2.imencode(".png", cv2.cvtColor(pictures[-1], cv2.COLOR_RGB2BGR))[1].tobytes()
            message = w.factory.T["sensor_msgs/msg/CompressedImage"](header=w.factory.header(s, "camera"), format="png", data=np.frombuffer(data, np.uint8))
            w.write("/camera/compressed", "sensor_msgs/msg/CompressedImage", s, message)
    seq = open_sequence(path, DatasetConfig())
    clouds_bytes = 6 * 500 * 16
    assert len(seq) == 6 and seq._spill.memory_bytes - clouds_bytes < 0.1 * 6 * pictures[0].nbytes
    with caplog.at_level(logging.WARNING):
        frames = [seq[i] for i in range(6)]
    for k in (0, 1, 2, 4, 5):
        np.testing.assert_array_equal(frames[k].image, pictures[k])
    assert frames[3].image is None and frames[3].points is not None
    assert "/camera/compressed (frame 3): CompressedImage does not decode; the frame runs without the camera" in caplog.text


def test_a_big_endian_cloud_decodes_as_its_little_endian_twin():
    from types import SimpleNamespace

    from a2do_slam.datasets.ros_messages import decode_pointcloud2

    clouds = {}
    for endian in ("<", ">"):
        dtype = np.dtype({"names": ["x", "y", "z", "intensity", "t"], "formats": [endian + "f4"] * 4 + [endian + "f8"], "offsets": [0, 4, 8, 16, 24], "itemsize": 32})
        records = np.zeros(300, dtype)
        for name, values in zip(dtype.names, np.random.default_rng(9).normal(size=(5, 300))):
            records[name] = values
        records["x"][::10] = np.nan
        fields = [SimpleNamespace(name=n, offset=o, datatype=8 if n == "t" else 7, count=1) for n, o in zip(dtype.names, (0, 4, 8, 16, 24))]
        msg = SimpleNamespace(height=1, width=300, fields=fields, point_step=32, is_bigendian=endian == ">", data=np.frombuffer(records.tobytes(), np.uint8),
                              header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0)))
        clouds[endian] = decode_pointcloud2(msg, "s")
    assert clouds["<"][2] == clouds[">"][2] == 30  # the NaN rows dropped, with their times
    np.testing.assert_array_equal(clouds["<"][0], clouds[">"][0])
    np.testing.assert_array_equal(clouds["<"][1], clouds[">"][1])
    assert clouds["<"][0].shape == (270, 4) and np.isfinite(clouds["<"][0]).all()
