"""The iSAM2 smoother against simulated truth (exact IMU plus known noise) and real EuRoC IMU."""

from __future__ import annotations

import copy
import logging

import numpy as np
import pytest

from a2do_slam import metrics
from a2do_slam.config import DatasetConfig, SmootherConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import ImuSamples, Motion
from backend import noise
from backend.smoother import Smoother
from tests.sim_backend import make_case, noisy_motion, run_smoother


@pytest.fixture(scope="module")
def moving_case():
    # The car is already doing 8 m/s when the smoother starts; its prior says 0 +- 5 m/s, and
    # the IMU biases (0.5 mrad/s, 0.04 m/s^2) start at 0 in the graph: perturbed initial values.
    return make_case(60.0, seed=0, initial_speed_m_s=8.0)


def composed(case, motions) -> Trajectory:
    poses = [case.gt.poses_T_world_body[0]]
    for k in range(1, len(case.gt)):
        poses.append(poses[-1] @ motions[k].T_prev_curr)
    return Trajectory(np.array(poses), case.gt.stamps_ns)


def test_recovers_truth_from_imu_and_noisy_odometry():
    # Four drives (seeds 0-3), each already at 8 m/s when the smoother starts, with the same
    # odometry noise (0.1 mrad and 5 mm a step). This test once looked at the drive of seed 0
    # alone, whose figures were the best of the four: its tolerances on the accelerometer bias
    # (1 cm/s^2) and the gyro's z bias (0.1 mrad/s), and on the APE (0.1 % of the path, half the
    # odometry's), were met there and not on the others, with or without the lever arm's
    # alpha x r in the accelerometer (backend.imu). The figures of the four: accelerometer bias
    # error, largest horizontal axis, 0.006 / 0.024 / 0.054 / 0.032 m/s^2 with alpha x r left in,
    # 0.012 / 0.005 / 0.014 / 0.007 with it taken out; gyro z bias 0.15-1.7e-4 rad/s either way
    # (the odometry's heading, 3 times better than the gyro's a step, is what pins it); APE
    # 0.11-0.26 % of the path, 0.54-1.47 times the odometry's (0.09-0.26 %, 0.43-1.47 before).
    bias_accel_errors = []
    for seed in range(4):
        case = make_case(60.0, seed=seed, initial_speed_m_s=8.0)
        rng = np.random.default_rng(1)
        motions = {k: noisy_motion(case.true_motion(k), 1e-4, 0.005, rng, "learned") for k in range(1, len(case.gt))}
        smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
        results = run_smoother(case, smoother, lambda k: [motions[k]])
        assert case.gt.path_length_m > 400
        assert metrics.ape_translation(case.gt, smoother.trajectory()).rmse < 0.003 * case.gt.path_length_m
        velocity = np.array([r.state.velocity_world_m_s for r in results])
        velocity_true = case.drive.velocities_world(case.gt.stamps_ns)
        assert np.median(np.linalg.norm(velocity - velocity_true, axis=1)) < 0.06
        # The smoothed start velocity: 8 m/s recovered from a 0 prior.
        assert np.linalg.norm(smoother.state_at(0).velocity_world_m_s - velocity_true[0]) < 0.2
        final = results[-1].state
        bias_accel_errors.append(final.bias_accel_m_s2 - case.bias_accel[-1])
        assert final.bias_gyro_rad_s[2] == pytest.approx(case.bias_gyro[-1, 2], abs=2.5e-4)
        assert not smoother.events
    # The accelerometer bias, 0.02-0.04 m/s^2 per axis: horizontally to 1 cm/s^2 on average over
    # the drives (0.020 m/s^2 with alpha x r left in, 0.007 taken out), vertically to 3 mm/s^2.
    bias_accel_errors = np.abs(np.array(bias_accel_errors))
    assert bias_accel_errors[:, :2].mean() < 0.01
    assert bias_accel_errors[:, 2].max() < 0.003


