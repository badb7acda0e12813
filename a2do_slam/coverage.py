"""Whether a source's confidence holds: the share of its per-step relative-translation errors
(against the ground truth, per axis) inside the 1 and 2 sigma it gave, from a run folder; and the
same of its rotation errors (per axis of the error's rotation vector, against its rotation sigma).

Gaussian errors put 68.3 % inside 1 sigma and 95.4 % inside 2; fewer is an overconfident source
(the smoother trusts it too much), more an underconfident one.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.trajectory_io import read_trajectory


def coverage(run_dir: Path, source: str) -> dict | None:
    """Share of per-axis relative-translation errors of a source inside its predicted 1 and 2
    sigma (run_dir's ground_truth.tum.txt, trajectory_SOURCE.tum.txt and diagnostics.jsonl, whose
    lines are the processed frames in order); None without them or without a sigma."""
    run_dir = Path(run_dir)
    gt_path, est_path, diag_path = run_dir / "ground_truth.tum.txt", run_dir / f"trajectory_{source}.tum.txt", run_dir / "diagnostics.jsonl"
    if not (gt_path.is_file() and est_path.is_file() and diag_path.is_file()):
        return None
    gt = read_trajectory(gt_path, "tum").poses_T_world_body
    est = read_trajectory(est_path, "tum").poses_T_world_body
    rows = [json.loads(line) for line in diag_path.read_text().splitlines() if line.strip()]
    errors, sigmas = [], []
    for k in range(1, min(len(gt), len(est), len(rows))):
        sigma = rows[k]["sigmas"].get(source)
        if sigma is None:
            continue
        M_true = geometry.relative(gt[k - 1], gt[k])
        M_est = geometry.relative(est[k - 1], est[k])
        M_err = geometry.relative(M_true, M_est)
        errors.append(np.concatenate([np.abs(geometry.so3_log(M_err[:3, :3])), np.abs(M_err[:3, 3])]))
        sigmas.append(np.asarray(sigma))
    if not errors:
        return None
    e, s = np.array(errors), np.array(sigmas)  # (steps, 6) each: rotation (rad), translation (m)
    e_t, s_t, e_r, s_r = e[:, 3:], s[:, 3:], e[:, :3], s[:, :3]
    return {
        "coverage_1sigma": float(np.mean(e_t <= s_t)), "coverage_2sigma": float(np.mean(e_t <= 2 * s_t)),
        "median_sigma_m": float(np.median(s_t)), "median_error_m": float(np.median(e_t)),
        "rotation_coverage_1sigma": float(np.mean(e_r <= s_r)), "rotation_coverage_2sigma": float(np.mean(e_r <= 2 * s_r)),
        "median_rotation_sigma_rad": float(np.median(s_r)), "median_rotation_error_rad": float(np.median(e_r)),
        "motions": len(e),
    }
