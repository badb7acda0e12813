"""The standstill `dataset.gyro_bias_at_rest_s: auto` finds (a2do_slam.datasets.standstill) on
every simulated drive rendered here, the real EuRoC snippet (at rest) and KITTI 07 with its OXTS
(in a curve): per dataset the window found, by which sensors, why it ends, the search's time,
the camera's view angle moved from frame 0 to frame 1 and, in a window the camera found, the
largest it moved from frame 0; and what the LiDAR alone says (how long it saw no motion, whether
it saw motion begin, why). Prints JSON.

    .venv/bin/python -m bench.standstill [--data data/sim data/demo] [--shared ../shared/data]

--data: folders searched for simulated drives (any folder with a scenario.json).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import cv2

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.datasets.standstill import (
    MAX_CORNERS, MAX_STILL_DISPARITY_DEG, find_standstill, gray_image, lidar_still, median_disparity_deg, search_span,
)
from bench.rendered import add_data_argument, rendered_drives


def first_step_deg(sequence) -> float | None:
    """The median view angle the first image's corners moved by frame 1."""
    camera = sequence.calibration.camera
    if camera is None or len(sequence) < 2:
        return None
    first, second = gray_image(sequence, 0), gray_image(sequence, 1)
    if first is None or second is None:
        return None
    corners = cv2.goodFeaturesToTrack(first, MAX_CORNERS, 0.01, 8)
    return None if corners is None else median_disparity_deg(first, second, corners, camera.fx)[0]


def largest_still_deg(sequence, window_s: float) -> float | None:
    """The largest median view angle the first image's corners moved by any frame in the window."""
    first = gray_image(sequence, 0)
    corners = cv2.goodFeaturesToTrack(first, MAX_CORNERS, 0.01, 8)
    inside = [i for i in range(1, len(sequence)) if sequence.stamps_ns[i] - sequence.stamps_ns[0] <= window_s * 1e9]
    return max((median_disparity_deg(first, gray_image(sequence, i), corners, sequence.calibration.camera.fx)[0] for i in inside), default=None)


def lidar_alone(sequence) -> dict:
    """The LiDAR's own answer over the search's span."""
    frames = range(len(sequence))
    still = lidar_still(sequence, frames, *search_span(sequence, frames))
    return {"still_s": still.still_s, "saw_motion": still.saw_motion, "reason": still.reason}


def measure(sequence) -> dict:
    t0 = time.perf_counter()
    search = find_standstill(sequence, range(len(sequence)))
    search_s = time.perf_counter() - t0
    return {
        "window_s": search.window_s, "found_by": list(search.found_by), "reason": search.reason, "search_s": search_s,
        "first_step_deg": first_step_deg(sequence),
        "largest_still_deg": largest_still_deg(sequence, search.window_s) if "camera" in search.found_by else None,
        "lidar": lidar_alone(sequence),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_argument(parser)
    parser.add_argument("--shared", type=Path, default=Path("../shared/data"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    drives = rendered_drives(args.data)
    simulated = {str(drive): measure(open_sequence(drive, DatasetConfig())) for drive in drives}
    steps = [m["first_step_deg"] for m in simulated.values() if m["first_step_deg"] is not None]
    out = {
        "max_still_disparity_deg": MAX_STILL_DISPARITY_DEG,
        "simulated": {
            "drives": len(simulated),
            "with_a_standstill": sum(m["window_s"] > 0 for m in simulated.values()),
            "first_step_deg_min": min(steps) if steps else None,
            "first_step_deg_max": max(steps) if steps else None,
            "lidar_saw_motion": sum(m["lidar"]["saw_motion"] for m in simulated.values()),
            "lidar_could_not_tell": sum(m["lidar"]["still_s"] is None for m in simulated.values()),
            "per_drive": simulated,
        },
    }
    euroc = args.shared / "euroc_v101_micro"
    if euroc.is_dir():
        out["euroc_v101_micro"] = measure(open_sequence(euroc, DatasetConfig()))
    kitti07 = args.shared / "kitti_odometry_seq07_first10" / "sequences" / "07"
    oxts07 = args.shared / "kitti_raw_oxts" / "2011_09_30_drive_0027_oxts"
    if kitti07.is_dir() and oxts07.is_dir():
        out["kitti_07_with_oxts"] = measure(open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(oxts07))))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