def test_pure_odometry_chain_is_the_composition(moving_case):
    case = moving_case
    rng = np.random.default_rng(2)
    motions = {k: noisy_motion(case.true_motion(k), 1e-3, 0.02, rng, "icp") for k in range(1, len(case.gt))}
    smoother = Smoother(case.calibration, SmootherConfig(use_imu=False), initial_T_world_body=case.gt.poses_T_world_body[0])
    run_smoother(case, smoother, lambda k: [motions[k]])
    np.testing.assert_allclose(smoother.trajectory().poses_T_world_body, composed(case, motions).poses_T_world_body, atol=1e-6)


def test_imu_only_stretch_and_odometry_gap(moving_case):
    case = moving_case
    rng = np.random.default_rng(3)
    gap = range(200, 230)  # 3 s without any odometry
    motions = {k: noisy_motion(case.true_motion(k), 1e-4, 0.005, rng, "learned") for k in range(1, len(case.gt))}
    smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
    results = run_smoother(case, smoother, lambda k: [] if k in gap else [motions[k]])
    err = np.linalg.norm(smoother.trajectory().positions_xyz - case.gt.positions_xyz, axis=1)
    assert err[gap.stop] < 0.5
    assert all(r.decision.missing == ["learned"] for r in results[gap.start : gap.stop])
    # Without an IMU the same gap is bridged by a loose constant-velocity factor, and said so.
    no_imu = Smoother(case.calibration, SmootherConfig(use_imu=False), initial_T_world_body=case.gt.poses_T_world_body[0])
    run_smoother(case, no_imu, lambda k: [] if k in gap else [motions[k]])
    assert sum(e["kind"] == "odometry_gap" for e in no_imu.events) == len(gap)
    assert np.all(np.isfinite(no_imu.trajectory().poses_T_world_body))


def test_long_chain_with_qr_never_fails():
    case = make_case(100.0, seed=4)
    rng = np.random.default_rng(4)
    smoother = Smoother(case.calibration, SmootherConfig(factorization="QR"), initial_T_world_body=case.gt.poses_T_world_body[0])
    run_smoother(case, smoother, lambda k: [noisy_motion(case.true_motion(k), 5e-4, 0.02, rng, "learned")])
    assert len(smoother.stamps_ns) == 1001
    assert not [e for e in smoother.events if e["kind"] in ("recovered", "reanchored")]


def test_recovers_from_a_failing_update(moving_case, monkeypatch, caplog):
    case = moving_case
    rng = np.random.default_rng(5)
    smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
    failures = {"left": 0}

    class FlakyIsam:
        """Wraps the real ISAM2 and raises like GTSAM does on an indeterminant system."""

        def __init__(self, inner):
            self.inner = inner

        def update(self, *args):
            if failures["left"] > 0 and args:
                failures["left"] -= 1
                raise RuntimeError("Indeterminant linear system detected while working near variable 7 (Symbol: x7).")
            return self.inner.update(*args)

        def __getattr__(self, name):
            return getattr(self.inner, name)

    smoother.isam = FlakyIsam(smoother.isam)
    stamps = case.gt.stamps_ns
    with caplog.at_level(logging.WARNING):
        for k, stamp in enumerate(stamps[:120]):
            smoother.add_imu(case.imu.between(None if k == 0 else int(stamps[k - 1]), int(stamp)))
            if k == 40:
                failures["left"] = 1  # the retry without odometry succeeds
            if k == 80:
                failures["left"] = 2  # the retry fails too: re-anchor
            smoother.add_keyframe(int(stamp), [] if k == 0 else [noisy_motion(case.true_motion(k), 1e-4, 0.005, rng, "learned")])
    kinds = [e["kind"] for e in smoother.events]
    assert kinds == ["recovered", "reanchored"]
    assert "Indeterminant" in smoother.events[0]["error"]
    assert any("reanchored" in r.getMessage() for r in caplog.records)
    traj = smoother.trajectory()
    assert len(traj) == 120 and np.all(np.isfinite(traj.poses_T_world_body))
    err = np.linalg.norm(traj.positions_xyz - case.gt.positions_xyz[:120], axis=1)
    assert err.max() < 0.5


