"""Simulator speed: frames per second for the LiDAR alone and for LiDAR + camera + IMU at the
default resolution (64 x 1024 LiDAR, 1241 x 376 camera), on a dynamic scene. Prints JSON.

    .venv/bin/python -m bench.simulator_speed [--frames 30] [--writer-frames 120]

In one process: the LiDAR alone, then LiDAR + camera + IMU. Then `simulate` writing a drive with
2 worker processes (the 2 cores), with and without the camera: the wall time including the
world's build (a few seconds), and the steady rate once frames flow.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from a2do_slam.simulation.conditions import CLEAR_NOON
from a2do_slam.simulation.drive import default_T_body_imu
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import IMU_RATE_HZ, build_world
from a2do_slam.types import ImuNoise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--scenario", default="Town05_dynamic_clear_noon")
    parser.add_argument("--writer-frames", type=int, default=120, help="frames `simulate` writes, per run")
    args = parser.parse_args()
    t0 = time.perf_counter()
    world = build_world(SCENARIOS[args.scenario], args.frames, seed=0)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for i in range(args.frames):
        stamp = int(world.stamps_ns[i])
        world.lidar.scan(world.cast_at(stamp), world.T_world_lidar(stamp + world.lidar.column_offsets_ns()), CLEAR_NOON, rng)
    lidar_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(args.frames):
        world.render_frame(i, rng)
    world.drive.imu(IMU_RATE_HZ, default_T_body_imu(), ImuNoise(), rng)
    full_s = time.perf_counter() - t0
    # The whole writer (render, encode, write) with frames rendered by 2 processes: wall time
    # including the world's build, and the steady rate from the first frame written to the last.
    import tempfile
    from pathlib import Path

    from a2do_slam.simulation.writer import simulate

    def timed_simulate(out_dir: Path, camera: bool) -> tuple[float, float]:
        stamps = []
        t0 = time.perf_counter()
        simulate(SCENARIOS[args.scenario], args.writer_frames, 0, out_dir, progress=lambda n: stamps.append(time.perf_counter()), workers=2, camera=camera)
        return args.writer_frames / (time.perf_counter() - t0), (len(stamps) - 1) / (stamps[-1] - stamps[0])

    with tempfile.TemporaryDirectory() as tmp:
        writer_fps, writer_steady_fps = timed_simulate(Path(tmp) / "drive", True)
        writer_lidar_fps, writer_lidar_steady_fps = timed_simulate(Path(tmp) / "lidar_only", False)
    print(json.dumps({
        "bench": "simulator_speed",
        "scenario": args.scenario,
        "frames": args.frames,
        "lidar_columns": world.lidar.columns,
        "image_size": [world.camera.intrinsics.width, world.camera.intrinsics.height],
        "triangles": int(len(world.town.faces)),
        "world_build_s": build_s,
        "lidar_only_fps": args.frames / lidar_s,
        "lidar_camera_imu_fps": args.frames / full_s,
        "writer_frames": args.writer_frames,
        "simulate_to_disk_fps_2_workers": writer_fps,
        "simulate_to_disk_steady_fps_2_workers": writer_steady_fps,
        "simulate_to_disk_lidar_imu_fps_2_workers": writer_lidar_fps,
        "simulate_to_disk_lidar_imu_steady_fps_2_workers": writer_lidar_steady_fps,
        "goal_fps": {"lidar_only": 30, "lidar_camera_imu": 5},
    }, indent=2))


if __name__ == "__main__":
    main()
