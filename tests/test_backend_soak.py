"""Reliability: a 10 000-keyframe drive (about 17 minutes of driving) through the smoother."""

from __future__ import annotations

import numpy as np

from a2do_slam import metrics
from backend.smoother import Smoother
from tests.sim_backend import make_case, noisy_motion, run_smoother


def test_ten_thousand_keyframes_without_exception():
    case = make_case(999.9, seed=11, initial_speed_m_s=5.0)
    assert len(case.gt) == 10_000
    rng = np.random.default_rng(11)
    smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
    results = run_smoother(case, smoother, lambda k: [noisy_motion(case.true_motion(k), 5e-4, 0.02, rng, "learned")])
    assert len(results) == 10_000
    traj = smoother.trajectory()
    assert np.all(np.isfinite(traj.poses_T_world_body))
    assert not [e for e in smoother.events if e["kind"] in ("recovered", "reanchored")]
    # Local accuracy does not degrade over the long chain: over the last 1 000 keyframes the
    # per-keyframe relative error stays well below the odometry's own (2 cm and 0.029 deg per
    # axis: mean error norms of 3.2 cm and 0.046 deg).
    tail = slice(9_000, 10_000)
    rpe_t, rpe_r = metrics.rpe_by_frames(case.gt.select(tail), traj.select(tail))
    print(f"soak: rpe {rpe_t.mean:.4f} m {rpe_r.mean:.4f} deg, ape {metrics.ape_translation(case.gt, traj).rmse:.1f} m over {case.gt.path_length_m:.0f} m")
    assert rpe_t.mean < 0.016
    assert rpe_r.mean < 0.035