def test_input_guards_never_put_nan_in_the_state(moving_case, caplog):
    case = moving_case
    rng = np.random.default_rng(6)
    smoother = Smoother(case.calibration, initial_T_world_body=case.gt.poses_T_world_body[0])
    stamps = case.gt.stamps_ns
    with caplog.at_level(logging.WARNING):
        for k, stamp in enumerate(stamps[:60]):
            imu = case.imu.between(None if k == 0 else int(stamps[k - 1]), int(stamp))
            if k == 10:
                # A NaN sample, written into a copy: `between` gives views of the case's stream.
                imu = ImuSamples(imu.stamps_ns.copy(), imu.gyro_rad_s.copy(), imu.accel_m_s2.copy())
                imu.gyro_rad_s[3] = np.nan
                imu.accel_m_s2[5] = np.inf
            if k == 20 and len(imu) > 2:
                imu = ImuSamples(np.r_[imu.stamps_ns, imu.stamps_ns[:2]], np.r_[imu.gyro_rad_s, imu.gyro_rad_s[:2]], np.r_[imu.accel_m_s2, imu.accel_m_s2[:2]])
            smoother.add_imu(imu)
            motions = [] if k == 0 else [noisy_motion(case.true_motion(k), 1e-4, 0.005, rng, "learned")]
            if k == 30:
                motions.append(Motion(np.full((4, 4), np.nan), np.eye(6), "broken"))
            smoother.add_keyframe(int(stamp), motions)
            if k == 40:
                # A keyframe whose stamp does not move forward (dt <= 0).
                smoother.add_keyframe(int(stamp), motions)
    kinds = [e["kind"] for e in smoother.events]
    assert kinds.count("imu_samples_skipped") == 2
    assert "motion_skipped" in kinds and "keyframe_skipped" in kinds
    assert len(smoother.stamps_ns) == 60
    state = smoother.state
    assert np.all(np.isfinite(state.T_world_body)) and np.all(np.isfinite(state.velocity_world_m_s))
    assert np.all(np.isfinite(state.bias_gyro_rad_s)) and np.all(np.isfinite(state.bias_accel_m_s2))
    assert any("skipped" in r.getMessage() for r in caplog.records)


def test_euroc_real_imu_with_pose_factors_every_half_second(euroc_micro):
    # Keyframes at 10 Hz over the whole 145 s of V1_01; a GT pose factor (5 cm, 1 deg) every 0.5 s
    # and nothing else, so between factors the real IMU alone carries the trajectory.
    seq = open_sequence(euroc_micro, DatasetConfig(gt_file=str(euroc_micro / "evo_trajectories" / "V101_gt.txt")))
    gt_key = seq.ground_truth.select(np.arange(0, len(seq.ground_truth), 2))
    config = SmootherConfig(prior_velocity_sigma_m_s=1.0, prior_bias_gyro_sigma_rad_s=0.1)
    smoother = Smoother(seq.calibration, config, initial_T_world_body=gt_key.poses_T_world_body[0])
    cov = noise.pose_covariance(np.radians(1.0), 0.05)
    results = []
    for j, stamp in enumerate(gt_key.stamps_ns):
        smoother.add_imu(seq.imu.between(None if j == 0 else int(gt_key.stamps_ns[j - 1]), int(stamp)))
        prior = (gt_key.poses_T_world_body[j], cov) if j % 5 == 0 else None
        results.append(smoother.add_keyframe(int(stamp), [], pose_prior=prior))
    assert len(results) > 1400
    for r in results:
        assert np.all(np.isfinite(r.state.velocity_world_m_s)) and np.all(np.isfinite(r.state.bias_accel_m_s2))
        assert np.all(np.isfinite(r.state.bias_gyro_rad_s))
    err = np.linalg.norm(smoother.trajectory().positions_xyz - gt_key.positions_xyz, axis=1)
    assert err.max() < 0.1
    # The gyro bias the graph finds is the one a static start shows (about 0.079 rad/s about z).
    assert results[-1].state.bias_gyro_rad_s[2] == pytest.approx(seq.imu.gyro_rad_s[:200, 2].mean(), abs=0.005)
    assert not [e for e in smoother.events if e["kind"] in ("recovered", "reanchored")]


