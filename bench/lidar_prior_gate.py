"""The LiDAR prior on the drives of a suite under other settings (its first outlier gate, its
neighbour rule). Prints JSON.

The prior (frontend.lidar_prior) starts each step's alignment at the previous step's
translation and admits point pairs whose point-to-plane residual lies inside a gate that shrinks
from `gate_start_m` (1 m) to 0.2 m. A car driving a few metres ahead at the ego car's speed has a
residual of about one step's length (0.6-1.2 m at 6-12 m/s) under the true motion and lies still
in the sensor's frame: inside a 1 m gate its rear pulls the solution towards standing still, the
more where the fixed world's far surfaces are gone (fog). Per drive of a suite and per starting
gate, the gyro's rotation composed with the prior's translation from the true initial pose (the
"gyro + LiDAR prior" of bench.frontend_accuracy): t_rel, APE, the share of steps whose
translation is off by more than 0.1 m, the steps' forward RMS error, median error and summed
forward error over the path (the bias), and the median inlier share; the means of t_rel and APE
over the drives. `--variant` compares other settings of the prior, e.g. the neighbour rule
(`one:neighbours=one`), the nearest return it takes (`near8:neighbours=one,min_range_m=8`) or
how many returns that cut leaves at least (`keep15k:neighbours=one,min_range_m=8,min_range_keep=15000`).

    .venv/bin/python -m bench.lidar_prior_gate [--suite heldout] [--data data/sim/heldout] [--gates 1.0,0.5] [--frames N] \\
        [--variant "one:neighbours=one"]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from a2do_slam import geometry
from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.scenarios import SUITES
from a2do_slam.trajectory import Trajectory
from bench.frontend_accuracy import compose, scores
from frontend.imu_prior import sequence_rotation_priors
from frontend.lidar_prior import INLIER_SHARE, LidarPriorConfig, LidarTranslationPrior


def score_prior(job: tuple[str, int | None, str, LidarPriorConfig]) -> tuple[str, str, dict]:
    """One drive, one prior setting: the composed trajectory's scores and the step errors (one
    torch thread in each worker: the workers share the cores, and forked workers that each keep
    the parent's thread pool ran about 15 times slower here)."""
    torch.set_num_threads(1)
    path, frames, label, cfg = job
    seq = open_sequence(path)
    n = min(len(seq), frames or len(seq))
    poses = seq.ground_truth.interpolate(seq.stamps_ns[:n]).poses_T_world_body
    true_t = geometry.relative(poses[:-1], poses[1:])[:, :3, 3]  # (n - 1, 3)
    rot = sequence_rotation_priors(seq)
    prior = LidarTranslationPrior(seq.calibration.lidar, cfg=cfg)
    motions, inlier_shares = [], []
    for i, frame in enumerate(seq.frames):
        if i >= n:
            break
        step = prior.step(frame.points, rot[i])
        if i > 0:
            motions.append(geometry.make_pose(geometry.so3_exp(rot[i].astype(np.float64)), step[:3]))
            inlier_shares.append(float(step[INLIER_SHARE]))
    err = (np.array([M[:3, 3] for M in motions]) - true_t)[1:]  # (n - 2, 3); the first step starts from zero
    norm = np.linalg.norm(err, axis=1)
    row = scores(Trajectory(poses, seq.stamps_ns[:n]), compose(poses[0], motions))
    row["share_steps_off_0.1_m"] = round(float((norm > 0.1).mean()), 4)
    row["forward_rms_mm"] = round(1000 * float(np.sqrt((err[:, 0] ** 2).mean())), 2)
    row["median_step_error_mm"] = round(1000 * float(np.median(norm)), 2)
    row["forward_bias_pct"] = round(100 * float(err[:, 0].sum() / np.linalg.norm(true_t[1:], axis=1).sum()), 3)  # summed error over path
    row["inlier_share_median"] = round(float(np.median(inlier_shares[1:])), 4)
    return Path(path).name, label, row


def parse_variant(text: str) -> tuple[str, LidarPriorConfig]:
    """NAME:key=value[,key=value] over LidarPriorConfig's fields (each of its default's type)."""
    name, _, settings = text.partition(":")
    if not name or not settings:
        raise SystemExit(f"--variant {text!r}: expected NAME:key=value[,key=value]")
    changes = {}
    for item in settings.split(","):
        key, _, value = item.partition("=")
        if key not in LidarPriorConfig.__dataclass_fields__:
            raise SystemExit(f"--variant {text!r}: LidarPriorConfig has no field {key!r}")
        changes[key] = type(getattr(LidarPriorConfig(), key))(value)
    return name, replace(LidarPriorConfig(), **changes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="heldout", choices=sorted(SUITES))
    parser.add_argument("--data", default="data/sim/heldout")
    parser.add_argument("--gates", default="1.0,0.5", help="starting gates to compare, m")
    parser.add_argument("--variant", action="append", default=[], help="NAME:key=value[,key=value] of LidarPriorConfig, repeatable")
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    settings = {str(float(g)): replace(LidarPriorConfig(), gate_start_m=float(g)) for g in args.gates.split(",") if g}
    settings |= dict(parse_variant(v) for v in args.variant)
    jobs = [(str(Path(args.data) / name), args.frames, label, cfg) for name in SUITES[args.suite] for label, cfg in settings.items()]
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        results = pool.map(score_prior, jobs, chunksize=1)
    out = {"bench": "lidar_prior_gate", "suite": args.suite, "data": args.data, "settings": {k: asdict(c) for k, c in settings.items()}, "drives": {}}
    for name, label, row in results:
        out["drives"].setdefault(name, {})[label] = row
    # Over the drives long enough for a t_rel (100 m segments).
    t_rels = {label: [d[label]["t_rel_pct"] for d in out["drives"].values() if d[label]["t_rel_pct"] is not None] for label in settings}
    out["mean_t_rel_pct"] = {label: float(np.mean(v)) if v else None for label, v in t_rels.items()}
    out["mean_ape_rmse_m"] = {label: round(float(np.mean([d[label]["ape_rmse_m"] for d in out["drives"].values()])), 4) for label in settings}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
