"""The standstill a sequence starts with (a2do_slam.datasets.standstill), found by the camera, the
LiDAR and a GNSS/INS velocity: synthetic image and scan streams whose motion is known, simulated
drives (they start rolling; the parked one with and without its camera, and in traffic), EuRoC's
MAV (standing on the floor for the whole snippet) and KITTI 07 (in a curve)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.datasets.standstill import MAX_STILL_DISPARITY_DEG, MOTION_ONSET_MARGIN_S, find_standstill
from a2do_slam.types import Calibration, CameraIntrinsics, Frame, ImuSamples, LidarModel, Sequence

CAMERA = CameraIntrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)  # 1 px: 0.19 deg
RATE_HZ = 10


class ImageSequence(Sequence):
    """Frames that hold only an image, at RATE_HZ from stamp 0."""

    def __init__(self, images: list[np.ndarray], imu: ImuSamples | None = None):
        stamps_ns = np.arange(len(images), dtype=np.int64) * (1_000_000_000 // RATE_HZ)
        super().__init__("images", Calibration(camera=CAMERA), stamps_ns, imu)
        self.images = images

    def _load_frame(self, i: int) -> Frame:
        return Frame(i, int(self.stamps_ns[i]), image=self.images[i])


def texture(seed: int = 0) -> np.ndarray:
    """A (240, 320, 3) uint8 scene with corners everywhere: blurred noise."""
    grey = cv2.GaussianBlur(np.random.default_rng(seed).uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 3.0)
    grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def with_sensor_noise(image: np.ndarray, rng, sigma: float = 2.0) -> np.ndarray:
    return np.clip(image + rng.normal(0.0, sigma, image.shape), 0, 255).astype(np.uint8)


def still_then_turning(still_frames: int, shift_px_per_frame: int = 1) -> list[np.ndarray]:
    """The scene held for `still_frames` frames (new sensor noise in each), then panning sideways."""
    rng, scene = np.random.default_rng(1), texture()
    images = [with_sensor_noise(scene, rng) for _ in range(still_frames)]
    images += [with_sensor_noise(np.roll(scene, k * shift_px_per_frame, axis=1), rng) for k in range(1, 6)]
    return images


def test_images_that_do_not_move_are_a_standstill_up_to_half_a_second_before_the_view_turned_a_quarter_degree():
    # Still for frames 0-11; frame 12 is 1 px (0.19 deg) round, frame 13 2 px (0.38 deg).
    search = find_standstill(ImageSequence(still_then_turning(12)), range(17))
    assert np.degrees(1 / CAMERA.fx) < MAX_STILL_DISPARITY_DEG < np.degrees(2 / CAMERA.fx)
    assert search.found and search.found_by == ("camera",)
    assert search.window_s == pytest.approx(1.3 - MOTION_ONSET_MARGIN_S)
    assert search.reason == "the camera's view moved 0.38 deg by frame 13, 1.30 s in; the window ends 0.5 s before the camera saw motion"


def test_a_stillness_shorter_than_half_a_second_is_no_standstill():
    search = find_standstill(ImageSequence(still_then_turning(3, shift_px_per_frame=3)), range(8))
    assert not search.found and search.window_s == 0.0
    assert search.reason == "the camera's view moved 0.57 deg by frame 3, 0.30 s in: less than the 0.5 s a standstill needs before it"


def test_the_search_starts_at_the_runs_first_frame():
    images = still_then_turning(8)
    search = find_standstill(ImageSequence(images[5:] + images[:5]), range(3, 8))  # frames 3-7: panning 1 px a frame
    assert not search.found and "moved 0.38 deg by frame 5, 0.20 s in" in search.reason


def test_a_featureless_view_or_a_missing_camera_says_nothing():
    blank = [np.full((240, 320, 3), 128, np.uint8)] * 8
    search = find_standstill(ImageSequence(blank), range(8))
    assert not search.found and search.reason.startswith("0 corners in the first image, too few to tell motion by")
    no_camera = ImageSequence(still_then_turning(8))
    no_camera.calibration = Calibration()
    search = find_standstill(no_camera, range(13))
    assert not search.found and "no camera intrinsics" in search.reason and "no reference velocity" in search.reason


def test_a_reference_velocity_that_moves_ends_the_standstill_the_camera_sees():
    """A car that creeps off at 0.5 m/s 1.2 s in, too slowly for the camera to see before 1.6 s:
    the window ends half a second before the first of them saw motion."""
    images = still_then_turning(15)
    stamps_ns = np.arange(200, dtype=np.int64) * 10_000_000  # 100 Hz over 2 s
    velocity = np.zeros((200, 3))
    velocity[120:, 0] = 0.5
    imu = ImuSamples(stamps_ns, np.zeros((200, 3)), np.tile([0.0, 0.0, 9.81], (200, 1)), velocity)
    search = find_standstill(ImageSequence(images, imu), range(20))
    assert search.found_by == ("camera", "reference velocity")
    assert search.window_s == pytest.approx(0.7)
    assert "the reference velocity reaches 0.50 m/s 1.20 s in" in search.reason and "the camera's view moved 0.38 deg by frame 16, 1.60 s in" in search.reason
    assert search.reason.endswith("the window ends 0.5 s before the reference velocity saw motion")


def test_the_imus_specific_force_changing_ends_the_standstill_the_camera_sees():
    """The camera sees nothing move for 2 s; the car's acceleration shows in the accelerometer
    from 1.5 s (0.4 m/s^2 forward, under sensor noise), so the window is 1 s."""
    stamps_ns = np.arange(200, dtype=np.int64) * 10_000_000
    accel = np.tile([0.0, 0.0, 9.81], (200, 1)) + np.random.default_rng(2).normal(0.0, 0.1, (200, 3))
    accel[150:, 0] += 0.4
    imu = ImuSamples(stamps_ns, np.zeros((200, 3)), accel)
    search = find_standstill(ImageSequence(still_then_turning(15)[:15] * 2, imu), range(20))
    assert search.found_by == ("camera",)
    assert 0.95 <= search.window_s <= 1.2  # the running mean over 0.25 s crosses 0.25 m/s^2 within it
    assert "the IMU's specific force changes by 0.2" in search.reason and search.reason.endswith("the window ends 0.5 s before the IMU saw motion")


def test_a_start_seen_after_another_sensors_data_ends_still_ends_the_window_half_a_second_before_it():
    """The images run out at 1.5 s, still; the accelerometer steps by 0.4 m/s^2 at 1.6 s, which its
    0.25 s mean shows 0.16 s later: the window ends at 1.26 s, not where the images end."""
    stamps_ns = np.arange(200, dtype=np.int64) * 10_000_000
    accel = np.tile([0.0, 0.0, 9.81], (200, 1))
    accel[160:, 0] += 0.4
    imu = ImuSamples(stamps_ns, np.zeros((200, 3)), accel)
    images = still_then_turning(16)[:16]
    sequence = ImageSequence(images + images[:4], imu)
    sequence.images[16:] = [None] * 4  # frames 16-19 have no image
    search = find_standstill(sequence, range(20))
    assert "frame 16, 1.60 s in, has no image" in search.reason
    assert search.window_s == pytest.approx(1.26, abs=0.02) and search.reason.endswith("before the IMU saw motion")


class ScanSequence(Sequence):
    """Frames that hold only a LiDAR scan, at RATE_HZ from stamp 0."""

    def __init__(self, scans: list[np.ndarray]):
        stamps_ns = np.arange(len(scans), dtype=np.int64) * (1_000_000_000 // RATE_HZ)
        super().__init__("scans", Calibration(lidar=LidarModel()), stamps_ns)
        self.scans = scans

    def _load_frame(self, i: int) -> Frame:
        xyz = self.scans[i]
        return Frame(i, int(self.stamps_ns[i]), points=np.c_[xyz, np.zeros(len(xyz))].astype(np.float32))


def scans_along(scene, poses: list[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> list[np.ndarray]:
    """One scan of `scene` (sampled afresh each time) from each sensor pose (R, t) in the world."""
    from tests.test_point_to_plane import seen_from

    rng = np.random.default_rng(seed)
    return [seen_from(scene(rng), R, t) for R, t in poses]


def test_scans_that_stay_put_are_a_standstill_up_to_half_a_second_before_the_lidar_moved_two_centimetres():
    """Still for frames 0-11, then creeping forward 1.5 cm a frame: 3 cm at frame 13."""
    from tests.test_point_to_plane import street

    poses = [(np.eye(3), np.array([max(0, k - 11) * 0.015, 0.0, 0.0])) for k in range(16)]
    search = find_standstill(ScanSequence(scans_along(street, poses)), range(16))
    assert search.found_by == ("LiDAR",)
    assert search.window_s == pytest.approx(1.3 - MOTION_ONSET_MARGIN_S)
    moved_m, turned_deg = (float(x) for x in re.match(r"the LiDAR moved ([\d.]+) m and ([\d.]+) deg by frame 13, 1.30 s in", search.reason).groups())
    assert moved_m == pytest.approx(0.030, abs=0.002) and turned_deg < 0.02
    assert search.reason.endswith("; the window ends 0.5 s before the LiDAR saw motion")


def test_a_turn_of_a_fifth_of_a_degree_is_motion_to_the_lidar():
    from tests.test_point_to_plane import street

    poses = [(geometry.so3_exp(np.radians([0, 0, 0.2 * max(0, k - 9)])), np.zeros(3)) for k in range(12)]
    search = find_standstill(ScanSequence(scans_along(street, poses)), range(12))
    assert search.window_s == pytest.approx(1.0 - MOTION_ONSET_MARGIN_S)
    moved_m, turned_deg = (float(x) for x in re.match(r"the LiDAR moved ([\d.]+) m and ([\d.]+) deg by frame 10, 1.00 s in", search.reason).groups())
    assert moved_m < 0.002 and turned_deg == pytest.approx(0.2, abs=0.005)


def test_open_ground_tells_the_lidar_nothing_while_the_car_turns_over_it():
    from tests.test_point_to_plane import open_ground

    poses = [(geometry.so3_exp(np.radians([0, 0, 1.0 * k])), np.array([0.3 * k, 0.0, 0.0])) for k in range(8)]
    search = find_standstill(ScanSequence(scans_along(open_ground, poses)), range(8))
    assert not search.found
    assert "the first scan holds its weakest direction by 0.0" in search.reason
    assert "% of its planes (open ground, a tunnel), too little to tell motion by" in search.reason


@pytest.mark.parametrize("step_m", [0.1, 0.5, 2.0])
def test_a_car_driving_off_from_the_first_frame_is_moving_to_the_lidar(step_m):
    """From 0.3 m a frame on, the alignment from where the first scan was no longer follows (it
    stays near there, its pairs on the road and the facades along it); started 0.7 m ahead it
    pairs better, or what it lost, the walls across the road, says the car moved."""
    from tests.test_point_to_plane import street

    poses = [(np.eye(3), np.array([k * step_m, 0.0, 0.0])) for k in range(6)]
    search = find_standstill(ScanSequence(scans_along(street, poses)), range(6))
    assert not search.found
    if step_m < 0.3:
        assert search.reason.startswith(f"the LiDAR moved {step_m:.2f}") and "by frame 1, 0.10 s in" in search.reason
    else:
        assert search.reason.startswith(("the LiDAR's scan pairs better", "the LiDAR's scan no longer lines up with the first"))
        assert search.reason.endswith("by frame 1, 0.10 s in: less than the 0.5 s a standstill needs before it")


@pytest.mark.parametrize("scenario", ["Town05_static_clear_noon", "Town05_dynamic_rainy_night"])
def test_simulated_drives_start_rolling_and_have_no_standstill(scenario, tmp_path):
    from a2do_slam.datasets import open_sequence
    from a2do_slam.simulation.scenarios import SCENARIOS
    from a2do_slam.simulation.writer import simulate

    seq = open_sequence(simulate(SCENARIOS[scenario], 6, 3, tmp_path / "drive", workers=1, camera_scale=0.5))
    search = find_standstill(seq, range(len(seq)))
    assert not search.found and "by frame 1, 0.10 s in" in search.reason


def test_euroc_stands_still_for_the_whole_snippet_as_its_ground_truth_says(euroc_micro):
    from a2do_slam.config import DatasetConfig
    from a2do_slam.datasets import open_sequence

    seq = open_sequence(euroc_micro, DatasetConfig(gt_file=str(euroc_micro / "evo_trajectories" / "V101_gt.txt")))
    search = find_standstill(seq, range(len(seq)))
    assert search.found_by == ("camera",)
    assert search.window_s == pytest.approx(4.7, abs=1e-6)
    gt = seq.ground_truth
    positions_xyz = gt.poses_T_world_body[gt.stamps_ns <= seq.stamps_ns[-1], :3, 3]
    assert len(positions_xyz) == len(seq)
    assert np.linalg.norm(positions_xyz - positions_xyz[0], axis=1).max() < 0.005  # the MAV moves under 5 mm
    from a2do_slam.info import format_summary, summarize_sequence

    summary = summarize_sequence(seq)
    assert summary["standstill"] == {"window_s": search.window_s, "found_by": ["camera"], "reason": search.reason}
    assert "standstill at the start: 4.70 s, by the camera (the camera saw no motion in 4.70 s;" in format_summary(summary)


def test_kitti_07_drives_off_as_its_camera_and_its_oxts_say(kitti07, oxts07):
    from a2do_slam.config import DatasetConfig
    from a2do_slam.datasets import open_sequence

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(oxts07)))
    search = find_standstill(seq, range(len(seq)))
    assert not search.found
    assert "the camera's view moved 0.37 deg by frame 1, 0.10 s in" in search.reason
    assert "the reference velocity reaches 0.85 m/s 0.00 s in" in search.reason


def test_a_default_run_on_euroc_takes_the_gyros_bias_over_the_standstill_its_camera_saw(euroc_micro, tmp_path):
    """With dataset.gyro_bias_at_rest_s auto (the default) the bias comes off without being asked
    for, and with dataset.level_camera_by_gravity auto the camera, 22 degrees from level by the
    standstill's gravity, is levelled: learned and fused APE 0.003 m, from 0.375 and 0.453 m with
    the gyro as recorded and the camera taken as level (0.011 and 0.017 m with the bias removed)."""
    from a2do_slam.config import load_config
    from a2do_slam.pipeline import run

    gt = f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}"
    run(euroc_micro, load_config(None, [gt, "run.record_mcap=false", "run.write_map=false"]), tmp_path / "run")
    at_rest = json.loads((tmp_path / "run" / "timing.json").read_text())["gyro_bias_at_rest"]
    assert at_rest["found_by"] == ["camera"] and at_rest["given_by"] == "the camera"
    assert at_rest["window_s"] == pytest.approx(4.7, abs=1e-6) and at_rest["samples"] == 941
    assert 4.0 < at_rest["bias_deg_s"] < 5.0
    log = (tmp_path / "run" / "run.log").read_text()
    assert "a standstill at the start: the camera saw no motion in 4.70 s; the IMU's specific force stays within 0.25 m/s^2 for 4.70 s" in log
    assert "(941 samples; a standstill by the camera)" in log
    assert "gravity over the standstill's 4.7 s says the camera is tilted 21.9 deg from level: the learned odometry levels it by gravity" in log
    assert json.loads((tmp_path / "run" / "timing.json").read_text())["model"]["camera_levelled_by_gravity"] is True
    apes = {k: m["ape_rmse_m"] for k, m in json.loads((tmp_path / "run" / "metrics.json").read_text())["sources"].items()}
    assert apes["fused"] < 0.01 and apes["learned"] < 0.01


def test_a_standstill_the_imu_disagrees_with_is_warned_of_and_the_gyro_taken_as_recorded(euroc_micro, tmp_path, caplog):
    """The camera sees no motion, but the accelerometer reads 3 m/s^2 more than gravity (a camera
    riding with its scene, say): no bias is taken."""
    import copy
    import logging

    from a2do_slam.config import load_config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.pipeline import run

    config = load_config(None, ["run.record_mcap=false", "run.write_map=false", "dataset.max_frames=12", "run.mode=imu"])
    seq = open_sequence(euroc_micro, config.dataset)
    seq.imu = copy.copy(seq.imu)
    seq.imu.accel_m_s2 = seq.imu.accel_m_s2 * (1.0 + 3.0 / 9.81)
    with caplog.at_level(logging.WARNING):
        run(euroc_micro, config, tmp_path / "run", sequence=seq)
    assert "the camera saw a standstill, but the IMU does not agree, so the gyro is taken as recorded: the mean specific force over the first 0.55 s is 12.7" in caplog.text
    assert "gyro_bias_at_rest" not in json.loads((tmp_path / "run" / "timing.json").read_text())


def test_a_frame_that_cannot_be_read_ends_the_search_there():
    from a2do_slam.errors import DataError

    class Broken(ImageSequence):
        def _load_frame(self, i: int) -> Frame:
            if i == 7:
                raise DataError("images/7.png", "not a PNG", i)
            return super()._load_frame(i)

    search = find_standstill(Broken(still_then_turning(10)), range(15))
    assert search.window_s == pytest.approx(0.6)
    assert search.reason == "frame 7, 0.70 s in, cannot be read (not a PNG)"


def test_a_simulated_car_parked_with_a_biased_gyro_is_found_at_rest_and_its_bias_taken(tmp_path):
    """Town05_parked_clear_noon stands for 2 s (and creeps the first centimetres after), its gyro
    2.29 deg/s off. The default run finds the standstill by the camera and the LiDAR, ends it
    half a second before the LiDAR saw the car 2 cm on (the camera sees the start only at 5.8 s,
    the accelerometer at 3.8 s), and removes the bias: fused APE 0.007 m against 0.271 m with the
    gyro as recorded on 60 frames (0.008 against 0.388 m for the network alone)."""
    from a2do_slam.config import load_config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.pipeline import run
    from a2do_slam.simulation.scenarios import SCENARIOS
    from a2do_slam.simulation.writer import simulate

    scenario = SCENARIOS["Town05_parked_clear_noon"]
    drive = simulate(scenario, 50, 0, tmp_path / "drive", workers=2, camera_scale=0.5)
    seq = open_sequence(drive)
    search = find_standstill(seq, range(len(seq)))
    assert search.found_by == ("camera", "LiDAR") and 2.0 <= search.window_s <= 3.6
    assert search.reason.endswith("the window ends 0.5 s before the LiDAR saw motion")
    positions_xyz = seq.ground_truth.poses_T_world_body[:, :3, 3]
    inside = seq.stamps_ns - seq.stamps_ns[0] <= search.window_s * 1e9
    assert np.linalg.norm(positions_xyz[inside] - positions_xyz[0], axis=1).max() < 0.01  # at rest, or creeping its first millimetres
    apes = {}
    for setting in ("auto", "0"):
        out = tmp_path / setting
        run(drive, load_config(None, ["run.record_mcap=false", "run.write_map=false", f"dataset.gyro_bias_at_rest_s={setting}"]), out)
        apes[setting] = json.loads((out / "metrics.json").read_text())["sources"]["fused"]["ape_rmse_m"]
    at_rest = json.loads((tmp_path / "auto" / "timing.json").read_text())["gyro_bias_at_rest"]
    assert at_rest["found_by"] == ["camera", "LiDAR"]
    assert at_rest["bias_deg_s"] == pytest.approx(np.linalg.norm(scenario.gyro_bias_deg_s), abs=0.05)
    assert apes["auto"] < 0.03 and apes["0"] > 5 * apes["auto"]


def test_a_parked_car_without_a_camera_is_found_at_rest_by_its_lidar(tmp_path):
    """The same parked car with LiDAR and IMU only: the LiDAR's scans alone find the standstill
    (2.8 s; the scans stay within 2.4 mm and 0.006 deg of the first while the car stands) and the
    run takes the gyro's bias over it: fused APE 0.007 m against 0.270 m with the gyro as
    recorded on 60 frames."""
    from a2do_slam.config import load_config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.pipeline import run
    from a2do_slam.simulation.scenarios import SCENARIOS
    from a2do_slam.simulation.writer import simulate

    scenario = SCENARIOS["Town05_parked_clear_noon"]
    drive = simulate(scenario, 40, 0, tmp_path / "drive", workers=2, camera=False)
    seq = open_sequence(drive)
    search = find_standstill(seq, range(40))
    assert search.found_by == ("LiDAR",) and 2.5 <= search.window_s <= 3.0  # 2.8 s here: 2.2 cm on at frame 33
    assert search.reason.startswith("the LiDAR moved 0.02") and search.reason.endswith("the window ends 0.5 s before the LiDAR saw motion")
    positions_xyz = seq.ground_truth.poses_T_world_body[:, :3, 3]
    inside = seq.stamps_ns - seq.stamps_ns[0] <= search.window_s * 1e9
    assert np.linalg.norm(positions_xyz[inside] - positions_xyz[0], axis=1).max() < 0.01
    run(drive, load_config(None, ["run.record_mcap=false", "run.write_map=false"]), tmp_path / "run")
    at_rest = json.loads((tmp_path / "run" / "timing.json").read_text())["gyro_bias_at_rest"]
    assert at_rest["found_by"] == ["LiDAR"] and at_rest["given_by"] == "the LiDAR"
    assert at_rest["bias_deg_s"] == pytest.approx(np.linalg.norm(scenario.gyro_bias_deg_s), abs=0.05)
    assert "samples; a standstill by the LiDAR)" in (tmp_path / "run" / "run.log").read_text()
    apes = {k: m["ape_rmse_m"] for k, m in json.loads((tmp_path / "run" / "metrics.json").read_text())["sources"].items()}
    assert apes["fused"] < 0.03


def test_traffic_passing_a_parked_car_does_not_move_it_to_the_lidar(tmp_path):
    """The parked car in the held-out town's traffic (its dynamic style; LiDAR and IMU): the
    LiDAR still finds the standstill and ends it before the car is 1 cm on (seeds 0-2: 2.8, 3.0
    and 2.22 s, 3.5, 5.5 and 0.1 mm)."""
    import dataclasses

    from a2do_slam.datasets import open_sequence
    from a2do_slam.simulation.scenarios import SCENARIOS
    from a2do_slam.simulation.writer import simulate

    parked = SCENARIOS["Town05_parked_clear_noon"]
    in_traffic = dataclasses.replace(parked, name="Town05_parked_dynamic_clear_noon", dynamic=True, town_seed=parked.town_seed + 1)
    seq = open_sequence(simulate(in_traffic, 40, 1, tmp_path / "drive", workers=2, camera=False))
    search = find_standstill(seq, range(40))
    assert search.found_by == ("LiDAR",) and search.window_s > 2.0
    positions_xyz = seq.ground_truth.poses_T_world_body[:, :3, 3]
    inside = seq.stamps_ns - seq.stamps_ns[0] <= search.window_s * 1e9
    assert np.linalg.norm(positions_xyz[inside] - positions_xyz[0], axis=1).max() < 0.01
