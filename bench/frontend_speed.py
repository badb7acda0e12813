"""Frontend speed: the streaming step (projection, RGB resize, IMU resampling, network) per
frame at the compact size and the paper size, on simulated frames (64 x 1024 LiDAR, 1241 x 376
camera), the compact size with the LiDAR translation prior (its alignment runs in the step too;
with the strict rule and every return, and with the shipped LVIO's rule, cut and forward probe,
which solves the alignment twice more on a quarter of its points) and the
compact VIO with the camera's road prior (the shipped VIO's: corner tracking and the
ground-plane solve in the step). Prints JSON.

    .venv/bin/python -m bench.frontend_speed [--frames 30] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam import geometry
from a2do_slam.simulation.writer import T_CAM0_VELO, build_world
from a2do_slam.types import Frame
from frontend.checkpoint import SHIPPED_MODEL, load_checkpoint
from frontend.model import A2do, A2doConfig
from frontend.odometry import A2doOdometry


def frames_from_sim(n: int) -> tuple[list[Frame], dict]:
    """The frames and the camera's calibration (intrinsics, T_body_cam)."""
    world = build_world(SCENARIOS["Town05_dynamic_clear_noon"], n, seed=0)
    rng = np.random.default_rng(0)
    imu, _, _ = world.drive.imu(100.0, np.eye(4))
    frames = []
    for i in range(n):
        f = world.render_frame(i, rng)
        prev = None if i == 0 else int(world.stamps_ns[i - 1])
        frames.append(Frame(i, f["stamp_ns"], points=f["points"], point_times_s=f["point_times_s"], image=f["image"], imu=imu.between(prev, f["stamp_ns"])))
    return frames, {"camera": world.camera.intrinsics, "T_body_cam": geometry.inverse(T_CAM0_VELO)}


def time_steps(odometry: A2doOdometry, frames: list[Frame]) -> dict:
    odometry.step(frames[0])
    odometry.step(frames[1])  # warm-up
    times = []
    for f in frames[2:]:
        t0 = time.perf_counter()
        odometry.step(f)
        times.append(time.perf_counter() - t0)
    t = np.array(times)
    return {"median_ms": float(np.median(t) * 1e3), "p90_ms": float(np.percentile(t, 90) * 1e3), "hz": float(1.0 / np.median(t)), "steps": len(t)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    frames, camera = frames_from_sim(args.frames)
    out = {"bench": "frontend_speed", "device": args.device, "torch_threads": torch.get_num_threads()}
    shipped = load_checkpoint(SHIPPED_MODEL)[0].config
    shipped_rule = {k: getattr(shipped, k) for k in ("lidar_prior_neighbours", "lidar_prior_min_range_m", "lidar_prior_min_range_keep", "lidar_prior_probe_shift_m")}
    configs = (
        ("compact", A2doConfig.compact()), ("compact_with_lidar_prior", A2doConfig.compact(translation_prior=True)),
        ("compact_with_the_shipped_lidar_prior_rule", A2doConfig.compact(translation_prior=True, **shipped_rule)),
        ("compact_with_the_shipped_rule_without_the_probe", A2doConfig.compact(translation_prior=True, **(shipped_rule | {"lidar_prior_probe_shift_m": 0.0}))),
        ("compact_vio_with_camera_prior", A2doConfig.compact(variant="vio", visual_prior=True)), ("paper", A2doConfig.paper()),
    )
    for name, cfg in configs:
        model = A2do(cfg)
        odo = A2doOdometry(model, device=args.device, **camera)
        out[name] = {"lidar_hw": cfg.lidar_hw, "rgb_hw": cfg.rgb_hw, "parameters": sum(p.numel() for p in model.parameters()), **time_steps(odo, frames if name != "paper" else frames[:8])}
    out["goal"] = {"compact_hz": 20, "paper_fps_reported_rtx3060ti": [40, 50]}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
