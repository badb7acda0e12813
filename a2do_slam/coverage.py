"""Whether a source's confidence holds: the share of its per-step relative-translation errors
(against the ground truth, per axis) inside the 1 and 2 sigma it gave, from a run folder.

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
        errors.append(np.abs(geometry.relative(M_true, M_est)[:3, 3]))
        sigmas.append(np.asarray(sigma[3:]))
    if not errors:
        return None
    e, s = np.array(errors), np.array(sigmas)  # (steps, 3) each
    return {"coverage_1sigma": float(np.mean(e <= s)), "coverage_2sigma": float(np.mean(e <= 2 * s)), "median_sigma_m": float(np.median(s)), "median_error_m": float(np.median(e)), "motions": len(e)}