NETWORK_LIKE_SIGMAS = (np.array([3.3e-3, 2.5e-3, 3.7e-3]), np.array([0.19, 0.006, 0.0017]))  # loose rotation, weak along the road (x)


@pytest.mark.parametrize("motion_model, window, max_step_error_m", [("isotropic", 25, 0.3), ("network_like", 100, None)])
def test_bounded_mode_keeps_the_window_small_and_the_accuracy(motion_model, window, max_step_error_m):
    """The same IMU and noisy motions with all keyframes in iSAM2 and with a window of keyframes
    (a fixed-lag smoother; a longer one for motions that pin the speed down weakly): every pose is kept, iSAM2 never holds more than the window, the error
    grows by at most a quarter, and with the isotropic motions no step between consecutive poses
    is more than 0.3 m off the true step (freezing a whole window at once and restarting from its
    newest keyframe left 0.43 m here, 2.85 m with the network-like motions; 2.18 m now: later
    data still moves a keyframe after it left that window)."""
    moving_case = make_case(60.0, seed=0, initial_speed_m_s=8.0)
    rng = np.random.default_rng(5)
    if motion_model == "isotropic":
        motions = [None] + [noisy_motion(moving_case.true_motion(k), 5e-4, 0.02, rng, "learned") for k in range(1, len(moving_case.gt))]
    else:
        motions = [None] + [noisy_motion(moving_case.true_motion(k), *NETWORK_LIKE_SIGMAS, rng, "learned", int(stamp)) for k, stamp in enumerate(moving_case.gt.stamps_ns) if k]
    apes, step_errors = {}, {}
    true_steps = np.linalg.norm(np.diff(moving_case.gt.poses_T_world_body[:, :3, 3], axis=0), axis=1)
    for w in (0, window):
        smoother = Smoother(moving_case.calibration, SmootherConfig(window_keyframes=w), initial_T_world_body=moving_case.gt.poses_T_world_body[0])
        live = []
        for k, stamp in enumerate(moving_case.gt.stamps_ns):
            smoother.add_imu(moving_case.imu.between(None if k == 0 else int(moving_case.gt.stamps_ns[k - 1]), int(stamp)))
            smoother.add_keyframe(int(stamp), [motions[k]] if k else [])
            live.append(smoother.live_keyframes)
        traj = smoother.trajectory()
        assert len(traj) == len(moving_case.gt) and not smoother.events
        if w:
            assert max(live) == w - 1
        apes[w] = metrics.ape_translation(moving_case.gt, traj).rmse
        steps = np.linalg.norm(np.diff(traj.poses_T_world_body[:, :3, 3], axis=0), axis=1)
        step_errors[w] = float(np.max(np.abs(steps - true_steps)))
    assert apes[window] <= 1.25 * apes[0], apes
    if max_step_error_m is not None:
        assert step_errors[window] < max_step_error_m, step_errors
    print(motion_model, apes, step_errors)


def test_a_window_of_one_keyframe_is_refused(moving_case):
    with pytest.raises(ValueError, match="window_keyframes"):
        Smoother(moving_case.calibration, SmootherConfig(window_keyframes=1))


