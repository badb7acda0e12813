"""An odometry source in a worker process: the same motions as in this process, its log records
here, its failures named by frame, and no worker left behind."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from a2do_slam.config import DatasetConfig, KissIcpConfig, load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.source_worker import InProcess, SourceWorker, SourceWorkerError
from a2do_slam.types import Frame
from backend.kiss_icp_source import KissIcpOdometry


@pytest.fixture(scope="module")
def seq07():
    from tests.conftest import shared_path

    root = shared_path("kitti_odometry_seq07_first10", "sequences", "07")
    return open_sequence(root, DatasetConfig(calib_file=str(root / "calib_with_Tr.txt")))


class FailsAtThirdFrame:
    """A source whose step raises on its third frame."""

    name = "failing"

    def __init__(self):
        self.last_stamp_ns = None
        self.steps = 0

    def step(self, frame: Frame):
        self.steps += 1
        if self.steps == 3:
            raise ValueError("no points to register")
        self.last_stamp_ns = frame.stamp_ns
        return None


def test_worker_gives_the_motions_of_the_source_here(seq07):
    config = KissIcpConfig(max_threads=1)
    here = KissIcpOdometry(config)
    worker = SourceWorker(KissIcpOdometry, (config,))
    try:
        assert worker.name == "icp" and worker.last_stamp_ns is None
        for frame in seq07.frames:
            # Submitted first, collected later: the worker registers while this process works.
            worker.submit(frame)
            expected = here.step(frame)
            got = worker.collect()
            assert worker.last_stamp_ns == here.last_stamp_ns == frame.stamp_ns
            assert worker.compute_s > 0
            if expected is None:
                assert got is None
                continue
            # The same to rounding: KISS-ICP's thread count is its first instance's in a process, so
            # after another test's on every core this one's registration sums in another order.
            np.testing.assert_allclose(got.T_prev_curr, expected.T_prev_curr, rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.covariance, expected.covariance, rtol=1e-9, atol=0)
            assert got.stamp_ns == expected.stamp_ns and got.diagnostics.keys() == expected.diagnostics.keys()
            assert got.diagnostics["source_points"] == expected.diagnostics["source_points"]
    finally:
        worker.close()
    assert worker._process.poll() == 0


def test_workers_on_one_thread_agree_bit_for_bit_whatever_ran_here_before(seq07):
    frames = list(seq07.frames)
    # KISS-ICP on every core here first: in this process a later instance keeps that thread count.
    on_every_core = KissIcpOdometry(KissIcpConfig(max_threads=0))
    for frame in frames[:3]:
        on_every_core.step(frame)
    motions = []
    for _ in range(2):
        worker = SourceWorker(KissIcpOdometry, (KissIcpConfig(max_threads=1),))
        try:
            motions.append([worker.step(frame) for frame in frames])
        finally:
            worker.close()
    for a, b in zip(*motions):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a.T_prev_curr, b.T_prev_curr)
            np.testing.assert_array_equal(a.covariance, b.covariance)


def test_worker_log_records_reach_this_process(seq07, caplog):
    frames = list(seq07.frames)
    worker = SourceWorker(KissIcpOdometry, (KissIcpConfig(max_threads=1),))
    try:
        with caplog.at_level(logging.WARNING):
            worker.step(frames[0])
            assert worker.step(Frame(1, frames[1].stamp_ns, points=np.zeros((0, 4), np.float32))) is None
        # The step's warning, written in the worker, logged here under the source's logger.
        assert [(r.name, r.getMessage()) for r in caplog.records] == [("backend.kiss_icp_source", "kiss-icp: frame 1 has 0 points; skipped")]
        assert worker.last_stamp_ns == frames[0].stamp_ns
    finally:
        worker.close()


def test_worker_failure_names_the_frame_and_the_error(seq07):
    frames = list(seq07.frames)
    worker = SourceWorker(FailsAtThirdFrame)
    try:
        worker.step(frames[0])
        worker.step(frames[1])
        with pytest.raises(SourceWorkerError, match=r"failing worker failed at frame 2: ValueError: no points to register"):
            worker.step(frames[2])
        # The worker ended with its failure: the next frame says so instead of waiting.
        with pytest.raises(SourceWorkerError, match=r"frame 3"):
            worker.step(frames[3])
    finally:
        worker.close()
    assert worker._process.poll() == 0


def test_worker_that_cannot_build_its_source_says_why():
    with pytest.raises(SourceWorkerError, match=r"icp worker failed at starting: AttributeError: .*no attribute"):
        # The worker gets ready while this process goes on: its failure comes at the wait for it.
        SourceWorker(KissIcpOdometry, ("not a config",)).wait_ready()


def test_worker_ends_when_this_side_of_the_pipe_closes():
    # What a run killed midway leaves: the worker reads the end of its pipe and exits.
    worker = SourceWorker(KissIcpOdometry, (KissIcpConfig(),))
    worker._conn.close()
    assert worker._process.wait(30) == 0


def test_collect_needs_a_submitted_frame_and_one_at_a_time(seq07):
    frames = list(seq07.frames)
    worker = SourceWorker(KissIcpOdometry, (KissIcpConfig(),))
    try:
        with pytest.raises(SourceWorkerError, match="nothing submitted"):
            worker.collect()
        worker.submit(frames[0])
        with pytest.raises(SourceWorkerError, match="frame 1 submitted before frame 0 was collected"):
            worker.submit(frames[1])
    finally:
        worker.close()


def test_system_sends_the_next_frame_to_the_worker_once_and_in_order(kitti07, kitti07_run_config, untrained_checkpoint):
    from a2do_slam.pipeline import build_system
    from a2do_slam.recording import NullRecorder

    config = load_config(None, kitti07_run_config + [f"run.checkpoint={untrained_checkpoint}"])
    sequence = open_sequence(kitti07, config.dataset)
    frames = list(sequence.frames)
    system = build_system(sequence, config, NullRecorder())
    learned, icp = system._steppers
    try:
        system.step(frames[0], next_frame=frames[1])
        # KISS-ICP's worker has the next frame; the learned step, here, takes it at its turn.
        assert icp.pending_index == 1 and learned.pending_index is None
        result = system.step(frames[1])
        assert icp.pending_index is None and set(result.motions) == {"learned", "icp"}
        assert result.motions["icp"].stamp_ns == frames[1].stamp_ns
        system.step(frames[2], next_frame=frames[3])
        # A step on another frame than the one sent ahead is refused, not given frame 3's motion.
        with pytest.raises(SourceWorkerError, match="frame 4 submitted before frame 3 was collected"):
            system.step(frames[4])
    finally:
        system.close()


def test_run_with_the_worker_skips_an_unreadable_frame_as_in_process(tmp_path, kitti07, kitti07_run_config, untrained_checkpoint):
    from a2do_slam.pipeline import run
    from tests.test_bad_input import make_sequence

    seq = make_sequence(tmp_path, kitti07, n=8)
    bad = seq / "image_2" / "000004.png"
    bad.unlink()
    bad.write_bytes(b"not a png")
    (seq / "velodyne" / "000004.bin").unlink()  # (with its scan the frame would run without the camera)
    for worker in ("true", "false"):
        config = load_config(None, kitti07_run_config + [f"run.checkpoint={untrained_checkpoint}", f"kiss_icp.worker_process={worker}"])
        summary = run(seq, config, tmp_path / worker)
        assert summary.frames == 7 and summary.skipped_frames == 1
    # The frame after the unreadable one was the one sent ahead: the same motions either way.
    for name in ("trajectory_icp.kitti.txt", "trajectory_learned.kitti.txt"):
        assert (tmp_path / "true" / name).read_bytes() == (tmp_path / "false" / name).read_bytes(), name


def test_in_process_source_is_stepped_at_collect(seq07):
    frame = next(iter(seq07.frames))
    stepped = InProcess(FailsAtThirdFrame())
    stepped.submit(frame)
    assert stepped.source.steps == 0  # nothing done before collect
    assert stepped.collect() is None and stepped.source.steps == 1
    assert stepped.name == "failing" and stepped.last_stamp_ns == frame.stamp_ns
    # Nothing starts ahead here: the next frame waits for its own submit.
    stepped.submit_ahead(frame)
    assert stepped.pending_index is None and stepped.source.steps == 1


def test_run_with_kiss_icp_in_its_worker_writes_the_same_trajectories(tmp_path, kitti07, kitti07_run_config, untrained_checkpoint):
    import torch

    from a2do_slam.pipeline import run, usable_cores

    threads, cores = torch.get_num_threads(), usable_cores()
    torch.set_num_threads(cores)
    threads_in_run = {}
    try:
        for worker in ("true", "false"):
            config = load_config(None, kitti07_run_config + [f"run.checkpoint={untrained_checkpoint}", f"kiss_icp.worker_process={worker}"])
            progress = lambda *_: threads_in_run.setdefault(worker, torch.get_num_threads())  # noqa: E731
            summary = run(kitti07, config, tmp_path / worker, progress=progress)
            stages = summary.timing["stages_ms"]
            assert set(stages) >= {"learned", "icp", "odometry"} and summary.timing["frame_ms"]["median"] >= stages["odometry"]["median"]
            # torch left as it was found.
            assert torch.get_num_threads() == cores
    finally:
        torch.set_num_threads(threads)
    # Beside the worker, torch takes half the cores (where there are two or more).
    assert threads_in_run == {"true": max(cores // 2, 1), "false": cores}
    for name in ("trajectory_icp.kitti.txt", "trajectory_learned.kitti.txt", "trajectory.tum.txt"):
        assert (tmp_path / "true" / name).read_bytes() == (tmp_path / "false" / name).read_bytes(), name


@pytest.fixture
def kitti07_run_config(kitti07, oxts07, kitti_gt_poses) -> list[str]:
    return [
        f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}", f"dataset.oxts_dir={oxts07}", f"dataset.gt_file={kitti_gt_poses / '07.txt'}",
        "run.record_mcap=false", "run.write_map=false", "kiss_icp.max_threads=1",
    ]


def test_kiss_icp_has_its_worker_only_beside_the_learned_step(kitti07, kitti07_run_config, untrained_checkpoint):
    from a2do_slam.pipeline import build_sources

    config = load_config(None, kitti07_run_config + [f"run.checkpoint={untrained_checkpoint}"])
    sequence = open_sequence(kitti07, config.dataset)
    alone = build_sources(sequence, config.model_copy(update={"run": config.run.model_copy(update={"mode": "icp"})}))
    assert [type(s) for s in alone] == [KissIcpOdometry]
    both = build_sources(sequence, config)
    try:
        assert [s.name for s in both] == ["learned", "icp"] and isinstance(both[1], SourceWorker)
    finally:
        both[1].close()
