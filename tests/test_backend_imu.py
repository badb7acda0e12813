"""IMU preintegration at a lever arm, against the simulator's exact kinematics."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import SmootherConfig
from a2do_slam.types import ImuNoise, ImuSamples
from backend.imu import ImuIntegrator, preintegration_params
from tests.sim_backend import make_case

AT_THE_ORIGIN = geometry.make_pose(np.eye(3), np.zeros(3))


@pytest.fixture(scope="module")
def turning_case():
    return make_case(40.0, seed=3, bias=False, initial_speed_m_s=8.0)


def velocity_error_rms(case, T_body_imu: np.ndarray, noise: ImuNoise | None, window_s: float) -> float:
    """RMS of the velocity the preintegration predicts over 1 s from the true state, against the
    true velocity (m/s)."""
    stamps_ns = np.round(np.arange(0.0, 40.0 + 1e-9, 1.0) * 1e9).astype(np.int64) + 5_000_000  # between samples
    poses = case.drive.poses(stamps_ns).poses_T_world_body
    velocities = case.drive.velocities_world(stamps_ns)
    imu, _, _ = case.drive.imu(100.0, T_body_imu, noise, np.random.default_rng(5))
    zero = gtsam.imuBias.ConstantBias()
    integrator = ImuIntegrator(preintegration_params(ImuNoise(), T_body_imu, SmootherConfig()), zero, window_s)
    integrator.add(imu.between(None, int(stamps_ns[0])))
    errors = []
    for k in range(1, len(stamps_ns)):
        integrator.reset(zero)
        integrator.add(imu.between(int(stamps_ns[k - 1]), int(stamps_ns[k])))
        integrator.close_interval(int(stamps_ns[k]))
        predicted = integrator.pim.predict(gtsam.NavState(gtsam.Pose3(poses[k - 1]), velocities[k - 1]), zero)
        errors.append(predicted.velocity() - velocities[k])
    return float(np.sqrt(np.mean(np.square(errors))))


def test_lever_arm_angular_acceleration_is_taken_out(turning_case):
    T_body_imu = turning_case.calibration.T_body_imu
    assert np.linalg.norm(T_body_imu[:3, 3]) > 1.0
    window_s = SmootherConfig().imu_angular_accel_window_s
    # Noiseless samples: at the body origin the preintegration is exact up to integration error
    # (the last sample held to a stamp between samples); at the lever arm, alpha x r left in
    # costs about ten times that (measured 8.8 against 0.73 mm/s), taken out about nothing (0.78).
    at_origin = velocity_error_rms(turning_case, AT_THE_ORIGIN, None, window_s)
    left_in = velocity_error_rms(turning_case, T_body_imu, None, 0.0)
    taken_out = velocity_error_rms(turning_case, T_body_imu, None, window_s)
    assert at_origin < 1e-3
    assert left_in > 5 * at_origin
    assert taken_out < 1.5 * at_origin
    # With the IMU's noise, alpha from the windowed gyro does not pile its noise up (measured
    # 1.14 times the error at the origin; from consecutive samples alone, 1.7 times).
    noisy_at_origin = velocity_error_rms(turning_case, AT_THE_ORIGIN, ImuNoise(), window_s)
    assert velocity_error_rms(turning_case, T_body_imu, ImuNoise(), window_s) < 1.25 * noisy_at_origin
    assert velocity_error_rms(turning_case, T_body_imu, ImuNoise(), 0.005) > 1.25 * noisy_at_origin


def test_the_held_rule_integrates_rates_that_are_their_intervals_means_exactly():
    """A yaw rate ramping at 0.5 rad/s^2, sampled at 10 Hz as KITTI's OXTS records it (each
    record the mean rate over the interval that ends at it): holding each sample over the interval
    before it gives the turn to rounding; the midpoint rule lags it by half a step."""
    from a2do_slam.types import ImuSamples

    alpha, dt_s = 0.5, 0.1
    stamps_ns = np.arange(0, 21, dtype=np.int64) * 100_000_000
    t_s = stamps_ns * 1e-9
    rates = np.zeros((len(t_s), 3))
    rates[:, 2] = alpha * (t_s - dt_s / 2)  # the mean of alpha t over (t - dt, t]
    imu = ImuSamples(stamps_ns, rates, np.tile([0.0, 0.0, 9.81], (len(t_s), 1)))
    exact_rad = alpha * t_s[-1] ** 2 / 2  # the turn from the first sample's stamp (0) to the last's
    turns = {}
    for rule in ("held", "midpoint"):
        integrator = ImuIntegrator(preintegration_params(ImuNoise(), AT_THE_ORIGIN, SmootherConfig()), gtsam.imuBias.ConstantBias(), 0.0, rule)
        integrator.add(imu)
        turns[rule] = float(gtsam.Rot3.Logmap(integrator.pim.deltaRij())[2])
    assert turns["held"] == pytest.approx(exact_rad, abs=1e-9)
    assert turns["midpoint"] == pytest.approx(exact_rad - alpha * dt_s * t_s[-1] / 2, abs=1e-9)  # half a step late, at every step
    with pytest.raises(ValueError, match="midpoint or held"):
        ImuIntegrator(preintegration_params(ImuNoise(), AT_THE_ORIGIN, SmootherConfig()), gtsam.imuBias.ConstantBias(), 0.0, "trapezoid")


def _intervals_broken(sample_stamps_ms, keyframe_stamps_ms) -> list[bool]:
    """For each keyframe after the first: whether the integrator found its interval broken by a gap
    (close_interval 0 s), fed the samples up to it."""
    return [dt_s == 0.0 for dt_s in _interval_lengths_s(sample_stamps_ms, keyframe_stamps_ms)]


def _interval_lengths_s(sample_stamps_ms, keyframe_stamps_ms) -> list[float]:
    """For each keyframe after the first: close_interval's length, fed the samples up to it."""
    integrator = ImuIntegrator(preintegration_params(ImuNoise(), AT_THE_ORIGIN, SmootherConfig()), gtsam.imuBias.ConstantBias(), 0.0, "held")
    samples_ns = np.asarray(sample_stamps_ms, np.int64) * 1_000_000
    out = []
    for k, stamp_ns in enumerate(np.asarray(keyframe_stamps_ms, np.int64) * 1_000_000):
        inside = samples_ns[(samples_ns <= stamp_ns) & (samples_ns > (keyframe_stamps_ms[k - 1] * 1_000_000 if k else -1))]
        n = len(inside)
        integrator.add(ImuSamples(inside, np.tile([0.0, 0.0, 0.1], (n, 1)), np.tile([0.0, 0.0, 9.81], (n, 1))))
        dt_s = integrator.close_interval(int(stamp_ns))
        if k:
            out.append(dt_s)
        integrator.reset(gtsam.imuBias.ConstantBias())
    return out


