"""`simulate`: render a scenario into the KITTI odometry layout plus an IMU file.

Writes velodyne/NNNNNN.bin, image_2/NNNNNN.png, calib.txt (P0..P3, Tr, T_velo_imu), times.txt,
poses.txt (ground truth in cam0, KITTI convention), imu.csv and scenario.json. The same scenario,
frame count and seed give the same bytes from the same simulator (scenario.json names it:
simulation.provenance).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from a2do_slam import __version__, geometry
from a2do_slam.datasets.imu_csv import write_imu_csv
from a2do_slam.simulation.camera_sim import CameraSimulator
from a2do_slam.simulation.drive import Drive, SpeedProfile, default_T_body_imu
from a2do_slam.simulation.lidar_sim import LidarSimulator, make_cast
from a2do_slam.simulation.provenance import simulator_digest
from a2do_slam.simulation.raycast import Scene
from a2do_slam.simulation.scenarios import MAX_SPEED_M_S, Scenario
from a2do_slam.simulation.town import MATERIAL_IDS, Town, generate_town, route_waypoints
from a2do_slam.simulation.traffic import Traffic
from a2do_slam.types import LIDAR_SENSORS, CameraIntrinsics, ImuNoise, LidarModel

log = logging.getLogger(__name__)

FRAME_RATE_HZ = 10.0
IMU_RATE_HZ = 100.0
LIDAR_HEIGHT_M = 1.73
# KITTI-like rectified camera: cam0 looks forward from just behind and below the LiDAR.
KITTI_LIKE_CAMERA = CameraIntrinsics(fx=718.856, fy=718.856, cx=607.1928, cy=185.2157, width=1241, height=376)
T_CAM0_VELO = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])
STEREO_BASELINE_M = 0.54


@dataclass
class World:
    """Everything needed to render a frame of a scenario."""

    scenario: Scenario
    town: Town
    scene: Scene
    drive: Drive
    traffic: Traffic | None
    lidar: LidarSimulator
    camera: CameraSimulator
    duration_s: float
    stamps_ns: np.ndarray
    street_lights: np.ndarray

    def T_world_lidar(self, stamps_ns: np.ndarray) -> np.ndarray:
        poses = self.drive.poses(stamps_ns).poses_T_world_body.copy()
        poses[:, 2, 3] += LIDAR_HEIGHT_M
        return poses

    def cast_at(self, stamp_ns: int):
        dynamic = self.traffic.scene_at(stamp_ns) if self.traffic is not None else None
        return make_cast(self.scene, dynamic)

    def render_frame(self, i: int, rng: np.random.Generator, camera: bool = True) -> dict:
        stamp = int(self.stamps_ns[i])
        conditions = self.scenario.timeline(self.duration_s).at(stamp * 1e-9)
        cast = self.cast_at(stamp)
        column_poses = self.T_world_lidar(stamp + self.lidar.column_offsets_ns())
        points, times = self.lidar.scan(cast, column_poses, conditions, rng)
        T_world_lidar = self.T_world_lidar(np.array([stamp]))[0]
        T_world_cam = T_world_lidar @ geometry.inverse(T_CAM0_VELO)
        image, depth = self.camera.render(cast, T_world_cam, conditions, rng, self.street_lights) if camera else (None, None)
        return {"stamp_ns": stamp, "points": points, "point_times_s": times, "image": image, "depth": depth, "conditions": conditions, "T_world_lidar": T_world_lidar, "T_world_cam": T_world_cam}


def scaled_camera(scale: float) -> CameraIntrinsics:
    """The KITTI-like camera with its image size and focal lengths scaled (same field of view)."""
    if not 0.05 <= scale <= 1.0:
        raise ValueError(f"camera scale must be in [0.05, 1], got {scale}")
    c = KITTI_LIKE_CAMERA
    if scale == 1.0:
        return c
    w, h = int(round(c.width * scale)), int(round(c.height * scale))
    sx, sy = w / c.width, h / c.height
    return CameraIntrinsics(fx=c.fx * sx, fy=c.fy * sy, cx=c.cx * sx, cy=c.cy * sy, width=w, height=h)


def build_world(scenario: Scenario, frames: int, seed: int, lidar_columns: int = 1024, camera_scale: float = 1.0, lidar: LidarModel | None = None) -> World:
    rng = np.random.default_rng(seed)
    town = generate_town(scenario.style, scenario.town_seed)
    duration_s = (frames - 1) / FRAME_RATE_HZ
    max_speed = MAX_SPEED_M_S[scenario.style]
    # Drives start rolling (30-60 % of the town's top speed), as most recorded sequences do, or parked.
    v0_m_s = float(rng.uniform(0.3, 0.6)) * max_speed
    if scenario.parked_s > 0:
        speed = SpeedProfile.random(max(duration_s, 1.0), rng, max_speed_m_s=max_speed, first_change_s=scenario.parked_s)
    else:
        speed = SpeedProfile.random(max(duration_s, 1.0), rng, max_speed_m_s=max_speed, v0_m_s=v0_m_s)
    needed_m = float(speed.evaluate(np.array([max(duration_s, 1.0)]))[0][0])
    route_m = scenario.route_length_m or needed_m * 1.3 + 3 * town.style.block_m
    drive = Drive(route_waypoints(town, rng, max(route_m, needed_m * 1.3 + 3 * town.style.block_m)), speed, max(duration_s, 1.0))
    stamps_ns = np.round(np.arange(frames) * 1e9 / FRAME_RATE_HZ).astype(np.int64)
    traffic = Traffic(town, np.random.default_rng(seed + 1), count=14) if scenario.dynamic else None
    street_lights = street_light_positions(town)
    return World(
        scenario, town, Scene(town.triangles, town.face_material, town.face_object), drive, traffic,
        LidarSimulator(lidar or LidarModel(), lidar_columns, seed=seed), CameraSimulator(scaled_camera(camera_scale), seed=seed),
        duration_s, stamps_ns, street_lights,
    )


def street_light_positions(town: Town) -> np.ndarray:
    """One lamp at the top of every other pole, (L, 3)."""
    faces = np.nonzero(town.face_material == MATERIAL_IDS["pole"])[0]
    if len(faces) == 0:
        return np.zeros((0, 3))
    objects = town.face_object[faces]
    lamps = []
    for obj in np.unique(objects)[::2]:
        v = town.vertices[town.faces[faces[objects == obj]]].reshape(-1, 3)
        lamps.append([v[:, 0].mean(), v[:, 1].mean(), v[:, 2].max()])
    return np.array(lamps)


def _calib_text(camera: CameraIntrinsics) -> str:
    K = camera.K
    lines = []
    for name, baseline in (("P0", 0.0), ("P1", -STEREO_BASELINE_M), ("P2", 0.0), ("P3", -STEREO_BASELINE_M)):
        P = np.hstack([K, K @ np.array([[baseline], [0.0], [0.0]])])
        lines.append(f"{name}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)))
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in T_CAM0_VELO[:3].reshape(-1)))
    lines.append("T_velo_imu: " + " ".join(f"{v:.12e}" for v in default_T_body_imu()[:3].reshape(-1)))
    return "\n".join(lines) + "\n"


_WORLD: World | None = None  # the world a forked worker renders from


def frame_rng(seed: int, i: int) -> np.random.Generator:
    """Each frame's own random stream: the bytes do not depend on the order frames render in."""
    return np.random.default_rng([seed, 2, i])


