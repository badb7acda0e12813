"""Where a sequence starts at rest: the window `dataset.gyro_bias_at_rest_s: auto` takes the
gyro's bias over (a2do_slam.datasets.gyro_bias).

The IMU alone cannot tell a body at rest from one in a steady turn or at a steady speed, so the
standstill is found by what the other sensors see, as visual-inertial systems find theirs before
a static start (OpenVINS's disparity check), and the IMU can only end it:

- the camera: corners of the first frame's image tracked (pyramidal Lucas-Kanade) into each
  later one; the body stands still while their median displacement from where they were stays
  under MAX_STILL_DISPARITY_DEG of view angle (pixels over the focal length). A moving car gives
  a third of a degree in its first 0.1 s (KITTI 07 at 1.5 m/s); EuRoC's MAV, its rotors shaking
  it, stays under 0.21 degrees for all 4.7 s of the snippet's images. A turn moves every corner
  alike, so one the camera misses biases the gyro's estimate by at most that angle over the
  window; a car moving off straight ahead moves the far corners least, and the median can miss
  its first metre (the simulated parked car's: 0.23 degrees by 1.1 m).
- the LiDAR: each later scan aligned to the first one's planes (point-to-plane, from the
  previous scan's pose; returns nearer than LIDAR_MIN_RANGE_M, the car's own body among them, left
  out); the body stands still while it stays within MAX_STILL_TRANSLATION_M and
  MAX_STILL_ROTATION_DEG of where it was. The LiDAR says so only where the alignment pins every
  direction down to a third of those (the marginal sigmas of its fit), and only where the first
  scan holds its weakest direction by MIN_CONSTRAINT_SHARE of its planes: a scan of open ground
  or a tunnel, which a turn or a drive along it leaves as it was, tells nothing. A car driving
  at speed from the first frame goes further in a frame than the alignment follows, which stays
  near where it started, its pairs on the road and the walls along it: the first scan after is
  aligned from PROBE_SHIFT_M ahead, behind and to each side too, and one that pairs better there
  has moved; so has a scan whose pairs hold the weakest direction by less than MIN_SHARE_KEPT of
  the first scan's share (the surfaces across the road no longer pair). The simulated
  parked car's scans stay within 2.4 mm and 0.006 deg of the first while it stands and follow its
  creep to the millimetre.
- a GNSS/INS velocity that comes with the IMU (KITTI's OXTS): at rest while it stays under
  gyro_bias.MAX_REFERENCE_SPEED_M_S.
- the IMU: the mean specific force over IMU_WINDOW_S moving further than
  MAX_SPECIFIC_FORCE_CHANGE_M_S2 from the first IMU_WINDOW_S's is a start (the parked car's
  at 3.9 s, 10 cm on), which tilts the smoother's start by its acceleration over gravity; EuRoC's
  vibration moves it 0.17 m/s^2 at most.

The window ends MOTION_ONSET_MARGIN_S before the first of them saw motion (a start is gentle
before it shows), must last MIN_STANDSTILL_S, and the search looks no further than MAX_SEARCH_S.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from a2do_slam.datasets.gyro_bias import MAX_REFERENCE_SPEED_M_S
from a2do_slam.errors import DataError
from a2do_slam.point_to_plane import Alignment, PlaneReference, constraint_share, first_point_per_voxel
from a2do_slam.types import Sequence

MAX_STILL_DISPARITY_DEG = 0.25
MIN_STANDSTILL_S = 0.5
MAX_SEARCH_S = 10.0
MOTION_ONSET_MARGIN_S = 0.5
IMU_WINDOW_S = 0.25
MAX_SPECIFIC_FORCE_CHANGE_M_S2 = 0.25
# The first image needs this many corners tracked into a later one for it to say anything (fog,
# night and a blank wall give fewer).
MIN_TRACKED_CORNERS = 50
MAX_CORNERS = 300
MAX_STILL_TRANSLATION_M = 0.02
MAX_STILL_ROTATION_DEG = 0.1
# A later scan is aligned from this voxel's points (the first scan's planes from 0.2 m voxels).
LIDAR_SCAN_VOXEL_M = 0.5
# Returns nearer than this are left out: the car's own roof and mirrors move with the sensor.
LIDAR_MIN_RANGE_M = 3.0
# The first scan needs this many planar points for the LiDAR to say anything, and its weakest
# direction held by this share of them (point_to_plane.constraint_share).
MIN_PLANAR_POINTS = 500
MIN_CONSTRAINT_SHARE = 0.03
# A later scan whose pairs hold the weakest direction by less than this part of the first scan's
# share has moved: at rest they hold it as the first scan does (the parked car: 0.16 against
# 0.14); 0.64 m on (the demo's first step), the surfaces across the road no longer pair, the rest
# (the road, the walls along it) do not change, and the fit stays at 2 cm: 0.021 against 0.137.
MIN_SHARE_KEPT = 0.5
# The first scan after the first is aligned from this far ahead, behind and to each side too:
# the demo's, 0.64 m on, lines up there with 4958 pairs (4302 where the first was).
PROBE_SHIFT_M = 0.7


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
    """One sensor's answer: the body is still for `still_s` from the first frame (None: this
    sensor cannot tell), whether it saw motion begin there (else its data or the search ended),
    and why it ends there."""

    sensor: str
    still_s: float | None
    saw_motion: bool
    reason: str


def find_standstill(sequence: Sequence, frames: range) -> StandstillSearch:
    """The standstill the sequence starts with, from its first frame `frames.start`."""
    start_ns, end_ns = search_span(sequence, frames)
    answers = [
        camera_still(sequence, frames, start_ns, end_ns), lidar_still(sequence, frames, start_ns, end_ns),
        reference_velocity_still(sequence, start_ns, end_ns),
    ]
    told = [a for a in answers if a.still_s is not None]
    if not told:
        return StandstillSearch(0.0, (), "; ".join(a.reason for a in answers))
    limits = [a for a in told + [imu_still(sequence, start_ns, end_ns)] if a.still_s is not None]
    # Each sensor's window: to where it saw motion less the margin, or to where its data ends.
    first = min(limits, key=lambda a: a.still_s - (MOTION_ONSET_MARGIN_S if a.saw_motion else 0.0))
    window_s = first.still_s - (MOTION_ONSET_MARGIN_S if first.saw_motion else 0.0)
    reasons = "; ".join(a.reason for a in limits)
    if window_s < MIN_STANDSTILL_S:
        return StandstillSearch(0.0, (), f"{reasons}: less than the {MIN_STANDSTILL_S:g} s a standstill needs before it")
    ends = f"; the window ends {MOTION_ONSET_MARGIN_S:g} s before the {first.sensor} saw motion" if first.saw_motion else ""
    return StandstillSearch(float(window_s), tuple(a.sensor for a in told), f"{reasons}{ends}")


def search_span(sequence: Sequence, frames: range) -> tuple[int, int]:
    """(start_ns, end_ns): the search's first and last instants, the first frame's stamp and at
    most MAX_SEARCH_S after it."""
    start_ns = int(sequence.stamps_ns[frames.start])
    return start_ns, min(int(sequence.stamps_ns[frames.stop - 1]), start_ns + int(MAX_SEARCH_S * 1e9))


def camera_still(sequence: Sequence, frames: range, start_ns: int, end_ns: int) -> _Still:
    """How long the camera sees no motion from the first frame on (up to end_ns)."""
    camera = sequence.calibration.camera
    if camera is None:
        return _Still("camera", None, False, "no camera intrinsics to measure the images' motion by")
    try:
        first = gray_image(sequence, frames.start)
    except DataError as err:
        return _Still("camera", None, False, f"the first frame cannot be read ({err.problem})")
    if first is None:
        return _Still("camera", None, False, "no image in the first frame")
    corners = cv2.goodFeaturesToTrack(first, MAX_CORNERS, 0.01, 8)
    if corners is None or len(corners) < MIN_TRACKED_CORNERS:
        return _Still("camera", None, False, f"{0 if corners is None else len(corners)} corners in the first image, too few to tell motion by")
    still_ns = start_ns
    for i, stamp_ns, at in later_frames(sequence, frames, start_ns, end_ns):
        try:
            image = gray_image(sequence, i)
        except DataError as err:
            return _Still("camera", (still_ns - start_ns) * 1e-9, False, f"{at}, cannot be read ({err.problem})")
        if image is None:
            return _Still("camera", (still_ns - start_ns) * 1e-9, False, f"{at}, has no image")
        moved_deg, tracked = median_disparity_deg(first, image, corners, camera.fx)
        if tracked < MIN_TRACKED_CORNERS:
            return _Still("camera", (still_ns - start_ns) * 1e-9, False, f"{at}: {tracked} corners tracked, too few to tell motion by")
        if moved_deg > MAX_STILL_DISPARITY_DEG:
            return _Still("camera", (stamp_ns - start_ns) * 1e-9, True, f"the camera's view moved {moved_deg:.2f} deg by {at}")
        still_ns = stamp_ns
    return _Still("camera", (still_ns - start_ns) * 1e-9, False, f"the camera saw no motion in {(still_ns - start_ns) * 1e-9:.2f} s")


def later_frames(sequence: Sequence, frames: range, start_ns: int, end_ns: int) -> Iterator[tuple[int, int, str]]:
    """(index, stamp_ns, where in words) of the frames after the first, up to end_ns."""
    for i in range(frames.start + 1, frames.stop):
        stamp_ns = int(sequence.stamps_ns[i])
        if stamp_ns > end_ns:
            return
        yield i, stamp_ns, f"frame {i}, {(stamp_ns - start_ns) * 1e-9:.2f} s in"


def lidar_still(sequence: Sequence, frames: range, start_ns: int, end_ns: int) -> _Still:
    """How long the LiDAR's scans stay where the first one was (up to end_ns)."""
    if not sequence.has_lidar:
        return _Still("LiDAR", None, False, "no LiDAR")
    try:
        first = sequence[frames.start].points
    except DataError as err:
        return _Still("LiDAR", None, False, f"the first scan cannot be read ({err.problem})")
    if first is None or len(first) == 0:
        return _Still("LiDAR", None, False, "no scan in the first frame")
    reference = PlaneReference(beyond_own_body(first))
    if len(reference) < MIN_PLANAR_POINTS:
        return _Still("LiDAR", None, False, f"{len(reference)} planar points in the first scan, too few to tell motion by")
    reference_share = constraint_share(reference.points, reference.normals)
    if reference_share < MIN_CONSTRAINT_SHARE:
        return _Still("LiDAR", None, False, f"the first scan holds its weakest direction by {100 * reference_share:.2f} % of its planes (open ground, a tunnel), too little to tell motion by")
    max_sigma_m, max_sigma_rad = MAX_STILL_TRANSLATION_M / 3.0, np.radians(MAX_STILL_ROTATION_DEG) / 3.0
    still_ns, R, t = start_ns, None, None
    for i, stamp_ns, at in later_frames(sequence, frames, start_ns, end_ns):
        try:
            points = sequence[i].points
        except DataError as err:
            return _Still("LiDAR", (still_ns - start_ns) * 1e-9, False, f"{at}, cannot be read ({err.problem})")
        if points is None or len(points) == 0:
            return _Still("LiDAR", (still_ns - start_ns) * 1e-9, False, f"{at}, has no scan")
        # Each scan from the previous one's pose: a creeping start stays paired.
        scan = first_point_per_voxel(beyond_own_body(points), LIDAR_SCAN_VOXEL_M)
        fit = reference.align(scan, R, t)
        lost = "" if fit is None else lost_alignment(reference, reference_share, scan, fit, probe=R is None)
        if lost:
            return _Still("LiDAR", (stamp_ns - start_ns) * 1e-9, True, f"{lost} by {at}")
        why = unconstrained(fit, max_sigma_m, max_sigma_rad)
        if why:
            return _Still("LiDAR", (still_ns - start_ns) * 1e-9, False, f"{at}: the scan {why}, too little to tell motion by")
        moved_m, turned_deg = float(np.linalg.norm(fit.t)), float(np.degrees(fit.angle_rad))
        if moved_m > MAX_STILL_TRANSLATION_M or turned_deg > MAX_STILL_ROTATION_DEG:
            return _Still("LiDAR", (stamp_ns - start_ns) * 1e-9, True, f"the LiDAR moved {moved_m:.3f} m and {turned_deg:.3f} deg by {at}")
        still_ns, R, t = stamp_ns, fit.R, fit.t
    return _Still("LiDAR", (still_ns - start_ns) * 1e-9, False, f"the LiDAR saw no motion in {(still_ns - start_ns) * 1e-9:.2f} s")


