"""Gaps in the IMU stream: found, described, warned of by a run and listed by `info`."""

from __future__ import annotations

import copy
import logging
import subprocess
import sys

import numpy as np
import pytest

from a2do_slam.config import load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.datasets.imu_gaps import imu_gaps
from a2do_slam.pipeline import frame_window, run, warn_on_imu_gaps
from a2do_slam.types import ImuSamples

MS = 1_000_000


def stream(stamps_ns: np.ndarray) -> ImuSamples:
    n = len(stamps_ns)
    return ImuSamples(stamps_ns, np.zeros((n, 3)), np.tile([0.0, 0.0, 9.81], (n, 1)))


def test_a_hole_in_a_100_hz_stream_is_one_gap_and_a_whole_stream_none():
    stamps_ns = np.arange(0, 10_000 * MS, 10 * MS)  # 10 s at 100 Hz
    assert imu_gaps(stream(stamps_ns), 0, int(stamps_ns[-1])) is None
    holed = stamps_ns[(stamps_ns < 3_000 * MS) | (stamps_ns >= 4_200 * MS)]
    gaps = imu_gaps(stream(holed), 0, int(stamps_ns[-1]))
    assert gaps.count == 1
    assert gaps.median_interval_s == pytest.approx(0.01)
    assert gaps.longest_s == pytest.approx(1.21) and gaps.total_s == pytest.approx(1.21)
    assert gaps.longest_after_s == pytest.approx(2.99)
    assert "1 gap in the IMU stream" in gaps.describe() and "the longest 1.21 s, 2.99 s after the first frame" in gaps.describe()
    # Jitter of a few milliseconds is no gap; a stream that starts half a second late is one.
    jittered = stamps_ns + np.random.default_rng(0).integers(-3 * MS, 3 * MS, len(stamps_ns))
    assert imu_gaps(stream(np.sort(jittered)), int(jittered.min()), int(jittered.max())) is None
    late = imu_gaps(stream(stamps_ns[stamps_ns >= 500 * MS]), 0, int(stamps_ns[-1]))
    assert late.count == 1 and late.longest_after_s == 0.0 and late.longest_s == pytest.approx(0.5)
    # A window with fewer than three samples of its own (a stretch whose samples were dropped)
    # takes the whole stream's interval: one gap over it.
    emptied = imu_gaps(stream(holed), 3_100 * MS, 4_100 * MS)
    assert emptied.count == 1 and emptied.median_interval_s == pytest.approx(0.01) and emptied.longest_s == pytest.approx(1.0)


def test_a_run_over_a_stream_with_a_gap_warns_of_it_and_info_lists_it(euroc_micro, tmp_path, caplog):
    sequence = open_sequence(euroc_micro)
    start_ns = int(sequence.stamps_ns[0])
    imu = sequence.imu
    keep = (imu.stamps_ns < start_ns + 1_000 * MS) | (imu.stamps_ns >= start_ns + 1_800 * MS)
    holed = copy.copy(sequence)
    holed.imu = imu.select(keep)
    frames = frame_window(len(holed), load_config(None, []).dataset)
    assert warn_on_imu_gaps(sequence, frames, load_config(None, [])) is None
    assert warn_on_imu_gaps(holed, frames, load_config(None, ["run.mode=icp"])) is None  # KISS-ICP reads no IMU
    with caplog.at_level(logging.WARNING):
        gaps = warn_on_imu_gaps(holed, frames, load_config(None, []))
    assert gaps.count == 1 and gaps.longest_s == pytest.approx(0.8, abs=0.006)
    assert "1 gap in the IMU stream longer than 5 times its median interval (5.0 ms)" in caplog.text
    run(euroc_micro, load_config(None, ["run.mode=imu", "dataset.max_frames=40"]), tmp_path / "run", sequence=holed)
    log_text = (tmp_path / "run" / "run.log").read_text()
    assert "the smoother takes no IMU factor for a keyframe a gap falls in" in log_text
    assert "smoother: imu_gap" in log_text  # the keyframes of the hole, as the smoother met them
    info = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "info", str(euroc_micro)], capture_output=True, text=True)
    assert info.returncode == 0 and "imu gaps" not in info.stdout  # the snippet's own stream has none
    # The same folder with the hole in its imu0/data.csv (links to the rest).
    mav0, copied = euroc_micro / "mav0", tmp_path / "holed" / "mav0"
    (copied / "imu0").mkdir(parents=True)
    for entry in mav0.iterdir():
        if entry.name != "imu0":
            (copied / entry.name).symlink_to(entry)
    (copied / "imu0" / "sensor.yaml").symlink_to(mav0 / "imu0" / "sensor.yaml")
    lines = (mav0 / "imu0" / "data.csv").read_text().splitlines()
    kept = [line for line in lines if line.startswith("#") or not start_ns + 1_000 * MS <= int(line.split(",")[0]) < start_ns + 1_800 * MS]
    (copied / "imu0" / "data.csv").write_text("\n".join(kept) + "\n")
    info = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "info", str(copied.parent)], capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert f"  imu gaps: {gaps.describe()}" in info.stdout