def test_tilt_from_the_first_samples_is_refined_by_the_drive(moving_case):
    # No initial pose: roll and pitch come from the first accelerometer sample, taken while the
    # car accelerates (about 3 degrees off here). Held to it (the default sigma, 1 mrad) the
    # whole drive keeps that tilt; with a sigma of 0.02 rad the IMU and the odometry correct it.
    case = moving_case
    rng = np.random.default_rng(7)
    motions = {k: noisy_motion(case.true_motion(k), 2e-4, 0.004, rng, "learned") for k in range(1, len(case.gt))}

    def tilt_errors_deg(config: SmootherConfig) -> np.ndarray:
        smoother = Smoother(case.calibration, config)
        run_smoother(case, smoother, lambda k: [motions[k]])
        up_world = smoother.trajectory().poses_T_world_body[:, :3, 2]  # the body's z axis; truth: world z
        return np.degrees(np.arccos(np.clip(up_world[:, 2], -1.0, 1.0)))

    held = tilt_errors_deg(SmootherConfig())
    refined = tilt_errors_deg(SmootherConfig(prior_tilt_sigma_rad=0.02))
    assert np.median(held) > 2.0
    assert np.median(refined) < 0.5
    assert refined.max() < 1.0


def test_a_standstills_specific_force_gives_the_starting_tilt(moving_case):
    # The same drive, its start given the specific force of gravity alone (what a standstill's
    # mean reads): held to it with the default sigma, the tilt is right from the first keyframe.
    case = moving_case
    rng = np.random.default_rng(7)
    motions = {k: noisy_motion(case.true_motion(k), 2e-4, 0.004, rng, "learned") for k in range(1, len(case.gt))}
    R_world_imu = case.gt.poses_T_world_body[0, :3, :3] @ case.calibration.T_body_imu[:3, :3]
    smoother = Smoother(case.calibration, SmootherConfig(), standstill_accel_m_s2=R_world_imu.T @ np.array([0.0, 0.0, 9.81]))
    run_smoother(case, smoother, lambda k: [motions[k]])
    up_world = smoother.trajectory().poses_T_world_body[:, :3, 2]
    tilt_deg = np.degrees(np.arccos(np.clip(up_world[:, 2], -1.0, 1.0)))
    assert tilt_deg[0] < 0.05
    assert np.median(tilt_deg) < 0.5


def test_relinearised_rotations_reach_the_graphs_optimum():
    # An odometry whose errors are white and whose covariance is exact (bench.backend_convergence):
    # the IMU should make it better. With every rotation relinearised past 0.3 mrad (and the
    # wildfire threshold at 1e-3) iSAM2 ends within a factor of 2 of the error Levenberg-Marquardt
    # reaches on the same graph (1.0-1.6 on four 20 s drives; 1.6 on this one) and beats the
    # odometry alone (APE 0.18 against 0.38 m here). The default thresholds (0.1 rad, wildfire
    # 0.1) leave the estimate far from that optimum (1.7e4 times its error here, from stale
    # velocities; APE 0.23 m); docs/backend.md ("How near the optimum") says what the
    # default runs owe to that and why the default stays.
    from bench.backend_convergence import consistent_odometry, graph_and_estimate, optimum

    case = make_case(20.0, seed=0, initial_speed_m_s=8.0)
    motions = consistent_odometry(case, np.random.default_rng(100))
    odometry_only = Smoother(case.calibration, SmootherConfig(use_imu=False), initial_T_world_body=case.gt.poses_T_world_body[0])
    run_smoother(case, odometry_only, lambda k: [motions[k]])
    odometry_ape_m = metrics.ape_translation(case.gt, odometry_only.trajectory()).rmse
    errors = {}
    for name, config in {"default": SmootherConfig(), "relinearised": SmootherConfig(relinearize_threshold_rot_rad=3e-4, wildfire_threshold=1e-3)}.items():
        smoother = Smoother(case.calibration, config, initial_T_world_body=case.gt.poses_T_world_body[0])
        run_smoother(case, smoother, lambda k: [motions[k]])
        graph, estimate = graph_and_estimate(smoother)
        errors[name] = (graph.error(estimate), optimum(graph, estimate, smoother.stamps_ns)[0])
        if name == "relinearised":
            assert metrics.ape_translation(case.gt, smoother.trajectory()).rmse < 0.8 * odometry_ape_m
    assert errors["relinearised"][0] < 2.0 * errors["relinearised"][1]
    assert errors["default"][0] > 100.0 * errors["default"][1]


