"""The gyro's rotation between two frames, the prior the network corrects.

The network predicts the body rotation as `rot_prior + correction`: the prior integrates the gyro
samples that arrived since the previous frame (zero-order hold, each sample over the interval
before it, the last one held to the frame stamp) and expresses the rotation in the body frame.
A gyro gives rotation over 0.1 s far better than a small network learns it from images; the
network is left the bias and what the IMU cannot see.
"""

from __future__ import annotations

import numpy as np

from a2do_slam import geometry
from a2do_slam.types import ImuSamples, Sequence


def gyro_rotation_prior(imu: ImuSamples, t0_ns: int, t1_ns: int, R_body_imu: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """Rotation vector (3,) of R_prev_curr of the body from the samples in (t0, t1], and whether
    there were any (zeros when not)."""
    if len(imu) == 0 or t1_ns <= t0_ns:
        return np.zeros(3), False
    stamps_ns = np.minimum(imu.stamps_ns.astype(np.int64), t1_ns)
    edges_ns = np.concatenate([[t0_ns], stamps_ns[:-1], [t1_ns]])
    dt_s = np.diff(edges_ns) * 1e-9  # (N,) each sample held over the interval before it
    R = np.eye(3)
    for w, dt in zip(imu.gyro_rad_s, dt_s):
        R = R @ geometry.so3_exp(np.asarray(w, np.float64) * dt)
    rotvec_imu = geometry.so3_log(R)
    R_bi = np.eye(3) if R_body_imu is None else np.asarray(R_body_imu)[:3, :3]
    return R_bi @ rotvec_imu, True  # R_bi Exp(v) R_bi^T = Exp(R_bi v)


def sequence_rotation_priors(seq: Sequence) -> np.ndarray:
    """(N, 3) float32: row i is the prior of the motion from frame i - 1 to frame i (zeros for
    frame 0 and where a frame has no IMU samples), from the same samples a frame carries."""
    return sequence_rotation_priors_and_presence(seq)[0]


def sequence_rotation_priors_and_presence(seq: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """The priors of sequence_rotation_priors and (N,) bool whether each step had gyro samples
    (False for frame 0, for every step without an IMU, and in a gap)."""
    priors, present = np.zeros((len(seq), 3), np.float32), np.zeros(len(seq), bool)
    if seq.imu is None:
        return priors, present
    T_body_imu = seq.calibration.T_body_imu
    for i in range(1, len(seq)):
        t0, t1 = int(seq.stamps_ns[i - 1]), int(seq.stamps_ns[i])
        priors[i], present[i] = gyro_rotation_prior(seq.imu.between(t0, t1), t0, t1, T_body_imu)
    return priors, present
