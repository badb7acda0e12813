"""Gaps in an IMU stream: intervals between samples far longer than the stream's usual one.

The smoother does not integrate across a gap (backend.imu.ImuIntegrator finds them by the same
factor): a keyframe a gap falls in takes no IMU factor, its velocity and bias held loosely from the
last keyframe's, and its motion is the odometry's. A dropped USB packet, a bag recorded with a full
queue or a driver restart leaves one; a run warns of them before it starts and `info` lists them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from a2do_slam.types import ImuSamples

# An interval this many times the stream's median one is a gap (a 100 Hz IMU: over 50 ms; KITTI's
# 10 Hz OXTS: over 0.5 s).
GAP_FACTOR = 5.0
# While streaming, the usual interval is the median of the last RECENT_INTERVALS (recomputed every
# MEDIAN_EVERY); until MIN_INTERVALS_TO_TELL are seen, no interval is a gap.
RECENT_INTERVALS = 50
MEDIAN_EVERY = 10
MIN_INTERVALS_TO_TELL = 3


class UsualInterval:
    """A stream's usual interval between samples as they come in, and which intervals are gaps
    (over GAP_FACTOR times it): what the smoother's integrator and the learned step's gyro
    rotation tell a gap by while a run streams."""

    def __init__(self):
        self._recent_ns: deque[int] = deque(maxlen=RECENT_INTERVALS)
        self._seen = 0
        self.interval_ns: float | None = None

    def add(self, interval_ns: int) -> None:
        self._recent_ns.append(int(interval_ns))
        self._seen += 1
        if self._seen >= MIN_INTERVALS_TO_TELL and (self._seen < MEDIAN_EVERY or self._seen % MEDIAN_EVERY == 0):
            self.interval_ns = float(np.median(self._recent_ns))

    def is_gap(self, interval_ns: int) -> bool:
        return self.interval_ns is not None and interval_ns > GAP_FACTOR * self.interval_ns


@dataclass(frozen=True)
class ImuGaps:
    count: int
    median_interval_s: float
    longest_s: float
    longest_after_s: float  # where the longest begins, from first_ns
    total_s: float

    def as_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        return (
            f"{self.count} gap{'s' if self.count != 1 else ''} in the IMU stream longer than {GAP_FACTOR:g} times its "
            f"median interval ({1e3 * self.median_interval_s:.1f} ms), {self.total_s:.2f} s in all; the longest "
            f"{self.longest_s:.2f} s, {self.longest_after_s:.2f} s after the first frame"
        )


def imu_gaps(imu: ImuSamples | None, first_ns: int, last_ns: int) -> ImuGaps | None:
    """The gaps among the samples from first_ns to last_ns (those edges included: a stream that
    begins late or ends early counts as gaps there); the usual interval is the median over those
    samples, or over the whole stream where fewer than three lie inside (a stretch with its
    samples dropped). None where there are none or the stream is too short to tell the interval."""
    if imu is None or len(imu) < 3:
        return None
    inside = imu.stamps_ns[(imu.stamps_ns >= first_ns) & (imu.stamps_ns <= last_ns)]
    intervals_ns = np.diff(np.concatenate([[first_ns], inside, [last_ns]]))  # (n + 1,)
    median_ns = float(np.median(np.diff(inside if len(inside) >= 3 else imu.stamps_ns)))
    gap = intervals_ns > GAP_FACTOR * median_ns
    if not gap.any():
        return None
    longest = int(np.argmax(np.where(gap, intervals_ns, -1)))
    starts_ns = np.concatenate([[first_ns], inside])
    return ImuGaps(
        count=int(gap.sum()), median_interval_s=median_ns * 1e-9, longest_s=float(intervals_ns[longest]) * 1e-9,
        longest_after_s=float(starts_ns[longest] - first_ns) * 1e-9, total_s=float(intervals_ns[gap].sum()) * 1e-9,
    )
