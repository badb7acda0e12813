"""The smoother over the whole drives of KITTI 07 and 00 with their real OXTS as the IMU and a
synthetic odometry beside it (each ground-truth step of the Velodyne perturbed by a known noise,
that noise as its covariance; the scans are not here, so no real odometry runs over them): fused
APE (SE(3)-aligned) against the odometry alone, and the keyframes that took no IMU factor (the
records the OXTS check drops: on 00 the first 18 and four stretches of 17-25 mid-drive). Prints JSON.

    .venv/bin/python -m bench.kitti_oxts_fusion [--shared ../shared/data] [--rot-sigma-deg 0.03] [--trans-sigma-m 0.02]
        [--accel-noise 0.01]  (the accelerometer's noise density the smoother takes, m/s^2/sqrt(Hz))
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from a2do_slam import geometry, metrics
from a2do_slam.config import SmootherConfig
from a2do_slam.datasets import oxts
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Calibration, ImuNoise, Motion
from backend import noise
from backend.smoother import Smoother
from bench.kitti_oxts import DRIVES, load_drive


def drive_figures(shared: Path, sequence: str, rot_sigma_rad: float, trans_sigma_m: float, imu_noise: ImuNoise, seed: int = 3) -> dict:
    drive = load_drive(shared, sequence)
    stamps_ns, imu = drive.stamps_ns, drive.imu
    T_w_velo = np.array([np.vstack([T, [0.0, 0.0, 0.0, 1.0]]) @ drive.T_cam0_velo for T in drive.poses_T_w_cam0])
    traj_ref = Trajectory(T_w_velo, stamps_ns)
    rng = np.random.default_rng(seed)
    covariance = noise.pose_covariance(rot_sigma_rad, trans_sigma_m)
    motions = []
    for k in range(1, len(stamps_ns)):
        perturb = geometry.make_pose(geometry.so3_exp(rng.normal(size=3) * rot_sigma_rad), rng.normal(size=3) * trans_sigma_m)
        motions.append(Motion(geometry.relative(T_w_velo[k - 1], T_w_velo[k]) @ perturb, covariance, "odometry", int(stamps_ns[k])))
    # The smoother as a run builds it for an OXTS stream (held samples), levelled by the first samples.
    smoother = Smoother(Calibration(T_body_imu=oxts.DEFAULT_T_VELO_IMU, imu_noise=imu_noise), SmootherConfig(imu_sample_rule="held"))
    for k, stamp in enumerate(stamps_ns):
        smoother.add_imu(imu.between(None if k == 0 else int(stamps_ns[k - 1]), int(stamp)))
        smoother.add_keyframe(int(stamp), [] if k == 0 else [motions[k - 1]])
    poses = [T_w_velo[0]]
    for m in motions:
        poses.append(poses[-1] @ m.T_prev_curr)
    traj_odometry = Trajectory(np.array(poses), stamps_ns)

    def ape(traj_est: Trajectory) -> float:
        return round(metrics.ape_translation(traj_ref, metrics.align_trajectory(traj_ref, traj_est, "se3")[0]).rmse, 3)

    return {
        "frames": len(stamps_ns), "path_length_m": round(traj_ref.path_length_m, 1),
        "ape_fused_m": ape(smoother.trajectory()), "ape_odometry_alone_m": ape(traj_odometry),
        "keyframes_without_imu_factor": sum(e["kind"] == "imu_gap" for e in smoother.events),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=Path, default=Path("../shared/data"))
    parser.add_argument("--rot-sigma-deg", type=float, default=0.03)
    parser.add_argument("--trans-sigma-m", type=float, default=0.02)
    parser.add_argument("--accel-noise", type=float, default=ImuNoise().accel_noise_density_m_s2_sqrt_hz)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    out = {"bench": "kitti_oxts_fusion", "odometry_sigma": {"rot_deg": args.rot_sigma_deg, "trans_m": args.trans_sigma_m}, "accel_noise_m_s2_sqrt_hz": args.accel_noise, "drives": {}}
    for sequence in DRIVES:
        out["drives"][sequence] = drive_figures(args.shared, sequence, np.radians(args.rot_sigma_deg), args.trans_sigma_m, ImuNoise(accel_noise_density_m_s2_sqrt_hz=args.accel_noise))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
