"""Loop closure on simulated drives with the truth: a revisit is found and bends a drifting
trajectory back; look-alike places elsewhere in the town are all rejected."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import LoopClosureConfig, SmootherConfig
from a2do_slam.metrics import ape_translation
from a2do_slam.simulation.drive import Drive, SpeedProfile
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.town import waypoints_through
from a2do_slam.simulation.writer import build_world
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Calibration
from backend.loop_closure import LoopDetector, scan_context, sc_distance
from backend.smoother import Smoother

KEYFRAME_HZ = 2.0


def keyframe_scans(nodes, duration_s, seed=0):
    """LiDAR scans at 2 Hz along a walk over the intersections of Town01 (downtown)."""
    world = build_world(SCENARIOS["Town01_static_clear_noon"], 2, seed)
    waypoints = waypoints_through(world.town, nodes)
    speed = SpeedProfile.random(duration_s, np.random.default_rng(seed), max_speed_m_s=10.0, v0_m_s=8.0)
    world.drive = Drive(waypoints, speed, duration_s)
    world.stamps_ns = np.round(np.arange(0.0, duration_s, 1.0 / KEYFRAME_HZ) * 1e9).astype(np.int64)
    gt = world.T_world_lidar(world.stamps_ns)
    rng = np.random.default_rng(seed)
    scans = [world.render_frame(i, rng, camera=False)["points"] for i in range(len(world.stamps_ns))]
    return world.stamps_ns, gt, scans


def run_with_loops(stamps, gt, scans, detector, yaw_bias_rad=0.0015, scale=1.01, window_keyframes=0):
    """Drifting odometry (a yaw bias and a scale error per keyframe) into the smoother, with the
    detector's loops added; returns the final trajectory and the open-loop one."""
    smoother = Smoother(Calibration(), SmootherConfig(use_imu=False, window_keyframes=window_keyframes), initial_T_world_body=gt[0])
    from a2do_slam.types import Motion
    from backend.noise import pose_covariance

    open_loop = [gt[0]]
    poses = []
    for k, stamp in enumerate(stamps):
        motions = []
        if k:
            M = geometry.relative(gt[k - 1], gt[k])
            M_drift = geometry.make_pose(geometry.so3_exp([0, 0, yaw_bias_rad]) @ M[:3, :3], M[:3, 3] * scale)
            motions = [Motion(M_drift, pose_covariance(0.002, 0.05), "odometry", int(stamp))]
            open_loop.append(open_loop[-1] @ M_drift)
        r = smoother.add_keyframe(int(stamp), motions)
        assert smoother.live_keyframes <= (window_keyframes or len(stamps))
        poses.append(r.state.T_world_body)
        for c in detector.add_keyframe(k, int(stamp), scans[k][:, :3], poses):
            if c.accepted:
                assert smoother.add_loop(c.match, c.query, np.array(c.T_match_query), detector.covariance(), *detector.robust)
                poses = list(smoother.trajectory().poses_T_world_body)
    return smoother.trajectory().poses_T_world_body, np.array(open_loop)


@pytest.fixture(scope="module")
def block_twice():
    """Twice around one 90 m block (about 720 m)."""
    loop = [(1, 1), (2, 1), (2, 2), (1, 2), (1, 1)]
    return keyframe_scans(loop + loop[1:], 72.0)


def test_scan_context_recognises_a_rotated_scan():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-40, 40, (20000, 2)), rng.uniform(-1.5, 8, 20000)]
    yaw = np.deg2rad(90.0)
    rotated = geometry.transform_points(geometry.make_pose(geometry.so3_exp([0, 0, -yaw]), np.zeros(3)), pts)
    a = scan_context(pts, 20, 60, 80.0, 2.0)
    b = scan_context(rotated, 20, 60, 80.0, 2.0)
    d, shift = sc_distance(b, a)
    assert d < 0.05
    assert abs((-shift * 6.0) % 360 - 90.0) <= 6.0 or abs((-shift * 6.0) % 360 - 270.0) > 6.0


def test_revisit_closes_the_loop_and_halves_the_error(block_twice):
    stamps, gt, scans = block_twice
    detector = LoopDetector(LoopClosureConfig(enabled=True, keyframe_every=1, min_keyframes_between_loops=4))
    closed, open_loop = run_with_loops(stamps, gt, scans, detector)
    accepted = [c for c in detector.candidates if c.accepted]
    assert len(accepted) >= 2
    for c in accepted:  # every accepted loop is a true revisit
        assert np.linalg.norm(gt[c.query][:3, 3] - gt[c.match][:3, 3]) < 5.0
        T_true = geometry.relative(gt[c.match], gt[c.query])
        assert np.linalg.norm(T_true[:3, 3] - np.array(c.T_match_query)[:3, 3]) < 0.5
    traj_ref = Trajectory(gt, stamps)
    ape_open = ape_translation(traj_ref, Trajectory(open_loop, stamps)).rmse
    ape_closed = ape_translation(traj_ref, Trajectory(closed, stamps)).rmse
    assert ape_open > 3.0
    assert ape_closed <= 0.5 * ape_open, (ape_closed, ape_open)
    print(f"APE open {ape_open:.2f} m, closed {ape_closed:.2f} m, {len(accepted)} loops")