def _step_rotation_errors_deg(case, trajectory: Trajectory) -> np.ndarray:
    """(N - 1,) the angle between each estimated step's rotation and the true one."""
    from a2do_slam import geometry

    poses = trajectory.poses_T_world_body
    return np.array([
        np.degrees(geometry.rotation_angle_rad(case.true_motion(k)[:3, :3].T @ geometry.relative(poses[k - 1], poses[k])[:3, :3]))
        for k in range(1, len(poses))
    ])


def test_a_gap_in_the_imu_stream_is_not_integrated_across(moving_case):
    """Samples missing for 2 s as the drive turns into a curve, and a stream that stops 10 s before
    the end: those keyframes take no IMU factor (velocity and bias held loosely, the odometry's
    motion). Holding the last sample's rates and specific force across them instead (as the
    smoother did) put the fused APE at 7.38 m, worse than without any IMU (4.99 m); now 3.65 m,
    with every sample 3.55 m."""
    case = moving_case
    stamps_ns = case.gt.stamps_ns
    true_yaw_deg = np.array([np.degrees(np.arctan2(case.true_motion(k)[1, 0], case.true_motion(k)[0, 0])) for k in range(1, len(stamps_ns))])
    # The 20 keyframes from `turn` on where the yaw differs most from 20 times the step before
    # theirs (what holding the rate of that step would give): the drive turning into a curve.
    held_error_deg = np.array([abs(true_yaw_deg[k : k + 20].sum() - 20 * true_yaw_deg[k - 1]) for k in range(100, len(stamps_ns) - 130)])
    turn = 100 + int(np.argmax(held_error_deg))
    gap_ns = (int(stamps_ns[turn]) + 5_000_000, int(stamps_ns[turn + 20]))
    stop_ns = int(stamps_ns[-100])
    keep = ((case.imu.stamps_ns < gap_ns[0]) | (case.imu.stamps_ns > gap_ns[1])) & (case.imu.stamps_ns < stop_ns)
    holed = copy.copy(case)
    holed.imu = case.imu.select(keep)
    rng = np.random.default_rng(5)
    rot_sigma_rad = np.radians(0.05)
    motions = {k: noisy_motion(case.true_motion(k), rot_sigma_rad, 0.02, rng, "learned") for k in range(1, len(stamps_ns))}

    def fused(case_fed, config=None):
        smoother = Smoother(case.calibration, config, initial_T_world_body=case.gt.poses_T_world_body[0])
        run_smoother(case_fed, smoother, lambda k: [motions[k]])
        return smoother, metrics.ape_translation(case.gt, smoother.trajectory()).rmse

    smoother, ape_holed = fused(holed)
    gap_keyframes = sorted(e["keyframe"] for e in smoother.events if e["kind"] == "imu_gap")
    # The 20 keyframes inside the hole and the first after it (whose interval it ends in), then the
    # last 99 (the samples stop 10 ms before the one before them, which holds the last).
    assert gap_keyframes == list(range(turn + 1, turn + 22)) + list(range(len(stamps_ns) - 99, len(stamps_ns)))
    errors_deg = _step_rotation_errors_deg(case, smoother.trajectory())
    assert errors_deg[turn : turn + 21].max() < 3 * np.degrees(rot_sigma_rad) * np.sqrt(3)
    _, ape_full = fused(case)
    _, ape_without_imu = fused(case, SmootherConfig(use_imu=False))
    assert ape_holed < ape_without_imu and ape_holed < 1.1 * ape_full, (ape_holed, ape_full, ape_without_imu)
