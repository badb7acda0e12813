"""KISS-ICP's accuracy on a drive from several first frames: how much one scan moves it. Prints JSON.

KISS-ICP (our adapter, the default config) runs over each drive once per --starts frame, from
that frame to the end, and each estimate is scored against the ground truth of the same frames as
the comparison scores it (APE after SE(3) alignment, KITTI t_rel / r_rel), with the length of the
estimated path against the true one (a slide along the road shortens it) and where it falls short
(the truth's step lengths less the estimate's, summed per 100 frames):

    .venv/bin/python -m bench.kiss_icp_start data/sim/heldout/Town05_static_foggy_noon \\
        --starts 0 1 2 3 4 5 [--workers 2]

Per drive: each start's figures and their smallest, median and largest APE.
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from a2do_slam import metrics
from a2do_slam.config import KissIcpConfig
from a2do_slam.datasets.registry import open_sequence
from a2do_slam.trajectory import Trajectory
from backend.kiss_icp_source import KissIcpOdometry


def run_from(path: str, start: int, max_frames: int | None) -> dict:
    sequence = open_sequence(path)
    if sequence.ground_truth is None:
        raise SystemExit(f"{path}: no ground truth")
    end = min(len(sequence), max_frames or len(sequence))
    if not 0 <= start < end - 1:
        raise SystemExit(f"{path}: start {start} leaves no motion in frames 0..{end - 1}")
    odometry = KissIcpOdometry(KissIcpConfig(max_threads=1))
    # Poses of the frames KISS-ICP registered, chained from the first one's.
    poses_T_world_body, frames = [np.eye(4)], [start]
    odometry.step(sequence[start])
    for i in range(start + 1, end):
        motion = odometry.step(sequence[i])
        if motion is not None:
            poses_T_world_body.append(poses_T_world_body[-1] @ motion.T_prev_curr)
            frames.append(i)
    frames = np.asarray(frames)
    stamps_ns = sequence.stamps_ns[frames]
    truth = sequence.ground_truth
    traj_ref = Trajectory(truth.poses_T_world_body[np.searchsorted(truth.stamps_ns, stamps_ns)], stamps_ns, frames)
    traj_est = Trajectory(np.asarray(poses_T_world_body), stamps_ns, frames)
    scores = metrics.evaluate(traj_ref, traj_est, align="se3")
    # Where the length goes: the truth's step lengths less KISS-ICP's, summed per 100 frames.
    true_steps_m = np.linalg.norm(np.diff(traj_ref.poses_T_world_body[:, :3, 3], axis=0), axis=1)  # (N-1,)
    est_steps_m = np.linalg.norm(np.diff(traj_est.poses_T_world_body[:, :3, 3], axis=0), axis=1)
    block = frames[1:] // 100
    shortfall_m = {f"{b * 100}-{b * 100 + 99}": round(float((true_steps_m - est_steps_m)[block == b].sum()), 2) for b in np.unique(block)}
    return {
        "start": start,
        "frames": int(frames.size),
        "ape_rmse_m": round(scores["ape_rmse_m"], 3),
        "t_rel_pct": None if scores["t_rel_pct"] is None else round(scores["t_rel_pct"], 3),
        "r_rel_deg_per_100m": None if scores["r_rel_deg_per_100m"] is None else round(scores["r_rel_deg_per_100m"], 3),
        "path_length_ratio": round(traj_est.path_length_m / traj_ref.path_length_m, 4),
        "length_shortfall_m_per_100_frames": shortfall_m,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("drives", nargs="+", help="drives with ground truth")
    parser.add_argument("--starts", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    jobs = [(d, s) for d in args.drives for s in args.starts]
    with ProcessPoolExecutor(max(args.workers, 1)) as pool:
        runs = list(tqdm(pool.map(run_from, *zip(*jobs), [args.max_frames] * len(jobs)), total=len(jobs), desc="KISS-ICP runs", unit="run"))
    report: dict = {"bench": "kiss_icp_start", "starts": args.starts, "drives": {}}
    for drive in args.drives:
        mine = [r for (d, _), r in zip(jobs, runs) if d == drive]
        ape = np.array([r["ape_rmse_m"] for r in mine])
        report["drives"][Path(drive).name] = {
            "runs": mine,
            "ape_rmse_m_min": float(ape.min()), "ape_rmse_m_median": float(np.median(ape)), "ape_rmse_m_max": float(ape.max()),
        }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
