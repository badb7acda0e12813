"""Helpers for backend tests: a simulated drive with exact truth, noisy IMU and noisy motions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from a2do_slam import geometry
from a2do_slam.simulation.drive import Drive, SpeedProfile, default_T_body_imu, straight_then_turns
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Calibration, ImuNoise, ImuSamples, Motion
from backend import noise


@dataclass
class SimCase:
    drive: Drive
    gt: Trajectory
    imu: ImuSamples
    calibration: Calibration
    bias_gyro: np.ndarray
    bias_accel: np.ndarray

    def true_motion(self, k: int) -> np.ndarray:
        return geometry.relative(self.gt.poses_T_world_body[k - 1], self.gt.poses_T_world_body[k])


def make_case(
    duration_s: float = 60.0, seed: int = 0, frame_rate_hz: float = 10.0, imu_rate_hz: float = 100.0,
    bias: bool = True, initial_speed_m_s: float = 0.0,
) -> SimCase:
    rng = np.random.default_rng(seed)
    speed = SpeedProfile.random(duration_s, rng, v0_m_s=initial_speed_m_s)
    waypoints = straight_then_turns(speed.evaluate(np.array([duration_s]))[0][0] * 1.3 + 200.0, seed)
    drive = Drive(waypoints, speed, duration_s)
    stamps_ns = np.round(np.arange(0.0, duration_s + 1e-9, 1.0 / frame_rate_hz) * 1e9).astype(np.int64)
    T_body_imu = default_T_body_imu()
    imu_noise = ImuNoise()
    imu, bg, ba = drive.imu(
        imu_rate_hz, T_body_imu, imu_noise, rng,
        initial_bias_gyro_rad_s=np.array([2e-4, -3e-4, 5e-4]) if bias else None,
        initial_bias_accel_m_s2=np.array([0.03, -0.02, 0.04]) if bias else None,
    )
    return SimCase(drive, drive.poses(stamps_ns), imu, Calibration(T_body_imu=T_body_imu, imu_noise=imu_noise), bg, ba)


def noisy_motion(T_true: np.ndarray, rot_sigma_rad: float, trans_sigma_m: float, rng, source: str, stamp_ns: int = 0) -> Motion:
    perturb = geometry.make_pose(geometry.so3_exp(rng.normal(size=3) * rot_sigma_rad), rng.normal(size=3) * trans_sigma_m)
    return Motion(T_true @ perturb, noise.pose_covariance(rot_sigma_rad, trans_sigma_m), source, stamp_ns)


def run_smoother(case: SimCase, smoother, motions_at) -> list:
    """Feed the case's IMU and the motions `motions_at(k)` keyframe by keyframe; returns results."""
    results = []
    stamps = case.gt.stamps_ns
    for k, stamp in enumerate(stamps):
        smoother.add_imu(case.imu.between(None if k == 0 else int(stamps[k - 1]), int(stamp)))
        results.append(smoother.add_keyframe(int(stamp), motions_at(k) if k > 0 else []))
    return results
