"""EuRoC MAV (ASL layout): mav0/cam0 images, mav0/imu0 at 200 Hz, ground truth.

There is no LiDAR, so the body frame is cam0. EuRoC's own "body" is the IMU: cam0's T_BS in
sensor.yaml is T_imu_cam, hence T_body_imu = inv(T_BS). Ground truth (T_world_imu) comes from
`state_groundtruth_estimate0/data.csv` or a given TUM / EuRoC csv file, and is converted to
T_world_body = T_world_imu T_imu_cam. Images are greyscale; frames carry them as 3-channel RGB.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import yaml

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets.imu_csv import read_imu_csv
from a2do_slam.datasets.imu_noise import KALIBR_NOISE_KEYS
from a2do_slam.datasets.registry import register_reader
from a2do_slam.errors import DataError
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_trajectory
from a2do_slam.types import CameraIntrinsics, Calibration, Frame, ImuNoise, Sequence

log = logging.getLogger(__name__)


def read_sensor_yaml(path: Path) -> dict:
    """An ASL sensor.yaml (its '%YAML:1.0' directive line is not standard YAML)."""
    if not path.is_file():
        raise DataError(path, "sensor description not found")
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("%YAML"))
    try:
        return yaml.safe_load(text) or {}
    except yaml.YAMLError:
        raise DataError(path, "not valid YAML") from None


def _T_BS(path: Path, sensor: dict) -> np.ndarray:
    try:
        return np.array(sensor["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
    except (KeyError, ValueError):
        raise DataError(path, "no 4x4 'T_BS' extrinsic") from None


def read_euroc_groundtruth_csv(path: Path) -> Trajectory:
    """EuRoC state_groundtruth_estimate0/data.csv: stamp_ns, p xyz, q wxyz, v, biases."""
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split(",")
        if len(parts) < 8:
            raise DataError(path, f"line {line_no}: {len(parts)} columns, expected at least 8")
        rows.append((int(parts[0]), [float(p) for p in parts[1:8]]))
    stamps_ns = np.array([r[0] for r in rows], dtype=np.int64)
    data = np.array([r[1] for r in rows])
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, 3] = data[:, 0:3]
    poses[:, :3, :3] = geometry.quat_wxyz_to_rotation(data[:, 3:7])
    return Trajectory(poses, stamps_ns, None)


class EurocSequence(Sequence):
    def __init__(self, path: Path, config: DatasetConfig):
        mav0 = path if path.name == "mav0" else path / "mav0"
        if not mav0.is_dir():
            raise DataError(path, "no mav0/ folder (expected the EuRoC ASL layout)")
        self.mav0 = mav0
        cam_dir = mav0 / "cam0"
        index_file = cam_dir / "data.csv"
        if not index_file.is_file():
            raise DataError(index_file, "missing: the camera index of the EuRoC layout")
        stamps, names = [], []
        for line_no, line in enumerate(index_file.read_text().splitlines(), start=1):
            if not line.strip() or line.startswith("#"):
                continue
            parts = [p.strip() for p in line.split(",")]
            if len(parts) != 2 or not parts[0].isdigit():
                raise DataError(index_file, f"line {line_no}: expected 'stamp_ns,filename'")
            stamps.append(int(parts[0]))
            names.append(parts[1])
        stamps, names = stamps[: config.frames_to_open], names[: config.frames_to_open]
        if not stamps:
            raise DataError(index_file, "no images listed")
        stamps_ns = np.array(stamps, dtype=np.int64)
        if np.any(np.diff(stamps_ns) <= 0):
            raise DataError(index_file, "image stamps must increase")
        self.image_files = [cam_dir / "data" / n for n in names]
        missing = [f for f in self.image_files if not f.is_file()]
        if missing:
            raise DataError(missing[0], f"image listed in {index_file.name} not found ({len(missing)} missing)")

        cam_yaml_path = cam_dir / "sensor.yaml"
        cam_yaml = read_sensor_yaml(cam_yaml_path)
        T_imu_cam = _T_BS(cam_yaml_path, cam_yaml)
        fu, fv, cu, cv = cam_yaml["intrinsics"]
        width, height = cam_yaml["resolution"]
        imu_dir = mav0 / "imu0"
        imu = read_imu_csv(imu_dir / "data.csv")
        imu_noise = ImuNoise()
        if (imu_dir / "sensor.yaml").is_file():
            imu_yaml = read_sensor_yaml(imu_dir / "sensor.yaml")
            T_imu_imu = _T_BS(imu_dir / "sensor.yaml", imu_yaml)
            T_imu_cam = geometry.inverse(T_imu_imu) @ T_imu_cam
            imu_noise = ImuNoise(**{field: float(imu_yaml[name]) for name, field in KALIBR_NOISE_KEYS.items() if name in imu_yaml})
        if cam_yaml.get("distortion_coefficients"):
            log.info("%s: images are distorted (%s); frames carry them as recorded", cam_yaml_path, cam_yaml.get("distortion_model"))
        calibration = Calibration(
            T_body_imu=geometry.inverse(T_imu_cam),
            T_body_cam=np.eye(4),
            camera=CameraIntrinsics(float(fu), float(fv), float(cu), float(cv), int(width), int(height)),
            lidar=None,
            imu_noise=imu_noise,
        )
        ground_truth = self._read_ground_truth(mav0, config, T_imu_cam)
        super().__init__(mav0.parent.name, calibration, stamps_ns, imu, ground_truth)

    @staticmethod
    def _read_ground_truth(mav0: Path, config: DatasetConfig, T_imu_cam: np.ndarray) -> Trajectory | None:
        if config.gt_file is not None:
            gt_file = Path(config.gt_file)
            if gt_file.suffix == ".csv":
                traj_imu = read_euroc_groundtruth_csv(gt_file)
            else:
                traj_imu = read_trajectory(gt_file, fmt="tum")
        else:
            gt_file = mav0 / "state_groundtruth_estimate0" / "data.csv"
            if not gt_file.is_file():
                return None
            traj_imu = read_euroc_groundtruth_csv(gt_file)
        poses = traj_imu.poses_T_world_body @ T_imu_cam[None]
        return Trajectory(poses, traj_imu.stamps_ns, None)

    def _load_frame(self, i: int) -> Frame:
        path = self.image_files[i]
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise DataError(path, "cannot decode image", i)
        return Frame(index=i, stamp_ns=int(self.stamps_ns[i]), image=cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB))


def _looks_like_euroc(path: Path) -> bool:
    return path.is_dir() and (path.name == "mav0" or (path / "mav0").is_dir())


@register_reader("euroc", _looks_like_euroc, "EuRoC MAV folder with mav0/")
def open_euroc(path: Path, config: DatasetConfig, progress=None) -> Sequence:
    return EurocSequence(path, config)  # (opens quickly: no progress to tell)
