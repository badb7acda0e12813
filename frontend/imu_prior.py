"""The gyro's rotation between two frames, the prior the network corrects.

The network predicts the body rotation as `rot_prior + correction`: the prior integrates the gyro
samples that arrived since the previous frame (zero-order hold, each sample over the interval
before it, the last one held to the frame stamp) and expresses the rotation in the body frame.
A gyro gives rotation over 0.1 s far better than a small network learns it from images; the
network is left the bias and what the IMU cannot see.

A step with a gap in the stream inside it (StepCoverage) takes no gyro rotation: its samples would
hold one rate across the gap, a turn inside it unseen.
"""

from __future__ import annotations

import numpy as np

from a2do_slam import geometry
from a2do_slam.datasets.imu_gaps import UsualInterval
from a2do_slam.types import ImuSamples, Sequence


class StepCoverage:
    """Whether a step's gyro samples cover it without a gap (a2do_slam.datasets.imu_gaps), fed
    each frame's samples in turn, frame 0's too: from the previous frame's last sample to the
    first, between them, and from the last to the frame's stamp."""

    def __init__(self):
        self._usual = UsualInterval()
        self._last_ns: int | None = None

    def covers(self, samples_stamps_ns: np.ndarray, stamp_ns: int) -> bool:
        covered = True
        for sample_ns in np.asarray(samples_stamps_ns, np.int64).tolist():
            if self._last_ns is not None:
                self._usual.add(sample_ns - self._last_ns)
                covered = covered and not self._usual.is_gap(sample_ns - self._last_ns)
            self._last_ns = sample_ns
        return covered and not (self._last_ns is not None and self._usual.is_gap(int(stamp_ns) - self._last_ns))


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
    covering it (False for frame 0, for every step without an IMU, and in a gap: StepCoverage)."""
    priors, present = np.zeros((len(seq), 3), np.float32), np.zeros(len(seq), bool)
    if seq.imu is None:
        return priors, present
    T_body_imu = seq.calibration.T_body_imu
    coverage = StepCoverage()
    coverage.covers(seq.imu.between(None, int(seq.stamps_ns[0])).stamps_ns, int(seq.stamps_ns[0]))  # as the stream meets frame 0's
    for i in range(1, len(seq)):
        t0, t1 = int(seq.stamps_ns[i - 1]), int(seq.stamps_ns[i])
        samples = seq.imu.between(t0, t1)
        if coverage.covers(samples.stamps_ns, t1):
            priors[i], present[i] = gyro_rotation_prior(samples, t0, t1, T_body_imu)
    return priors, present