def test_the_integrator_holds_no_sample_across_a_gap():
    """A gap: samples more than 5 times the usual interval apart, a keyframe as far past the last
    sample, or in a stream sampled at the keyframes a keyframe without its own sample and half its
    interval or more unmeasured (KITTI's synced OXTS, a record a frame); a sample or two missing is
    held across, as before."""
    keyframes_ms = np.arange(0, 2001, 100)
    # 100 Hz, keyframes 5 ms between samples: 30 ms missing is held across, 60 ms is a gap (in the
    # interval it ends in), and a stream that stops is one from the keyframe 50 ms past its last.
    samples_ms = np.arange(5, 2000, 10)
    holed = samples_ms[~((samples_ms > 300) & (samples_ms < 330)) & ~((samples_ms > 700) & (samples_ms < 760)) & (samples_ms < 1500)]
    broken = _intervals_broken(holed, keyframes_ms)
    assert [k + 1 for k, b in enumerate(broken) if b] == [8] + list(range(16, 21))
    # Sampled at the keyframes: at 100 Hz a sample missing on a keyframe's stamp is held over its
    # 10 ms; at 10 Hz (one record a keyframe) the keyframe without its record has nothing measured,
    # and the next one's record is taken over its own interval alone.
    samples_ms = np.arange(0, 2001, 10)
    assert not any(_intervals_broken(samples_ms[samples_ms != 1200], keyframes_ms))
    records_ms = keyframes_ms[keyframes_ms != 1200]
    assert [k + 1 for k, b in enumerate(_intervals_broken(records_ms, keyframes_ms)) if b] == [12]
    assert _interval_lengths_s(records_ms, keyframes_ms)[12] == pytest.approx(0.1)
