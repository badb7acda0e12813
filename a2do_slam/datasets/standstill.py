"""Where a sequence starts at rest: the window `dataset.gyro_bias_at_rest_s: auto` takes the
gyro's bias over (a2do_slam.datasets.gyro_bias).

The IMU alone cannot tell a body at rest from one in a steady turn or a gentle acceleration, so
the standstill is found by what the other sensors see, as visual-inertial systems find theirs
before a static start (OpenVINS's disparity check):

- the camera: corners of the first frame's image tracked (pyramidal Lucas-Kanade) into each
  later one; the body stands still while their median displacement from where they were stays
  under MAX_STILL_DISPARITY_DEG of view angle (pixels over the focal length). A moving car gives
  a third of a degree in its first 0.1 s (KITTI 07 at 1.5 m/s); EuRoC's MAV, its rotors shaking
  it, stays under 0.21 degrees for all 4.7 s of the snippet's images.
- a GNSS/INS velocity that comes with the IMU (KITTI's OXTS): at rest while it stays under
  gyro_bias.MAX_REFERENCE_SPEED_M_S.

Where both are there the window is the shorter of the two; it must last MIN_STANDSTILL_S, and the
search looks no further than MAX_SEARCH_S. A LiDAR-only sequence without a reference velocity
gets no window (the scan's own ranges hardly change along a road driven straight).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from a2do_slam.datasets.gyro_bias import MAX_REFERENCE_SPEED_M_S
from a2do_slam.errors import DataError
from a2do_slam.types import Sequence

MAX_STILL_DISPARITY_DEG = 0.25
MIN_STANDSTILL_S = 0.5
MAX_SEARCH_S = 10.0
# The first image needs this many corners tracked into a later one for it to say anything (fog,
# night and a blank wall give fewer).
MIN_TRACKED_CORNERS = 50
MAX_CORNERS = 300


@dataclass(frozen=True)
class StandstillSearch:
    """What the search found: window_s from the first frame (0: no standstill), the sensors that
    said so, and in words why the window ends where it does."""

    window_s: float
    found_by: tuple[str, ...]
    reason: str

    @property
    def found(self) -> bool:
        return self.window_s > 0


@dataclass(frozen=True)
class _Still:
    """One sensor's answer: the body is still for `window_s` (None: this sensor cannot tell), and why it ends there."""

    sensor: str
    window_s: float | None
    reason: str


def find_standstill(sequence: Sequence, frames: range) -> StandstillSearch:
    """The standstill the sequence starts with, from its first frame `frames.start`."""
    start_ns = int(sequence.stamps_ns[frames.start])
    answers = [camera_still(sequence, frames, start_ns), reference_velocity_still(sequence, start_ns)]
    told = [a for a in answers if a.window_s is not None]
    if not told:
        return StandstillSearch(0.0, (), "; ".join(a.reason for a in answers))
    shortest = min(told, key=lambda a: a.window_s)
    reasons = "; ".join(a.reason for a in told)
    if shortest.window_s < MIN_STANDSTILL_S:
        return StandstillSearch(0.0, (), f"{reasons}: shorter than the {MIN_STANDSTILL_S:g} s a standstill needs")
    return StandstillSearch(float(shortest.window_s), tuple(a.sensor for a in told), reasons)


def camera_still(sequence: Sequence, frames: range, start_ns: int) -> _Still:
    """How long the camera sees no motion from the first frame on."""
    camera = sequence.calibration.camera
    if camera is None:
        return _Still("camera", None, "no camera intrinsics to measure the images' motion by")
    try:
        first = gray_image(sequence, frames.start)
    except DataError as err:
        return _Still("camera", None, f"the first frame cannot be read ({err.problem})")
    if first is None:
        return _Still("camera", None, "no image in the first frame")
    corners = cv2.goodFeaturesToTrack(first, MAX_CORNERS, 0.01, 8)
    if corners is None or len(corners) < MIN_TRACKED_CORNERS:
        return _Still("camera", None, f"{0 if corners is None else len(corners)} corners in the first image, too few to tell motion by")
    still_ns, why = start_ns, f"the camera saw no motion in the first {MAX_SEARCH_S:g} s (where the search ends)"
    for i in range(frames.start + 1, frames.stop):
        stamp_ns = int(sequence.stamps_ns[i])
        if stamp_ns - start_ns > MAX_SEARCH_S * 1e9:
            break
        try:
            image = gray_image(sequence, i)
        except DataError as err:
            why = f"frame {i}, {(stamp_ns - start_ns) * 1e-9:.2f} s in, cannot be read ({err.problem})"
            break
        if image is None:
            why = f"frame {i}, {(stamp_ns - start_ns) * 1e-9:.2f} s in, has no image"
            break
        moved_deg, tracked = median_disparity_deg(first, image, corners, camera.fx)
        if tracked < MIN_TRACKED_CORNERS:
            why = f"frame {i}, {(stamp_ns - start_ns) * 1e-9:.2f} s in: {tracked} corners tracked, too few to tell motion by"
            break
        if moved_deg > MAX_STILL_DISPARITY_DEG:
            why = f"the camera's view moved {moved_deg:.2f} deg by frame {i}, {(stamp_ns - start_ns) * 1e-9:.2f} s in"
            break
        still_ns = stamp_ns
    else:
        why = f"the camera saw no motion in all {(still_ns - start_ns) * 1e-9:.2f} s"
    return _Still("camera", (still_ns - start_ns) * 1e-9, why)


def reference_velocity_still(sequence: Sequence, start_ns: int) -> _Still:
    """How long a GNSS/INS velocity with the IMU stays below a standstill's from the first frame on."""
    imu = sequence.imu
    if imu is None or imu.reference_velocity_m_s is None or len(imu) == 0:
        return _Still("reference velocity", None, "no reference velocity with the IMU")
    after = imu.stamps_ns >= start_ns
    stamps_ns = imu.stamps_ns[after]
    speed_m_s = np.linalg.norm(imu.reference_velocity_m_s[after], axis=1)
    if len(stamps_ns) == 0:
        return _Still("reference velocity", None, "no IMU samples after the first frame")
    moving = np.nonzero(speed_m_s > MAX_REFERENCE_SPEED_M_S)[0]
    if len(moving) == 0:
        return _Still("reference velocity", (int(stamps_ns[-1]) - start_ns) * 1e-9, "the reference velocity stays at rest")
    end_ns = int(stamps_ns[moving[0]])
    return _Still(
        "reference velocity", (end_ns - start_ns) * 1e-9,
        f"the reference velocity reaches {speed_m_s[moving[0]]:.2f} m/s {(end_ns - start_ns) * 1e-9:.2f} s in",
    )


def gray_image(sequence: Sequence, index: int) -> np.ndarray | None:
    """Frame `index`'s image in grey (None where it has none; DataError where it cannot be read)."""
    image = sequence[index].image
    if image is None:
        return None
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def median_disparity_deg(first: np.ndarray, image: np.ndarray, corners: np.ndarray, fx: float) -> tuple[float, int]:
    """The median displacement (deg of view) of the first image's corners (K, 1, 2) tracked into
    `image`, and how many were tracked."""
    if image.shape != first.shape:
        return 0.0, 0
    tracked, status, _ = cv2.calcOpticalFlowPyrLK(first, image, corners, None, winSize=(21, 21), maxLevel=3)
    ok = status[:, 0] == 1
    if not ok.any():
        return 0.0, 0
    shift_px = np.linalg.norm((tracked - corners)[ok, 0], axis=1)  # (K',)
    return float(np.degrees(np.median(shift_px) / fx)), int(ok.sum())
