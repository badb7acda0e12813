"""The rotation a step without gyro samples takes from the scans (frontend.lidar_prior.
rotation_from_scans) against the gyro's, both against the ground truth, on a simulated drive
that turns, and the prior's time a step with and without it; also the scans' rotation started
from the gyro's (a model's lidar_prior_rotation "scans"). Prints JSON.

    .venv/bin/python -m bench.lidar_rotation [--scenario Town05_static_clear_noon] [--frames 600] [--seed 900]
    .venv/bin/python -m bench.lidar_rotation --data data/sim/heldout/Town05_static_rainy_night  # a drive rendered before

The drive (camera scale 0.5, as the held-out benches render it) is cached under data/bench/.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from a2do_slam import geometry
from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.provenance import render_mismatch
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from frontend.checkpoint import SHIPPED_MODEL, load_checkpoint
from frontend.imu_prior import gyro_rotation_prior
from frontend.lidar_prior import LidarTranslationPrior


def _stats(errors_deg: np.ndarray) -> dict:
    return {"mean": float(errors_deg.mean()), "p95": float(np.quantile(errors_deg, 0.95)), "max": float(errors_deg.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="Town05_static_clear_noon")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=900)
    parser.add_argument("--data", type=Path, default=None, help="a simulated drive rendered before (instead of the scenario's)")
    args = parser.parse_args()
    drive = args.data or Path("data/bench") / f"{args.scenario}-{args.frames}-seed{args.seed}"
    if args.data is None and render_mismatch(drive, args.frames, seed=args.seed, camera_scale=0.5, camera=True) is not None:
        simulate(SCENARIOS[args.scenario], args.frames, args.seed, drive, camera_scale=0.5)
    seq = open_sequence(drive)
    poses = seq.ground_truth.poses_T_world_body
    cfg = load_checkpoint(SHIPPED_MODEL)[0].config.lidar_prior_config  # the shipped LVIO's prior
    without_gyro, with_gyro = LidarTranslationPrior(seq.calibration.lidar, cfg=cfg), LidarTranslationPrior(seq.calibration.lidar, cfg=cfg)
    from_gyro = LidarTranslationPrior(seq.calibration.lidar, cfg=dataclasses.replace(cfg, rotation="scans"))
    scans_deg, gyro_deg, signed_deg, true_deg = [], [], [], []
    from_gyro_deg, from_gyro_signed_deg, gyro_signed_deg, gated = [], [], [], 0
    step_s = {"without_gyro": [], "with_gyro": []}
    previous = None
    for i in range(len(seq)):
        frame = seq[i]
        gyro = np.zeros(3)
        if previous is not None:
            gyro, _ = gyro_rotation_prior(frame.imu, int(previous.stamp_ns), int(frame.stamp_ns), seq.calibration.T_body_imu)
        # Each step timed: the rotation from the scans then the translation, against the translation alone.
        t0 = time.perf_counter()
        dt_s = 0.0 if previous is None else (int(frame.stamp_ns) - int(previous.stamp_ns)) * 1e-9
        _, rotvec = without_gyro.step_without_gyro(frame.points, frame.point_times_s, dt_s)
        t1 = time.perf_counter()
        with_gyro.step(frame.points, gyro)
        t2 = time.perf_counter()
        _, started_rotvec, source = from_gyro.step_with_gyro(frame.points, gyro, frame.point_times_s, dt_s)
        if previous is not None:
            step_s["without_gyro"].append(t1 - t0)
            step_s["with_gyro"].append(t2 - t1)
            R_true = geometry.relative(poses[i - 1], poses[i])[:3, :3]
            error = geometry.so3_log(R_true.T @ geometry.so3_exp(rotvec))
            scans_deg.append(np.degrees(np.linalg.norm(error)))
            signed_deg.append(np.degrees(error))
            gyro_error = geometry.so3_log(R_true.T @ geometry.so3_exp(gyro))
            gyro_deg.append(np.degrees(np.linalg.norm(gyro_error)))
            gyro_signed_deg.append(np.degrees(gyro_error))
            started_error = geometry.so3_log(R_true.T @ geometry.so3_exp(started_rotvec))
            from_gyro_deg.append(np.degrees(np.linalg.norm(started_error)))
            from_gyro_signed_deg.append(np.degrees(started_error))
            gated += source == "gyro"
            true_deg.append(np.degrees(np.linalg.norm(geometry.so3_log(R_true))))
        previous = frame
    print(json.dumps({
        "drive": str(drive), "steps": len(scans_deg), "turned_deg": float(np.sum(true_deg)), "path_m": seq.ground_truth.path_length_m,
        "rotation_error_deg": {"scans": _stats(np.array(scans_deg)), "gyro": _stats(np.array(gyro_deg)), "scans_from_gyro": _stats(np.array(from_gyro_deg))},
        # roll, pitch, yaw in the body frame: a drift the per-step errors' size does not show
        "scans_mean_signed_error_deg_per_step": np.mean(signed_deg, axis=0).tolist(),
        "scans_from_gyro_mean_signed_error_deg_per_step": np.mean(from_gyro_signed_deg, axis=0).tolist(),
        "gyro_mean_signed_error_deg_per_step": np.mean(gyro_signed_deg, axis=0).tolist(),
        "scans_from_gyro_steps_that_kept_the_gyros": gated,  # frontend.lidar_prior.SCANS_ROTATION_GATE_DEG
        "step_ms_median": {k: 1e3 * float(np.median(v)) for k, v in step_s.items()},  # images, solves, bookkeeping
        "torch_threads": torch.get_num_threads(),
    }, indent=2))


if __name__ == "__main__":
    main()
