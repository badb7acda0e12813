"""The KITTI OXTS's gyro and accelerometer against the ground truth over the whole drives of KITTI
00 and 07 (their odometry poses and raw OXTS in ../shared/data; no scans needed), for the two
rules an integrator can take a sample by: held (each sample over the interval before it, as a
record is that interval's mean: the learned step's, and the smoother's for an OXTS stream,
smoother.imu_sample_rule) and midpoint (the mean of each two consecutive samples, right for
instantaneous rates: at the OXTS's 10 Hz, the mean of a step's two records). Samples as a run
takes them: the records the reader drops (the gyro against the attitude) left out, and every
window touching one.

- gyro: its rotation of a step, per axis of the Velodyne (the body), the 68.27 % and 95.45 %
  quantiles of its error and the share inside the shipped model's sigma for a gyro's step
  (gyro_rotation_sigma_rad, fitted on the simulated gyro); and the gyro's noise density that the
  held rule shows against the OXTS's own attitude, record to record.
- accelerometer: the change of velocity over windows of 1, 5 and 10 steps, the specific force
  turned into the world by the ground truth's attitude with gravity added, against the ground
  truth's velocity at the IMU (central differences of where the IMU is, so the lever arm's turn is
  in it): per Velodyne axis at the window's start, the 68.27 % and 95.45 % quantiles of the error
  (gravity, unknown in the ground truth's world, fitted per rule as the median error per second).

Prints JSON.

    .venv/bin/python -m bench.kitti_oxts [--shared ../shared/data] [--model frontend/models/a2do_compact_lvio.pt]
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.datasets import oxts
from a2do_slam.datasets.kitti import read_kitti_calib
from a2do_slam.trajectory_io import read_kitti_times
from a2do_slam.types import ImuSamples
from frontend.imu_prior import gyro_rotation_prior

DRIVES = {"00": "2011_10_03_drive_0027_oxts", "07": "2011_09_30_drive_0027_oxts"}
QUANTILES = {"q68_deg": 0.6827, "q95_deg": 0.9545}
# Accelerometer: windows of this many steps.
VELOCITY_WINDOWS_STEPS = (1, 5, 10)


def _summary(errors_rad: np.ndarray, sigma_rad: np.ndarray) -> dict:
    """errors_rad (M, 3) per body axis; sigma_rad (3,)."""
    magnitude = np.abs(errors_rad)
    out = {name: np.degrees(np.quantile(magnitude, q, axis=0)).round(4).tolist() for name, q in QUANTILES.items()}
    out["inside_1_sigma"] = (magnitude <= sigma_rad).mean(axis=0).round(3).tolist()
    out["inside_2_sigma"] = (magnitude <= 2 * sigma_rad).mean(axis=0).round(3).tolist()
    return out


@dataclass
class KittiDrive:
    """A whole KITTI drive as the snippets in ../shared/data give it: no scans, the ground truth
    and the OXTS records (read_oxts's, `imu` stamped and with the dropped records left out as a
    run takes them)."""

    T_cam0_velo: np.ndarray  # (4, 4)
    stamps_ns: np.ndarray  # (N,) the frames' times (times.txt)
    poses_T_w_cam0: np.ndarray  # (N, 3, 4) the odometry ground truth
    oxts_dir: Path
    imu_raw: ImuSamples
    records: np.ndarray
    dropped: np.ndarray
    imu: ImuSamples


def load_drive(shared: Path, sequence: str) -> KittiDrive:
    root = shared / f"kitti_odometry_seq{sequence}_first10" / "sequences" / sequence
    T_cam0_velo = np.eye(4)
    T_cam0_velo[:3, :4] = read_kitti_calib(root / "calib_with_Tr.txt")["Tr"].reshape(3, 4)
    stamps_ns = read_kitti_times(root / "times.txt")
    poses_T_w_cam0 = np.loadtxt(shared / "kitti_odometry_poses" / "poses" / f"{sequence}.txt").reshape(-1, 3, 4)
    if len(stamps_ns) != len(poses_T_w_cam0):
        raise ValueError(f"KITTI {sequence}: {len(stamps_ns)} times for {len(poses_T_w_cam0)} poses")
    oxts_dir = shared / "kitti_raw_oxts" / DRIVES[sequence]
    imu_raw, records, dropped = oxts.read_oxts(oxts_dir)
    imu = oxts.attach_oxts_clock(imu_raw, records, stamps_ns, faulty=dropped)  # as a run takes it
    return KittiDrive(T_cam0_velo, stamps_ns, poses_T_w_cam0, oxts_dir, imu_raw, records, dropped, imu)


def drive_figures(shared: Path, sequence: str, sigma_rad: np.ndarray) -> dict:
    drive = load_drive(shared, sequence)
    T_cam0_velo, stamps_ns, poses_T_w_cam0, imu = drive.T_cam0_velo, drive.stamps_ns, drive.poses_T_w_cam0, drive.imu
    imu_raw, records, faulty = drive.imu_raw, drive.records, drive.dropped
    R_velo_cam0 = T_cam0_velo[:3, :3].T
    R_velo_imu = oxts.DEFAULT_T_VELO_IMU[:3, :3]
    held, mean = [], []
    for i in range(1, len(stamps_ns)):
        t0, t1 = int(stamps_ns[i - 1]), int(stamps_ns[i])
        ends = np.searchsorted(imu.stamps_ns, [t0, t1])
        if ends[1] >= len(imu) or imu.stamps_ns[ends[0]] != t0 or imu.stamps_ns[ends[1]] != t1 or ends[1] != ends[0] + 1:
            continue  # a record dropped at either end (the synced stream has one per frame)
        R_true = R_velo_cam0 @ poses_T_w_cam0[i - 1, :, :3].T @ poses_T_w_cam0[i, :, :3] @ R_velo_cam0.T
        rotvec, _ = gyro_rotation_prior(imu.between(t0, t1), t0, t1, oxts.DEFAULT_T_VELO_IMU)
        held.append(geometry.so3_log(R_true.T @ geometry.so3_exp(rotvec)))
        rate_mean = R_velo_imu @ (0.5 * (imu.gyro_rad_s[ends[0]] + imu.gyro_rad_s[ends[1]]))
        mean.append(geometry.so3_log(R_true.T @ geometry.so3_exp(rate_mean * (t1 - t0) * 1e-9)))
    # Against the attitude, record to record: each record's rate held over the interval before it.
    rows = oxts.read_oxts_rows(oxts.find_oxts_dir(drive.oxts_dir))[1][records]  # as read_oxts kept them
    roll_pitch_yaw, gyro = rows[:, [oxts.COL_ROLL, oxts.COL_PITCH, oxts.COL_YAW]], rows[:, [oxts.COL_WX, oxts.COL_WY, oxts.COL_WZ]]
    R_world_imu = oxts.attitude_rotations(roll_pitch_yaw)
    dt_s = np.diff(imu_raw.stamps_ns) * 1e-9
    usable = np.nonzero(~faulty[1:] & ~faulty[:-1])[0]
    against_attitude = np.array([
        geometry.so3_log((R_world_imu[k].T @ R_world_imu[k + 1]).T @ geometry.so3_exp(gyro[k + 1] * dt_s[k])) for k in usable
    ])
    step_sigma_rad = float(np.quantile(np.abs(against_attitude), 0.6827))  # pooled over the axes
    at = np.clip(np.searchsorted(imu.stamps_ns, stamps_ns), 0, len(imu) - 1)
    has_record = imu.stamps_ns[at] == stamps_ns
    T_cam0_imu = T_cam0_velo @ oxts.DEFAULT_T_VELO_IMU
    accelerometer = _velocity_change_figures(stamps_ns, poses_T_w_cam0, imu.accel_m_s2[at], has_record, T_cam0_imu, R_velo_cam0)
    return {
        "steps": len(held),
        "stream_rule": _summary(np.array(held), sigma_rad),
        "mean_of_two_records": _summary(np.array(mean), sigma_rad),
        "against_attitude_q68_deg": round(float(np.degrees(step_sigma_rad)), 4),
        "gyro_noise_density_rad_s_sqrt_hz": round(step_sigma_rad / float(np.sqrt(np.median(dt_s[usable]))), 6),
        "accelerometer_velocity_change": accelerometer,
    }


def _velocity_change_figures(stamps_ns, poses_T_w_cam0, accel_at_frames, has_record, T_cam0_imu, R_velo_cam0) -> dict:
    """The accelerometer's change of velocity over windows of VELOCITY_WINDOWS_STEPS frames, held
    and midpoint, against the ground truth's; accel_at_frames (N, 3) the IMU's record at each frame
    (has_record)."""
    n = len(stamps_ns)
    t_s = (stamps_ns - stamps_ns[0]) * 1e-9
    R_w_cam0, t_w_cam0 = poses_T_w_cam0[:, :, :3], poses_T_w_cam0[:, :, 3]
    # Where the IMU is, and its velocity by central differences (N, 3); the ends have none.
    p_w_imu = np.einsum("nij,j->ni", R_w_cam0, T_cam0_imu[:3, 3]) + t_w_cam0
    v_w_imu = np.full((n, 3), np.nan)
    v_w_imu[1:-1] = (p_w_imu[2:] - p_w_imu[:-2]) / (t_s[2:] - t_s[:-2])[:, None]
    # Specific force in the world at each frame, and (held) at the middle of the interval before it.
    R_w_imu = R_w_cam0 @ T_cam0_imu[:3, :3]
    f_w_at_frame = np.einsum("nij,nj->ni", R_w_imu, accel_at_frames)
    R_w_mid = np.array([R_w_imu[k - 1] @ geometry.so3_exp(0.5 * geometry.so3_log(R_w_imu[k - 1].T @ R_w_imu[k])) for k in range(1, n)])
    f_w_held = np.einsum("nij,nj->ni", R_w_mid, accel_at_frames[1:n])  # (N - 1, 3): interval k-1 -> k
    R_velo_w = R_velo_cam0 @ R_w_cam0.transpose(0, 2, 1)  # (N, 3, 3) the Velodyne's axes at each frame
    return {f"{steps}_steps": _velocity_change_errors(t_s, v_w_imu, f_w_at_frame, f_w_held, has_record, R_velo_w, steps) for steps in VELOCITY_WINDOWS_STEPS}


def _velocity_change_errors(t_s, v_w_imu, f_w_at_frame, f_w_held, has_record, R_velo_w_at_frame, steps: int) -> dict:
    """Both rules' errors over the windows of `steps` frames whose every record is there, per
    Velodyne axis at the window's start (R_velo_w_at_frame (N, 3, 3))."""
    n = len(t_s)
    errors = {"held": [], "midpoint": []}
    durations_s, R_velo_w = [], []
    for a in range(1, n - 1 - steps):
        b = a + steps
        if not has_record[a : b + 1].all():
            continue
        dt_s = np.diff(t_s[a : b + 1])[:, None]
        true_dv = v_w_imu[b] - v_w_imu[a]
        errors["held"].append((f_w_held[a:b] * dt_s).sum(axis=0) - true_dv)
        errors["midpoint"].append((0.5 * (f_w_at_frame[a:b] + f_w_at_frame[a + 1 : b + 1]) * dt_s).sum(axis=0) - true_dv)
        durations_s.append(t_s[b] - t_s[a])
        R_velo_w.append(R_velo_w_at_frame[a])
    durations_s, R_velo_w = np.array(durations_s), np.array(R_velo_w)
    out = {"windows": len(durations_s)}
    for rule, e in errors.items():
        e = np.array(e)
        gravity_w = np.median(e / durations_s[:, None], axis=0)  # the specific force leaves gravity out
        in_body = np.einsum("nij,nj->ni", R_velo_w, e - gravity_w * durations_s[:, None])
        out[rule] = {
            "gravity_m_s2": round(float(np.linalg.norm(gravity_w)), 3),
            **{name.replace("deg", "m_s"): np.quantile(np.abs(in_body), q, axis=0).round(4).tolist() for name, q in QUANTILES.items()},
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=Path, default=Path("../shared/data"))
    parser.add_argument("--model", default="frontend/models/a2do_compact_lvio.pt")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    import torch

    sigma_rad = np.asarray(torch.load(args.model, map_location="cpu", weights_only=False)["gyro_rotation_sigma_rad"], np.float64)
    out = {"bench": "kitti_oxts", "model": args.model, "sigma_deg": np.degrees(sigma_rad).round(4).tolist(), "drives": {}}
    for sequence in DRIVES:
        out["drives"][sequence] = drive_figures(args.shared, sequence, sigma_rad)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