def lost_alignment(reference: PlaneReference, reference_share: float, scan: np.ndarray, fit: Alignment, probe: bool) -> str:
    """Why a scan (N, 3) aligned as `fit` says the body moved further than the alignment follows
    ("" where it does not): the first scan after the first is also aligned from PROBE_SHIFT_M
    along the LiDAR's x and y, which a body driving at the first frame has gone."""
    shifts_m = PROBE_SHIFT_M * np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0]]) if probe else np.zeros((0, 3))
    for shift_m in shifts_m:
        other = reference.align(scan, None, shift_m)
        if other is not None and other.pairs > fit.pairs and np.linalg.norm(other.t - fit.t) > MAX_STILL_TRANSLATION_M:
            return f"the LiDAR's scan pairs better {np.linalg.norm(other.t):.2f} m from where the first was ({other.pairs} pairs against {fit.pairs} there)"
    if fit.constraint_share < MIN_SHARE_KEPT * reference_share:
        # What held the weakest direction no longer pairs (or something now hides it, which
        # ends the window as well).
        return (f"the LiDAR's scan no longer lines up with the first: its pairs hold the weakest direction by "
                f"{100 * fit.constraint_share:.2f} %, the first scan's planes by {100 * reference_share:.2f} %")
    return ""


def beyond_own_body(points: np.ndarray) -> np.ndarray:
    """The returns (N, >=3) beyond LIDAR_MIN_RANGE_M, (N', 3)."""
    xyz = points[:, :3]
    return xyz[np.einsum("ij,ij->i", xyz, xyz) >= LIDAR_MIN_RANGE_M**2]