def test_look_alike_places_are_rejected():
    """A drive that never comes back through a grid of similar streets, with the search radius
    widened to 150 m so that other streets and other stretches of the same street become
    candidates: every candidate is another place, and none may be accepted."""
    stamps, gt, scans = keyframe_scans([(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (2, 1), (1, 1), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2)], 95.0, seed=1)
    config = LoopClosureConfig(enabled=True, keyframe_every=1, search_radius_m=150.0, min_separation_s=10.0, min_keyframes_between_loops=1)
    detector = LoopDetector(config)
    run_with_loops(stamps, gt, scans, detector, yaw_bias_rad=0.0, scale=1.0)
    assert len(detector.candidates) > 50
    assert all(np.linalg.norm(gt[c.query][:3, 3] - gt[c.match][:3, 3]) > 10.0 for c in detector.candidates)
    assert not [c for c in detector.candidates if c.accepted]
    # Some look alike enough to reach ICP: the verification, not the descriptor, rejects them.
    assert any(c.inlier_ratio > 0 for c in detector.candidates)
    assert all(c.reason for c in detector.candidates)


def test_bounded_mode_closes_loops_to_keyframes_that_left_the_window(block_twice):
    """With 20 keyframes in iSAM2 the first lap has long been frozen when the second comes
    round: the loops go through the pose graph over every keyframe and still halve the error."""
    stamps, gt, scans = block_twice
    detector = LoopDetector(LoopClosureConfig(enabled=True, keyframe_every=1, min_keyframes_between_loops=4))
    closed, open_loop = run_with_loops(stamps, gt, scans, detector, window_keyframes=20)
    accepted = [c for c in detector.candidates if c.accepted]
    assert len(accepted) >= 2 and all(c.query - c.match > 20 for c in accepted)
    traj_ref = Trajectory(gt, stamps)
    ape_open = ape_translation(traj_ref, Trajectory(open_loop, stamps)).rmse
    ape_closed = ape_translation(traj_ref, Trajectory(closed, stamps)).rmse
    assert len(closed) == len(stamps)
    assert ape_closed <= 0.5 * ape_open, (ape_closed, ape_open)
    print(f"APE open {ape_open:.2f} m, closed {ape_closed:.2f} m, {len(accepted)} loops")


def _verified(query, match, T_match_query, stamp_ns=0):
    from backend.loop_closure import LoopCandidate

    return LoopCandidate(query, match, stamp_ns, 0.1, T_match_query=np.asarray(T_match_query).tolist())


def test_a_loop_waits_for_a_consistent_second_one():
    """Two revisits of a straight street driven twice, the poses estimated with a 4 m offset
    between the passes: loops that agree with each other are accepted together; a loop whose ICP
    slid 3 m along the street, and one to a look-alike 60 m further on, agree with nothing and
    are never accepted."""
    along = lambda x, y=0.0: geometry.make_pose(np.eye(3), [x, y, 0.0])  # noqa: E731
    # Keyframes 0..9: first pass at x = 0, 5, ..., 45; 100..109: second pass over the same x.
    gt = {i: along(5.0 * i) for i in range(10)} | {100 + i: along(5.0 * i, 0.5) for i in range(10)}
    est = dict(gt) | {100 + i: along(5.0 * i + 4.0, 0.5) for i in range(10)}  # drifted second pass
    truth = lambda q, m: geometry.relative(gt[m], gt[q])  # noqa: E731
    detector = LoopDetector(LoopClosureConfig(enabled=True))
    first = detector.confirm(_verified(102, 2, truth(102, 2)), est)
    assert [c.accepted for c in first] == [False] and "waiting" in first[0].reason
    slid = detector.confirm(_verified(103, 3, truth(103, 3) @ along(3.0)), est)
    assert not any(c.accepted for c in slid)
    look_alike = detector.confirm(_verified(104, 4, truth(104, 4) @ along(-60.0)), est)
    assert not any(c.accepted for c in look_alike)
    second = detector.confirm(_verified(105, 5, truth(105, 5)), est)
    assert {(c.query, c.match) for c in second if c.accepted} == {(102, 2), (105, 5)}
    assert all("agree" in c.reason for c in second)
    assert not [c for c in [*slid, *look_alike] if c.accepted]
    # A verified loop left alone for longer than the window is never confirmed by a later one.
    late = detector.confirm(_verified(200, 6, truth(105, 5)), est | {200: est[105]})
    assert not late[0].accepted


def test_one_consistent_loop_suffices_when_configured():
    gt = {0: np.eye(4), 50: geometry.make_pose(np.eye(3), [0.3, 0.0, 0.0])}
    detector = LoopDetector(LoopClosureConfig(enabled=True, min_consistent_loops=1))
    decided = detector.confirm(_verified(50, 0, geometry.relative(gt[0], gt[50])), gt)
    assert decided[0].accepted and decided[0].reason == "accepted"


def test_describes_next_says_which_keyframes_read_their_scan():
    # Every third keyframe is described; describes_next says so before each, and the others
    # need no scan (the run deskews one only for those).
    detector = LoopDetector(LoopClosureConfig(enabled=True, keyframe_every=3))
    rng = np.random.default_rng(0)
    poses = np.array([geometry.make_pose(np.eye(3), [2.0 * k, 0.0, 0.0]) for k in range(10)])
    said = []
    for k in range(10):
        said.append(detector.describes_next())
        detector.add_keyframe(k, k * 100_000_000, rng.uniform(-20, 20, (2000, 3)) if said[-1] else None, poses)
    assert said == [k % 3 == 0 for k in range(10)]
    assert detector._keys == [0, 3, 6, 9]
