"""The learned-versus-geometric cross-check: unit cases and corrupted stretches in a full graph."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry, metrics
from a2do_slam.config import CrossCheckConfig
from a2do_slam.types import Motion
from backend import noise
from backend.crosscheck import chi2_distance, cross_check
from backend.smoother import Smoother
from tests.sim_backend import make_case, noisy_motion, run_smoother

STEP = geometry.make_pose(geometry.so3_exp([0, 0, 0.01]), [1.0, 0.0, 0.0])
COV = noise.pose_covariance(1e-3, 0.02)


def motion(source, dx=0.0, dyaw=0.0):
    return Motion(STEP @ geometry.make_pose(geometry.so3_exp([0, 0, dyaw]), [dx, 0, 0]), COV, source)


def test_chi2_distance_is_the_mahalanobis_norm():
    # 0.1 m apart along x, summed variance 2 * 0.02^2: d2 = 0.1^2 / 0.0008 = 12.5.
    assert chi2_distance(motion("a"), motion("b", dx=0.1)) == pytest.approx(12.5, rel=1e-6)


def test_all_consistent_are_accepted():
    kept, d = cross_check([motion("learned"), motion("icp", dx=0.01)], motion("imu"), CrossCheckConfig())
    assert [m.source for m in kept] == ["learned", "icp"] and not d.flagged
    assert set(d.tests) == {"learned|icp", "learned|imu", "icp|imu"}


def test_the_outvoted_source_is_dropped():
    kept, d = cross_check([motion("learned", dx=0.5), motion("icp")], motion("imu", dx=0.01), CrossCheckConfig())
    assert [m.source for m in kept] == ["icp"]
    assert d.dropped == ["learned"] and d.reason == "outvoted"


def test_imu_is_the_suspect_when_the_two_sources_agree():
    kept, d = cross_check([motion("learned"), motion("icp", dx=0.01)], motion("imu", dx=0.6), CrossCheckConfig())
    assert [m.source for m in kept] == ["learned", "icp"] and d.reason == "imu suspect"


def test_lone_source_against_imu_is_downweighted():
    kept, d = cross_check([motion("learned", dx=0.3)], motion("imu"), CrossCheckConfig())
    assert len(kept) == 1
    factor = d.downweighted["learned"]
    assert factor == pytest.approx(chi2_distance(motion("learned", dx=0.3), motion("imu")) / 22.458, rel=1e-6)
    np.testing.assert_allclose(kept[0].covariance, COV * factor)


def test_two_sources_without_imu_that_disagree_are_both_downweighted():
    kept, d = cross_check([motion("learned", dx=0.5), motion("icp")], None, CrossCheckConfig())
    assert set(d.downweighted) == {"learned", "icp"} and d.reason == "unresolved"
    assert len(kept) == 2


@pytest.fixture(scope="module")
def scenario():
    case = make_case(60.0, seed=7, initial_speed_m_s=6.0)
    rng = np.random.default_rng(7)
    n = len(case.gt)
    learned = {k: noisy_motion(case.true_motion(k), 1e-3, 0.03, rng, "learned") for k in range(1, n)}
    icp = {k: noisy_motion(case.true_motion(k), 5e-4, 0.015, rng, "icp") for k in range(1, n)}
    return case, learned, icp


def fused_ape(case, motions_at):
    smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
    results = run_smoother(case, smoother, motions_at)
    return metrics.ape_translation(case.gt, smoother.trajectory()).rmse, results


def test_lidar_blackout_is_flagged_and_fused_error_stays_close(scenario):
    case, learned, icp = scenario
    clean_ape, _ = fused_ape(case, lambda k: [learned[k], icp[k]])
    blackout = range(200, 250)  # 5 s at 10 Hz: the LiDAR gives nothing
    ape, results = fused_ape(case, lambda k: [learned[k]] + ([] if k in blackout else [icp[k]]))
    flagged = [k for k, r in enumerate(results) if "icp" in r.decision.missing]
    assert flagged == list(blackout)
    assert ape <= 1.5 * clean_ape


def test_biased_learned_motion_is_dropped_and_fused_error_stays_close(scenario):
    case, learned, icp = scenario
    clean_ape, _ = fused_ape(case, lambda k: [learned[k], icp[k]])
    corrupt = range(300, 350)
    bias = geometry.make_pose(geometry.so3_exp([0, 0, np.radians(0.3)]), [0.15, 0.0, 0.0])

    def motions_at(k):
        m = learned[k]
        if k in corrupt:
            m = Motion(m.T_prev_curr @ bias, m.covariance, "learned")
        return [m, icp[k]]

    ape, results = fused_ape(case, motions_at)
    dropped = [k for k, r in enumerate(results) if "learned" in r.decision.dropped]
    assert len(set(dropped) & set(corrupt)) >= 0.9 * len(corrupt)
    assert len(set(dropped) - set(corrupt)) <= 0.02 * len(results)
    assert ape <= 1.5 * clean_ape
    # Without the cross-check the same corruption hurts much more.
    from a2do_slam.config import CrossCheckConfig as C

    smoother = Smoother(case.calibration, crosscheck=C(enabled=False), initial_T_world_body=case.gt.poses_T_world_body[0])
    run_smoother(case, smoother, motions_at)
    assert metrics.ape_translation(case.gt, smoother.trajectory()).rmse > 1.5 * ape
