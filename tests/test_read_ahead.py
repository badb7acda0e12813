"""Frames read ahead by a worker thread: the sequence's frames in its order, a frame that cannot
be read raising at its own turn, and a run skipping it as it did when it read in its own thread."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from a2do_slam.config import DatasetConfig, load_config
from a2do_slam.datasets.read_ahead import READER_NICENESS, ReadAhead
from a2do_slam.datasets.registry import open_sequence
from a2do_slam.errors import DataError
from a2do_slam.pipeline import run
from a2do_slam.trajectory_io import read_trajectory
from tests.test_bad_input import make_sequence


@pytest.mark.parametrize("frames_ahead", [0, 1, 3])
def test_the_frames_read_ahead_are_the_sequences_in_its_order(frames_ahead, kitti07):
    sequence = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt")))
    with ReadAhead(sequence, range(6), frames_ahead) as frames:
        taken = [(i, read()) for i, read in frames]
    assert [i for i, _ in taken] == list(range(6))
    for i, frame in taken:
        plain = sequence[i]
        assert frame.index == i and frame.stamp_ns == plain.stamp_ns
        assert np.array_equal(frame.points, plain.points) and np.array_equal(frame.image, plain.image)


class _Frames:
    """A sequence that records which thread read each frame; frame 2 cannot be read."""

    def __init__(self):
        self.reads: list[tuple[int, str]] = []
        self.niceness: list[int] = []  # the reading thread's

    def __getitem__(self, i: int) -> int:
        self.reads.append((i, threading.current_thread().name))
        self.niceness.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        if i == 2:
            raise DataError("drive/velodyne/000002.bin", "cut short", frame=2)
        return i


def test_frames_are_read_ahead_in_a_worker_and_a_bad_one_raises_at_its_turn():
    frames, taken = _Frames(), []
    with ReadAhead(frames, range(5), 2) as ahead:
        for i, read in ahead:
            if i == 0:  # frame 0 taken: the worker goes on to frames 1 and 2 meanwhile
                deadline = time.monotonic() + 10
                while len(frames.reads) < 3 and time.monotonic() < deadline:
                    time.sleep(0.01)
                assert [r[0] for r in frames.reads] == [0, 1, 2]
            try:
                taken.append(read())
            except DataError as err:
                taken.append(str(err))
    assert taken == [0, 1, "drive/velodyne/000002.bin (frame 2): cut short", 3, 4]
    assert all(name.startswith("read-ahead") for _, name in frames.reads)
    # The worker reads at a lower priority than the loop's (reading in the time the loop leaves).
    loop_niceness = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    assert set(frames.niceness) == {min(19, loop_niceness + READER_NICENESS)}
    # None ahead: each frame read when taken, in the loop's thread.
    frames = _Frames()
    with ReadAhead(frames, range(2), 0) as now:
        for i, read in now:
            assert [r[0] for r in frames.reads] == list(range(i))  # (read when asked for)
            read()
    assert {name for _, name in frames.reads} == {threading.current_thread().name}


def test_a_run_reading_ahead_skips_a_frame_it_cannot_read_and_gives_the_same_trajectory(tmp_path, kitti07, caplog):
    seq = make_sequence(tmp_path, kitti07, n=8)
    bad = seq / "image_2" / "000004.png"
    bad.unlink()
    bad.write_bytes(b"not a png")
    (seq / "velodyne" / "000004.bin").unlink()  # (with its scan the frame would run without the camera)
    trajectories = {}
    for frames_ahead in (0, 1):
        out = tmp_path / f"ahead{frames_ahead}"
        config = load_config(None, ["run.mode=icp", "kiss_icp.max_threads=1", "run.write_map=false", f"run.read_ahead_frames={frames_ahead}"])
        caplog.clear()
        summary = run(seq, config, out)
        assert summary.frames == 7 and summary.skipped_frames == 1
        assert any("frame 4 skipped" in r.message and "000004.png (frame 4): cannot decode image" in r.message for r in caplog.records)
        trajectories[frames_ahead] = (out / "trajectory_icp.kitti.txt").read_bytes()
        assert len(read_trajectory(out / "trajectory.kitti.txt", "kitti")) == 7
    # The same frames, the same KISS-ICP trajectory to the byte (the fused one, smoothed at the
    # end, moves in its last digits from run to run).
    assert trajectories[0] == trajectories[1]
