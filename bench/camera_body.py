"""The shipped VIO with the camera as the body against the same drives with the LiDAR's frame as
the body (frontend.network_frame): each held-out drive without its scans, once as the simulator
wrote it and once re-expressed in the camera's frame (x right, y down, z forward; the IMU's
extrinsic into it; taken as level, or with --level-by-gravity levelled by gravity). Per drive:
t_rel / r_rel (KITTI devkit) and APE of both composed trajectories in the LiDAR's frame, the
largest per-step difference of their translations, and the camera keep rate of each. Prints
JSON.

    .venv/bin/python -m bench.camera_body [--data data/sim/heldout] [--frames N] [--level-by-gravity]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.datasets import open_sequence
from bench.frontend_accuracy import compose, scores
from frontend.checkpoint import SHIPPED_VIO_MODEL
from frontend.odometry import A2doOdometry


def drive_figures(drive: Path, frames: int | None, level_by_gravity: bool) -> dict:
    seq = open_sequence(drive)
    cal = seq.calibration
    T_cam_body = geometry.inverse(cal.T_body_cam)
    lidar_body = A2doOdometry.from_checkpoint(SHIPPED_VIO_MODEL, camera=cal.camera, T_body_cam=cal.T_body_cam, T_body_imu=cal.T_body_imu)
    camera_body = A2doOdometry.from_checkpoint(
        SHIPPED_VIO_MODEL, camera=cal.camera, T_body_cam=np.eye(4), T_body_imu=T_cam_body @ cal.T_body_imu, level_camera_by_gravity=level_by_gravity,
    )
    n = len(seq) if frames is None else min(frames, len(seq))
    motions = {"lidar_body": [], "camera_body": []}
    kept = {"lidar_body": [], "camera_body": []}
    for i in range(n):
        frame = dataclasses.replace(seq[i], points=None)  # no scans: the body is what the calibration says
        m_lidar, m_camera = lidar_body.step(frame), camera_body.step(frame)
        if m_lidar is None:
            continue
        motions["lidar_body"].append(m_lidar.T_prev_curr)
        motions["camera_body"].append(cal.T_body_cam @ m_camera.T_prev_curr @ T_cam_body)  # into the LiDAR's frame
        kept["lidar_body"].append(m_lidar.diagnostics["keep"]["visual"])
        kept["camera_body"].append(m_camera.diagnostics["keep"]["visual"])
    gt = seq.ground_truth.interpolate(seq.stamps_ns[:n])
    out = {"frames": n}
    for name, steps in motions.items():
        out[name] = {**scores(gt, compose(gt.poses_T_world_body[0], steps)), "camera_keep_rate": float(np.mean(kept[name]))}
    diff = [np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(motions["lidar_body"], motions["camera_body"])]
    out["step_translation_difference_m"] = {"max": float(np.max(diff)), "mean": float(np.mean(diff))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/sim/heldout"))
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--level-by-gravity", action="store_true", help="the camera body levelled by the first frames' gravity")
    args = parser.parse_args()
    drives = sorted(p for p in args.data.iterdir() if (p / "scenario.json").is_file())
    if not drives:
        raise SystemExit(f"no simulated drives under {args.data} (a2do-slam simulate --suite heldout --frames 600 --out {args.data})")
    print(json.dumps({d.name: drive_figures(d, args.frames, args.level_by_gravity) for d in drives}, indent=2))


if __name__ == "__main__":
    main()