def unconstrained(fit: Alignment | None, max_sigma_m: float, max_sigma_rad: float) -> str:
    """Why an alignment cannot tell a standstill's motion ("" where it can)."""
    if fit is None:
        return "pairs too few planes with the first scan"
    if fit.trans_sigma_m.max() > max_sigma_m or fit.rot_sigma_rad.max() > max_sigma_rad:
        return f"leaves its pose uncertain by up to {fit.trans_sigma_m.max():.3f} m and {np.degrees(fit.rot_sigma_rad.max()):.3f} deg"
    return ""


def reference_velocity_still(sequence: Sequence, start_ns: int, end_ns: int) -> _Still:
    """How long a GNSS/INS velocity with the IMU stays below a standstill's from the first frame on (up to end_ns)."""
    imu = sequence.imu
    if imu is None or imu.reference_velocity_m_s is None or len(imu) == 0:
        return _Still("reference velocity", None, False, "no reference velocity with the IMU")
    inside = (imu.stamps_ns >= start_ns) & (imu.stamps_ns <= end_ns)
    stamps_ns = imu.stamps_ns[inside]
    if len(stamps_ns) == 0:
        return _Still("reference velocity", None, False, "no IMU samples after the first frame")
    speed_m_s = np.linalg.norm(imu.reference_velocity_m_s[inside], axis=1)
    moving = np.nonzero(speed_m_s > MAX_REFERENCE_SPEED_M_S)[0]
    if len(moving) == 0:
        still_s = (int(stamps_ns[-1]) - start_ns) * 1e-9
        return _Still("reference velocity", still_s, False, f"the reference velocity stays at rest for {still_s:.2f} s")
    moved_s = (int(stamps_ns[moving[0]]) - start_ns) * 1e-9
    return _Still("reference velocity", moved_s, True, f"the reference velocity reaches {speed_m_s[moving[0]]:.2f} m/s {moved_s:.2f} s in")