def _render_and_encode(args: tuple[int, int, bool]) -> tuple[int, bytes, bytes | None, np.ndarray, dict]:
    i, seed, camera = args
    frame = _WORLD.render_frame(i, frame_rng(seed, i), camera)
    png = None
    if camera:
        ok, encoded = cv2.imencode(".png", cv2.cvtColor(frame["image"], cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError(f"PNG encoding failed for frame {i}")
        png = encoded.tobytes()
    return i, frame["points"].astype("<f4").tobytes(), png, frame["T_world_lidar"], frame["conditions"].as_dict()


def _rendered_frames(world: World, frames: int, seed: int, workers: int, camera: bool):
    """Frames in order, rendered by `workers` forked processes (or in this one)."""
    global _WORLD
    _WORLD = world
    jobs = [(i, seed, camera) for i in range(frames)]
    if workers <= 1:
        yield from map(_render_and_encode, jobs)
        return
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(workers) as pool:
        yield from pool.imap(_render_and_encode, jobs, chunksize=1)


def simulate(
    scenario: Scenario, frames: int, seed: int, out_dir: Path, progress: Callable[[int], None] | None = None,
    lidar_columns: int = 1024, workers: int = 2, camera: bool = True, camera_scale: float = 1.0, lidar_sensor: str = "hdl64e",
) -> Path:
    """Render `frames` frames of `scenario` into out_dir (replaced if it exists); without
    `camera` the drive has no image_2/ (a LiDAR + IMU dataset); `camera_scale` < 1 renders a
    smaller image with the same field of view (the calibration says so); `lidar_sensor` names the
    LiDAR (types.LIDAR_SENSORS; scenario.json gives another than the HDL-64E to the reader)."""
    if lidar_sensor not in LIDAR_SENSORS:
        raise ValueError(f"unknown LiDAR sensor '{lidar_sensor}'; known: {', '.join(LIDAR_SENSORS)}")
    if frames < 2:
        raise ValueError("a drive needs at least 2 frames")
    out_dir = Path(out_dir)
    tmp = out_dir.with_name(out_dir.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "velodyne").mkdir(parents=True)
    if camera:
        (tmp / "image_2").mkdir()
    world = build_world(scenario, frames, seed, lidar_columns, camera_scale, LIDAR_SENSORS[lidar_sensor])
    T_cam0_velo = T_CAM0_VELO
    poses_lines = []
    timeline = []
    for i, points_bytes, png_bytes, T_world_lidar, conditions in _rendered_frames(world, frames, seed, workers, camera):
        (tmp / "velodyne" / f"{i:06d}.bin").write_bytes(points_bytes)
        if png_bytes is not None:
            (tmp / "image_2" / f"{i:06d}.png").write_bytes(png_bytes)
        # KITTI ground truth: T_w_cam0 with the world at cam0 of frame 0.
        if i == 0:
            T_w0_world = T_cam0_velo @ geometry.inverse(T_world_lidar)
        T_w_cam0 = T_w0_world @ T_world_lidar @ geometry.inverse(T_cam0_velo)
        poses_lines.append(" ".join(f"{v:.12e}" for v in T_w_cam0[:3].reshape(-1)))
        timeline.append(conditions)
        if progress is not None:
            progress(1)
    (tmp / "times.txt").write_text("".join(f"{s / 1e9:.6f}\n" for s in world.stamps_ns))
    (tmp / "poses.txt").write_text("\n".join(poses_lines) + "\n")
    (tmp / "calib.txt").write_text(_calib_text(world.camera.intrinsics))
    # The IMU, in the same clock: from 0.1 s before the first frame is not needed; frame 0 = t 0.
    gyro_bias = np.radians(scenario.gyro_bias_deg_s) if any(scenario.gyro_bias_deg_s) else None
    imu, bias_gyro, bias_accel = world.drive.imu(IMU_RATE_HZ, default_T_body_imu(), ImuNoise(), np.random.default_rng(seed + 3), initial_bias_gyro_rad_s=gyro_bias)
    write_imu_csv(tmp / "imu.csv", imu)
    description = {
        "scenario": scenario.name,
        "town": scenario.town,
        "style": scenario.style,
        "dynamic": scenario.dynamic,
        "weather": scenario.weather,
        **({"parked_s": scenario.parked_s, "gyro_bias_deg_s": list(scenario.gyro_bias_deg_s)} if scenario.parked_s or any(scenario.gyro_bias_deg_s) else {}),
        "seed": seed,
        "frames": frames,
        "frame_rate_hz": FRAME_RATE_HZ,
        "imu_rate_hz": IMU_RATE_HZ,
        "lidar_columns": lidar_columns,
        "camera_size": [world.camera.intrinsics.width, world.camera.intrinsics.height] if camera else None,
        "camera_scale": camera_scale,
        "path_length_m": world.drive.poses(world.stamps_ns).path_length_m,
        "timeline": world.scenario.timeline(world.duration_s).as_dict(),
        "conditions_per_frame": timeline,
        "version": __version__,
        "simulator_digest": simulator_digest(),
    }
    if lidar_sensor != "hdl64e":  # (a default render's description as it always was)
        description.update(lidar_sensor=lidar_sensor, lidar=dataclasses.asdict(LIDAR_SENSORS[lidar_sensor]))
    (tmp / "scenario.json").write_text(json.dumps(description, indent=1, sort_keys=True) + "\n")
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    return out_dir
