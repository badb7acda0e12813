"""The cross-check on corrupted stretches: fused APE with clean inputs, with a 5 s LiDAR
blackout, with a biased learned motion for 5 s, and that bias without the cross-check. Prints JSON.

    .venv/bin/python -m bench.backend_crosscheck
"""

from __future__ import annotations

import json

import numpy as np

from a2do_slam import geometry, metrics
from a2do_slam.config import CrossCheckConfig
from a2do_slam.types import Motion
from backend.smoother import Smoother
from tests.sim_backend import make_case, noisy_motion, run_smoother


def main() -> None:
    case = make_case(60.0, seed=7, initial_speed_m_s=6.0)
    rng = np.random.default_rng(7)
    n = len(case.gt)
    learned = {k: noisy_motion(case.true_motion(k), 1e-3, 0.03, rng, "learned") for k in range(1, n)}
    icp = {k: noisy_motion(case.true_motion(k), 5e-4, 0.015, rng, "icp") for k in range(1, n)}
    bias = geometry.make_pose(geometry.so3_exp([0, 0, np.radians(0.3)]), [0.15, 0.0, 0.0])
    blackout, corrupt = range(200, 250), range(300, 350)

    def run(motions_at, crosscheck=None):
        smoother = Smoother(case.calibration, crosscheck=crosscheck, initial_T_world_body=case.gt.poses_T_world_body[0])
        results = run_smoother(case, smoother, motions_at)
        return metrics.ape_translation(case.gt, smoother.trajectory()).rmse, results

    def biased(k):
        m = learned[k]
        return [Motion(m.T_prev_curr @ bias, m.covariance, "learned") if k in corrupt else m, icp[k]]

    clean, _ = run(lambda k: [learned[k], icp[k]])
    dark, dark_results = run(lambda k: [learned[k]] + ([] if k in blackout else [icp[k]]))
    bad, bad_results = run(biased)
    unchecked, _ = run(biased, CrossCheckConfig(enabled=False))
    learned_only, _ = run(lambda k: [learned[k]])
    print(json.dumps({
        "bench": "backend_crosscheck",
        "path_length_m": case.gt.path_length_m,
        "ape_rmse_m": {"clean": clean, "lidar_blackout_5s": dark, "biased_learned_5s": bad, "biased_learned_5s_no_crosscheck": unchecked, "learned_only": learned_only},
        "ratio_to_clean": {"lidar_blackout_5s": dark / clean, "biased_learned_5s": bad / clean, "biased_learned_5s_no_crosscheck": unchecked / clean},
        "blackout_keyframes_flagged": sum("icp" in r.decision.missing for r in dark_results),
        "corrupt_keyframes_learned_dropped": sum("learned" in r.decision.dropped for k, r in enumerate(bad_results) if k in corrupt),
        "clean_keyframes_learned_dropped": sum("learned" in r.decision.dropped for k, r in enumerate(bad_results) if k not in corrupt),
        "corrupt_keyframes": len(corrupt),
    }, indent=2))


if __name__ == "__main__":
    main()