def imu_still(sequence: Sequence, start_ns: int, end_ns: int) -> _Still:
    """How long the IMU's mean specific force over IMU_WINDOW_S stays within
    MAX_SPECIFIC_FORCE_CHANGE_M_S2 of the first IMU_WINDOW_S's (up to end_ns); None without
    enough samples for two such windows."""
    imu = sequence.imu
    inside = (imu.stamps_ns >= start_ns) & (imu.stamps_ns <= end_ns) if imu is not None and len(imu) else None
    if inside is None or inside.sum() < 4:
        return _Still("IMU", None, False, "too few IMU samples to tell a start by")
    stamps_ns, accel = imu.stamps_ns[inside], imu.accel_m_s2[inside]
    width = int(np.searchsorted(stamps_ns, stamps_ns[0] + int(IMU_WINDOW_S * 1e9), side="right"))  # samples in a window
    if 2 * width > len(stamps_ns):
        return _Still("IMU", None, False, "too few IMU samples to tell a start by")
    sums = np.cumsum(np.vstack([np.zeros((1, 3)), accel]), axis=0)
    means = (sums[width:] - sums[:-width]) / width  # (M, 3): the window ending at sample width - 1 + m
    change = np.linalg.norm(means - means[0], axis=1)
    moving = np.nonzero(change > MAX_SPECIFIC_FORCE_CHANGE_M_S2)[0]
    if len(moving) == 0:
        still_s = (int(stamps_ns[-1]) - start_ns) * 1e-9
        return _Still("IMU", still_s, False, f"the IMU's specific force stays within {MAX_SPECIFIC_FORCE_CHANGE_M_S2:g} m/s^2 for {still_s:.2f} s")
    moved_s = (int(stamps_ns[width - 1 + moving[0]]) - start_ns) * 1e-9
    return _Still("IMU", moved_s, True, f"the IMU's specific force changes by {change[moving[0]]:.2f} m/s^2 {moved_s:.2f} s in")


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
