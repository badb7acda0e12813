"""KITTI odometry layout: velodyne/*.bin, image_2/*.png, calib.txt, times.txt, ground truth.

The body frame is the Velodyne. KITTI ground truth is T_w_cam0 (cam0 of frame 0 as world); it is
converted to T_world_body = inv(Tr) T_w_cam0 Tr, whose world is the LiDAR frame at frame 0.
The same layout is written by the simulator, which adds `imu.csv` and a `T_velo_imu` calib line.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import oxts
from a2do_slam.datasets.imu_csv import read_imu_csv
from a2do_slam.datasets.registry import register_reader
from a2do_slam.errors import DataError
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_kitti_times, read_trajectory
from a2do_slam.types import CameraIntrinsics, Calibration, Frame, ImuSamples, LidarModel, Sequence


def point_times_from_azimuth(points: np.ndarray, sweep_s: float) -> np.ndarray:
    """Per-point time (s, relative to the frame stamp) of a clockwise sweep centred on the stamp
    that starts and ends behind the sensor, recovered from each point's azimuth."""
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    return ((np.pi - azimuth) / (2 * np.pi) - 0.5) * sweep_s

log = logging.getLogger(__name__)

POINT_BYTES = 16  # x, y, z, intensity as float32


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """'KEY: numbers' lines of a KITTI calib file."""
    if not path.is_file():
        raise DataError(path, "calibration file not found")
    entries = {}
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        key, sep, rest = line.partition(":")
        if not sep:
            continue
        try:
            entries[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            raise DataError(path, f"line {line_no}: '{key.strip()}' is not a list of numbers") from None
    return entries


def _pose_3x4(path: Path, entries: dict[str, np.ndarray], key: str) -> np.ndarray:
    values = entries[key]
    if values.size != 12:
        raise DataError(path, f"'{key}' has {values.size} numbers, expected 12")
    T = np.eye(4)
    T[:3, :4] = values.reshape(3, 4)
    return T


def read_velodyne_bin(path: Path, frame: int) -> tuple[np.ndarray, int]:
    """(N, 4) float32 points with non-finite rows dropped, and how many were dropped."""
    size = path.stat().st_size
    if size % POINT_BYTES:
        raise DataError(path, f"size {size} bytes is not a multiple of {POINT_BYTES} (x, y, z, intensity float32)", frame)
    points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    finite = np.all(np.isfinite(points), axis=1)
    dropped = int((~finite).sum())
    if dropped:
        log.warning("%s (frame %d): dropped %d points with NaN/Inf of %d", path, frame, dropped, len(points))
        points = points[finite]
    return points, dropped


def read_image_rgb(path: Path, frame: int) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(path, "cannot decode image", frame)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class KittiSequence(Sequence):
    def __init__(self, root: Path, config: DatasetConfig):
        root = Path(root)
        if not root.is_dir():
            raise DataError(root, "not a directory (expected a KITTI odometry sequence folder)")
        self.root = root
        self.velodyne_files = self._frame_files(root / "velodyne", ".bin")
        self.image_files = self._frame_files(root / "image_2", ".png")
        if not self.velodyne_files and not self.image_files:
            raise DataError(root, "no velodyne/*.bin and no image_2/*.png")
        frame_ids = sorted(set(self.velodyne_files) | set(self.image_files))
        frame_ids = frame_ids[: config.frames_to_open]
        self.frame_ids = np.array(frame_ids, dtype=np.int64)
        # A frame that lacks one sensor's file runs without that sensor (as one it dropped): said once.
        for folder, files in (("velodyne", self.velodyne_files), ("image_2", self.image_files)):
            missing = [i for i in frame_ids if i not in files]
            if files and missing:
                log.warning(
                    "%s: %s/ lacks %d of the %d frames (the first: %06d); they run without that sensor",
                    root, folder, len(missing), len(frame_ids), missing[0],
                )
        # Cheap checks first, so a broken file stops the run before any work is done.
        for i in frame_ids:
            if i in self.velodyne_files and self.velodyne_files[i].stat().st_size % POINT_BYTES:
                read_velodyne_bin(self.velodyne_files[i], i)
        times_file = root / "times.txt"
        if not times_file.is_file():
            raise DataError(times_file, "missing: a KITTI sequence needs times.txt with one time per frame")
        all_stamps_ns = read_kitti_times(times_file)
        if all_stamps_ns.shape[0] <= int(self.frame_ids.max()):
            raise DataError(times_file, f"{all_stamps_ns.shape[0]} times for frames up to {int(self.frame_ids.max())}")
        if np.any(np.diff(all_stamps_ns) <= 0):
            bad = int(np.argmax(np.diff(all_stamps_ns) <= 0)) + 1
            raise DataError(times_file, f"line {bad + 1}: times must increase")
        from a2do_slam.simulation.provenance import read_description

        description = read_description(root)  # a simulated drive's scenario.json, else None
        calibration, T_cam0_velo = self._read_calibration(root, config, description)
        ground_truth = self._read_ground_truth(root, config, all_stamps_ns, T_cam0_velo)
        imu = self._read_imu(root, config, all_stamps_ns)
        if imu is not None and calibration.T_body_imu is None:
            raise DataError(root, "an IMU stream is present but no IMU extrinsic is known")
        self.provenance = _render_provenance(root, description)
        self.point_times = config.point_times
        if self.point_times == "auto":
            self.point_times = "azimuth" if self.provenance is not None else "none"
        super().__init__(root.name, calibration, all_stamps_ns[self.frame_ids], imu, ground_truth)

    @staticmethod
    def _frame_files(folder: Path, suffix: str) -> dict[int, Path]:
        if not folder.is_dir():
            return {}
        files = {}
        for f in folder.iterdir():
            if f.suffix == suffix and f.stem.isdigit():
                files[int(f.stem)] = f
        return files

    def _read_calibration(self, root: Path, config: DatasetConfig, description: dict | None) -> tuple[Calibration, np.ndarray | None]:
        explicit = config.calib_file is not None
        calib_file = Path(config.calib_file) if explicit else root / "calib.txt"
        entries = read_kitti_calib(calib_file)
        T_cam0_velo = None
        for key in ("Tr", "Tr_velo_to_cam"):
            if key in entries:
                T_cam0_velo = _pose_3x4(calib_file, entries, key)
                break
        if T_cam0_velo is None and self.velodyne_files:
            hint = "" if explicit else " (give a calibration file that has it, e.g. --calib calib_with_Tr.txt)"
            raise DataError(calib_file, f"no 'Tr' line (Velodyne to cam0 extrinsic){hint}")
        camera = None
        T_body_cam = None
        if self.image_files:
            if "P2" not in entries:
                raise DataError(calib_file, "no 'P2' line (projection of the left colour camera)")
            P2 = entries["P2"].reshape(3, 4)
            first_image = read_image_rgb(self.image_files[min(self.image_files)], min(self.image_files))
            height, width = first_image.shape[:2]
            camera = CameraIntrinsics(float(P2[0, 0]), float(P2[1, 1]), float(P2[0, 2]), float(P2[1, 2]), int(width), int(height))
            # P2 = K [I | t]: rectified cam2 is cam0 shifted by t = K^-1 P2[:, 3].
            T_cam2_cam0 = geometry.make_pose(np.eye(3), np.linalg.solve(P2[:, :3], P2[:, 3]))
            T_cam0_body = T_cam0_velo if T_cam0_velo is not None else np.eye(4)
            T_body_cam = geometry.inverse(T_cam2_cam0 @ T_cam0_body)
        T_body_imu = None
        if "T_velo_imu" in entries:
            T_body_imu = _pose_3x4(calib_file, entries, "T_velo_imu")
        elif config.oxts_dir is not None:
            T_body_imu = oxts.oxts_T_velo_imu(Path(config.oxts_dir))
        if T_body_imu is not None and T_cam0_velo is None:
            # The IMU's extrinsic is to the Velodyne; without Tr the body is cam0, unrelated to it.
            raise DataError(calib_file, "no 'Tr' line: the IMU's extrinsic is to the Velodyne, and without Tr the body (cam0) cannot be placed against it")
        lidar = _simulated_lidar(root, description) if self.velodyne_files else None
        return Calibration(T_body_imu=T_body_imu, T_body_cam=T_body_cam, camera=camera, lidar=lidar), T_cam0_velo

    def _read_ground_truth(
        self, root: Path, config: DatasetConfig, all_stamps_ns: np.ndarray, T_cam0_velo: np.ndarray | None
    ) -> Trajectory | None:
        if config.gt_file is not None:
            gt_file = Path(config.gt_file)
        else:
            candidates = [root.parent.parent / "poses" / f"{root.name}.txt", root / "poses.txt"]
            gt_file = next((c for c in candidates if c.is_file()), None)
            if gt_file is None:
                return None
        traj = read_trajectory(gt_file, fmt="kitti")
        if len(traj) <= int(self.frame_ids.max()):
            raise DataError(gt_file, f"{len(traj)} poses for frames up to {int(self.frame_ids.max())}: fewer poses than frames")
        n = min(len(traj), len(all_stamps_ns))
        poses_T_cam0w_cam0 = traj.poses_T_world_body[:n]
        if T_cam0_velo is not None:
            # World = LiDAR at frame 0: T_world_body = inv(Tr) T_w_cam0 Tr.
            poses = geometry.inverse(T_cam0_velo)[None] @ poses_T_cam0w_cam0 @ T_cam0_velo[None]
        else:
            poses = poses_T_cam0w_cam0
        self.gt_file = gt_file
        return Trajectory(poses, all_stamps_ns[:n], np.arange(n))

    def _read_imu(self, root: Path, config: DatasetConfig, all_stamps_ns: np.ndarray) -> ImuSamples | None:
        if config.oxts_dir is not None:
            imu, records, faulty = oxts.read_oxts(Path(config.oxts_dir))
            return oxts.attach_oxts_clock(imu, records, all_stamps_ns, faulty=faulty)
        if (root / "imu.csv").is_file():
            return read_imu_csv(root / "imu.csv")
        return None

    def _load_frame(self, i: int) -> Frame:
        frame_id = int(self.frame_ids[i])
        frame = Frame(index=frame_id, stamp_ns=int(self.stamps_ns[i]))
        if frame_id in self.velodyne_files:
            frame.points, frame.dropped_points = read_velodyne_bin(self.velodyne_files[frame_id], frame_id)
            if self.point_times == "azimuth":
                frame.point_times_s = point_times_from_azimuth(frame.points, 1.0 / self.calibration.lidar.scan_rate_hz).astype(np.float32)
        if frame_id in self.image_files:
            try:
                frame.image = read_image_rgb(self.image_files[frame_id], frame_id)
            except DataError as err:
                if frame.points is None:
                    raise  # nothing of the frame is left to run
                log.warning("%s; the frame runs without the camera", err)
        return frame


def _looks_like_kitti(path: Path) -> bool:
    return path.is_dir() and ((path / "velodyne").is_dir() or (path / "image_2").is_dir())


@register_reader("kitti", _looks_like_kitti, "KITTI odometry folder with velodyne/ or image_2/")
def open_kitti(path: Path, config: DatasetConfig, progress=None) -> Sequence:
    return KittiSequence(path, config)  # (opens quickly: no progress to tell)


def _simulated_lidar(root: Path, description: dict | None) -> LidarModel:
    """The LiDAR a simulated drive's scenario.json names, else KITTI's HDL-64E."""
    described = (description or {}).get("lidar")
    if described is None:
        return LidarModel()
    try:
        return LidarModel(**described)
    except TypeError:
        raise DataError(root / "scenario.json", f"'lidar' is no LiDAR model: {described}") from None


def _render_provenance(root: Path, description: dict | None) -> dict | None:
    """A simulated drive's scenario, seed and render (None for recorded data), with a warning when
    another simulator than this one rendered it."""
    from a2do_slam.simulation.provenance import description_mismatch

    if description is None:
        return None
    reason = description_mismatch(description)
    if reason is not None:
        log.warning("%s: %s; figures from it may differ from a fresh render's (`a2do-slam simulate` renders it again)", root, reason)
    keys = ("scenario", "seed", "frames", "camera_scale", "simulator_digest")
    return {**{k: description.get(k) for k in keys}, "current_simulator": reason is None}
