"""The camera's rotation between frames (frontend.visual_rotation), the rotation a step without
gyro samples and without a LiDAR alignment takes, against the ground truth: per drive the share
of steps it gave one and its errors per axis of the camera frame (x right, y down, z forward),
their 68.27 % and 95.45 % quantiles, in degrees and as the flow in pixels they make (the angle
times the focal length: CAMERA_ROTATION_SIGMA_PX is the first over the held-out town's six), and
the share inside the camera's sigma's 1 and 2 bounds; the step's time. Prints JSON.

    .venv/bin/python -m bench.camera_rotation                       # the held-out six under data/sim/heldout/
    .venv/bin/python -m bench.camera_rotation --data D [--data D2] [--calib F] [--gt F] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from frontend.visual_rotation import CAMERA_ROTATION_SIGMA_PX, CameraRotation, rotation_flow_px_per_rad

HELDOUT = Path("data/sim/heldout")
QUANTILES = {"q68_deg": 0.6827, "q95_deg": 0.9545}


def drive_errors(path: Path, dataset: DatasetConfig) -> dict:
    """Per-step errors (M, 3) in the camera frame (deg), the steps, and the step times (s)."""
    seq = open_sequence(path, dataset)
    cal = seq.calibration
    poses = seq.ground_truth.poses_T_world_body
    rotation = CameraRotation(cal.camera, cal.T_body_cam)
    R_cam_body = cal.T_body_cam[:3, :3].T
    errors_deg, step_s, steps = [], [], 0
    for i in range(len(seq)):
        frame = seq[i]
        t0 = time.perf_counter()
        rotvec = rotation.step(frame.image)
        if i == 0:
            continue
        step_s.append(time.perf_counter() - t0)
        steps += 1
        if rotvec is None:
            continue
        # The error in the camera's axes: R_cam_body (R_true^T R_est) R_body_cam.
        R_error = geometry.relative(poses[i - 1], poses[i])[:3, :3].T @ geometry.so3_exp(rotvec)
        errors_deg.append(np.degrees(geometry.so3_log(R_cam_body @ R_error @ R_cam_body.T)))
    px_per_rad = rotation_flow_px_per_rad(cal.camera)
    return {"errors_deg": np.array(errors_deg).reshape(-1, 3), "steps": steps, "step_s": np.array(step_s), "px_per_rad": px_per_rad}


def summary(errors_deg: np.ndarray, px_per_rad: np.ndarray, steps: int) -> dict:
    """errors_deg (M, 3); px_per_rad (M, 3), each step's camera's."""
    out = {"steps": steps, "solved": len(errors_deg), "solved_share": len(errors_deg) / max(steps, 1)}
    if len(errors_deg):
        magnitude_deg = np.abs(errors_deg)
        magnitude_px = np.radians(magnitude_deg) * px_per_rad
        out.update({name: np.quantile(magnitude_deg, q, axis=0).round(4).tolist() for name, q in QUANTILES.items()})
        out.update({name.replace("deg", "px"): np.quantile(magnitude_px, q, axis=0).round(4).tolist() for name, q in QUANTILES.items()})
        out["inside_1_sigma"] = (magnitude_px <= CAMERA_ROTATION_SIGMA_PX).mean(axis=0).round(3).tolist()
        out["inside_2_sigma"] = (magnitude_px <= 2 * CAMERA_ROTATION_SIGMA_PX).mean(axis=0).round(3).tolist()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, action="append", help="drives (default: the held-out six under data/sim/heldout/)")
    parser.add_argument("--calib", default=None)
    parser.add_argument("--gt", default=None)
    parser.add_argument("--frames", type=int, default=None, help="the first N frames of each drive")
    args = parser.parse_args()
    drives = args.data or sorted(p for p in HELDOUT.iterdir() if p.is_dir())
    dataset = DatasetConfig(calib_file=args.calib, gt_file=args.gt, max_frames=args.frames)
    out = {"bench": "camera_rotation", "sigma_px": CAMERA_ROTATION_SIGMA_PX.round(4).tolist(), "drives": {}}
    pooled, pooled_px_per_rad, step_s, steps = [], [], [], 0
    for drive in drives:
        result = drive_errors(drive, dataset)
        px_per_rad = np.broadcast_to(result["px_per_rad"], result["errors_deg"].shape)
        out["drives"][str(drive)] = summary(result["errors_deg"], px_per_rad, result["steps"])
        out["drives"][str(drive)]["sigma_deg"] = np.degrees(CAMERA_ROTATION_SIGMA_PX / result["px_per_rad"]).round(4).tolist()
        pooled.append(result["errors_deg"])
        pooled_px_per_rad.append(px_per_rad)
        step_s.append(result["step_s"])
        steps += result["steps"]
    out["all"] = summary(np.concatenate(pooled), np.concatenate(pooled_px_per_rad), steps)
    times_ms = np.concatenate(step_s) * 1e3
    out["step_ms"] = {"median": float(np.median(times_ms)), "p90": float(np.percentile(times_ms, 90))}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
