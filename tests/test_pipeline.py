"""The run: end to end on simulated drives and the real KITTI 07 snippet, MCAP read back, crash
safety under SIGKILL."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from a2do_slam.config import load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import ConfigError
from a2do_slam.metrics import evaluate
from a2do_slam import geometry
from a2do_slam.pipeline import run
from a2do_slam.pointcloud_io import read_ply
from a2do_slam.recording_reader import read_messages, summarize_recording
from a2do_slam.simulation.provenance import simulator_digest
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_kitti_times, read_trajectory
from tests.conftest import restore_sigint, wait_until

FRAMES = 30


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "drive"
    return simulate(SCENARIOS["Town05_dynamic_foggy_noon"], FRAMES, 4, out, workers=1, camera_scale=0.4)


@pytest.fixture(scope="module")
def default_run(drive, untrained_checkpoint, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "default"
    config = load_config(None, [f"run.checkpoint={untrained_checkpoint}"])
    run(drive, config, out)
    return out


def test_default_run_writes_every_output_consistently(default_run, drive):
    names = ["config.yaml", "run.log", "run.mcap", "map.ply", "metrics.json", "timing.json", "diagnostics.jsonl", "ground_truth.tum.txt"]
    for source in ("", "_learned", "_icp"):
        names += [f"trajectory{source}.kitti.txt", f"trajectory{source}.tum.txt"]
    for name in names:
        assert (default_run / name).is_file(), name
    stamps_ns = read_kitti_times(drive / "times.txt")
    for source in ("", "_learned", "_icp"):
        kitti = read_trajectory(default_run / f"trajectory{source}.kitti.txt", "kitti")
        tum = read_trajectory(default_run / f"trajectory{source}.tum.txt", "tum")
        assert len(kitti) == len(tum) == FRAMES
        np.testing.assert_array_equal(tum.stamps_ns, stamps_ns)
        np.testing.assert_allclose(kitti.poses_T_world_body, tum.poses_T_world_body, atol=1e-6)
    # The resolved config reloads to the config that ran.
    assert load_config(default_run / "config.yaml").run.mode == "imu_learned_icp"
    timing = json.loads((default_run / "timing.json").read_text())
    assert timing["frames"] == FRAMES and set(timing["stages_ms"]) >= {"read", "learned", "icp", "smoother", "record"}
    assert timing["model"]["size"] == "compact"
    # The simulated IMU's samples carry its calibration's noise: the smoother keeps the calibration's.
    noise = timing["imu_noise"]
    assert noise["taken_from"] == {"gyro": "calibration", "accelerometer": "calibration"} and noise["used"] == noise["calibration"]
    assert noise["stream"]["accel_noise_density_m_s2_sqrt_hz"] == pytest.approx(noise["calibration"]["accel_noise_density_m_s2_sqrt_hz"], rel=0.15)
    diagnostics = [json.loads(line) for line in (default_run / "diagnostics.jsonl").read_text().splitlines()]
    assert [d["index"] for d in diagnostics] == list(range(FRAMES))
    # The cross-check's tally per source is its decisions frame by frame.
    for name in ("learned", "icp"):
        tally = timing["crosscheck"][name]
        given = [d for d in diagnostics if name in d["sources"]]
        assert tally["motions"] == len(given) == FRAMES - 1
        assert tally["dropped"] == sum(name in d["crosscheck"]["dropped"] for d in given)
        assert tally["downweighted"] == sum(name in d["crosscheck"]["downweighted"] for d in given)
        assert tally["as_given"] + tally["downweighted"] + tally["dropped"] == tally["motions"]
    assert all(set(d["learned"]["keep_prob"]) == {"lidar", "visual", "imu"} for d in diagnostics[1:])


def test_metrics_equal_evaluate_on_the_written_files(default_run):
    metrics = json.loads((default_run / "metrics.json").read_text())
    assert set(metrics["sources"]) == {"fused", "learned", "icp"}
    # Each odometry source's confidence beside its accuracy, as the comparison computes it from the files.
    from a2do_slam.coverage import coverage

    for name in ("learned", "icp"):
        assert metrics["sources"][name]["coverage"] == coverage(default_run, name)
        assert metrics["sources"][name]["coverage"]["motions"] == FRAMES - 1
    assert "coverage" not in metrics["sources"]["fused"]
    # The figures name the render they came from.
    assert metrics["provenance"]["simulator_digest"] == simulator_digest() and metrics["provenance"]["seed"] == 4
    traj_ref = read_trajectory(default_run / "ground_truth.tum.txt", "tum")
    for source, stem in (("fused", "trajectory"), ("icp", "trajectory_icp")):
        expected = evaluate(traj_ref, read_trajectory(default_run / f"{stem}.tum.txt", "tum"))
        assert metrics["sources"][source]["ape_rmse_m"] == pytest.approx(expected["ape_rmse_m"], rel=1e-6)
        assert metrics["sources"][source]["rpe_trans_m"] == pytest.approx(expected["rpe_trans_m"], rel=1e-6)
    # KISS-ICP on a clean 30-frame simulated drive stays within a metre.
    assert metrics["sources"]["icp"]["ape_rmse_m"] < 1.0


def test_mcap_reads_back_with_the_protobuf_decoders(default_run):
    summary = summarize_recording(default_run / "run.mcap")
    assert summary["complete"]
    topics = summary["topics"]
    for topic in ("/fused/pose", "/learned/pose", "/icp/pose", "/gt/pose", "/lidar/points", "/camera/image", "/backend/crosscheck", "/backend/timing"):
        assert topics[topic]["messages"] == FRAMES, topic
    assert topics["/frontend/keep"]["messages"] == FRAMES - 1
    assert topics["/fused/path"]["messages"] == 1
    assert topics["/map"]["messages"] >= 1
    assert topics["/tf"]["schema"] == "foxglove.FrameTransform"
    assert summary["metadata"]["a2do_slam"]["mode"] == "imu_learned_icp"
    last = {}
    poses = []
    map_points = 0
    for topic, schema, stamp, msg in read_messages(default_run / "run.mcap"):
        assert stamp >= last.get(topic, 0), f"{topic} out of order"
        last[topic] = stamp
        if topic == "/fused/pose":
            assert schema == "foxglove.PoseInFrame" and msg.frame_id == "world"
            assert msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos == stamp
            poses.append([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
        if topic == "/lidar/points":
            assert schema == "foxglove.PointCloud" and len(msg.data) == msg.point_stride * (len(msg.data) // msg.point_stride) > 0
        if topic == "/camera/image":
            assert msg.format == "jpeg" and msg.data[:2] == b"\xff\xd8"
        if topic == "/backend/crosscheck":
            assert isinstance(msg, dict) and "accepted" in msg
        if topic == "/map":
            map_points += len(msg.data) // msg.point_stride
    # The map's tiles together are the map written to map.ply.
    assert map_points == len(read_ply(default_run / "map.ply")[0])
    online = read_trajectory(default_run / "trajectory_learned.tum.txt", "tum")
    assert len(poses) == FRAMES and np.all(np.isfinite(poses))
    assert len(online) == FRAMES


def test_map_ply_reads_in_trimesh(default_run):
    import trimesh

    xyz, _ = read_ply(default_run / "map.ply")
    cloud = trimesh.load(default_run / "map.ply")
    assert len(cloud.vertices) == len(xyz) > 1000
    np.testing.assert_allclose(np.asarray(cloud.vertices), xyz, atol=1e-4)


@pytest.mark.parametrize("mode,sources", [("learned", {"fused", "learned"}), ("icp", {"fused", "icp"}), ("imu_learned", {"fused", "learned"})])
def test_every_mode_runs(mode, sources, drive, untrained_checkpoint, tmp_path):
    config = load_config(None, [f"run.mode={mode}", f"run.checkpoint={untrained_checkpoint}", "dataset.max_frames=12", "run.record_mcap=false"])
    summary = run(drive, config, tmp_path / mode)
    assert summary.frames == 12
    assert set(summary.metrics["sources"]) == sources
    assert not (tmp_path / mode / "run.mcap").exists()
    if mode == "icp":
        # Without IMU and with one source the fused trajectory is that source's composition.
        fused = read_trajectory(tmp_path / mode / "trajectory.kitti.txt", "kitti").poses_T_world_body
        icp = read_trajectory(tmp_path / mode / "trajectory_icp.kitti.txt", "kitti").poses_T_world_body
        np.testing.assert_allclose(fused[:, :3, 3], icp[:, :3, 3], atol=1e-3)


def drive_part(drive: Path, out: Path, kept: list[int]) -> Path:
    """The drive's folder with only the `kept` frames' files (links)."""
    out.mkdir()
    for name in ("calib.txt", "times.txt", "poses.txt", "imu.csv", "scenario.json"):
        (out / name).symlink_to(drive / name)
    for folder, suffix in (("velodyne", ".bin"), ("image_2", ".png")):
        (out / folder).mkdir()
        for i in kept:
            (out / folder / f"{i:06d}{suffix}").symlink_to(drive / folder / f"{i:06d}{suffix}")
    return out


def test_frames_numbered_from_later_and_with_a_gap_get_their_own_ground_truth(drive, tmp_path, caplog):
    # A KITTI folder whose files begin at 000003 and lack 000010: frame numbers are not places.
    kept = [i for i in range(3, FRAMES) if i != 10]
    part = drive_part(drive, tmp_path / "part", kept)
    config = load_config(None, ["run.mode=icp", "run.record_mcap=false", "run.write_map=false"])
    summary = run(part, config, tmp_path / "run")
    # The KITTI files cannot say which frame a line is: the run says so.
    assert "line i of the KITTI trajectory files is the i-th processed frame" in caplog.text
    assert "line i of the KITTI" in (tmp_path / "run" / "run.log").read_text()
    gt = read_trajectory(tmp_path / "run" / "ground_truth.tum.txt", "tum")
    truth = open_sequence(drive).ground_truth
    np.testing.assert_array_equal(gt.stamps_ns, truth.stamps_ns[kept])
    np.testing.assert_allclose(gt.poses_T_world_body[:, :3, 3], truth.poses_T_world_body[kept, :3, 3], atol=1e-6)
    estimate = read_trajectory(tmp_path / "run" / "trajectory_icp.tum.txt", "tum")
    np.testing.assert_array_equal(estimate.stamps_ns, truth.stamps_ns[kept])
    expected = evaluate(Trajectory(truth.poses_T_world_body[kept], truth.stamps_ns[kept]), estimate)
    assert summary.metrics["sources"]["icp"]["ape_rmse_m"] == pytest.approx(expected["ape_rmse_m"], rel=1e-6)


def test_first_frame_runs_the_drive_from_there_as_a_folder_that_begins_there(drive, tmp_path):
    overrides = ["run.mode=icp", "run.record_mcap=false", "run.write_map=false"]
    window = run(drive, load_config(None, overrides + ["dataset.first_frame=4", "dataset.max_frames=12"]), tmp_path / "window")
    folder = run(drive_part(drive, tmp_path / "part", list(range(4, 16))), load_config(None, overrides), tmp_path / "folder")
    assert window.frames == folder.frames == 12
    assert "imu_noise" not in window.timing  # mode icp: no IMU in the smoother, no noise chosen for it
    estimates = [read_trajectory(tmp_path / name / "trajectory_icp.tum.txt", "tum") for name in ("window", "folder")]
    np.testing.assert_array_equal(estimates[0].stamps_ns, read_kitti_times(drive / "times.txt")[4:16])
    np.testing.assert_array_equal(estimates[0].stamps_ns, estimates[1].stamps_ns)
    np.testing.assert_allclose(estimates[0].poses_T_world_body, estimates[1].poses_T_world_body, atol=1e-9)
    assert window.metrics["sources"]["icp"]["ape_rmse_m"] == pytest.approx(folder.metrics["sources"]["icp"]["ape_rmse_m"], rel=1e-9)
    with pytest.raises(ConfigError, match=r"dataset.first_frame: 30, but the sequence has 30 frames"):
        run(drive, load_config(None, overrides + ["dataset.first_frame=30"]), tmp_path / "beyond")
    assert not (tmp_path / "beyond").exists()


def wait_for_lines(proc: subprocess.Popen, path: Path, lines: int, timeout_s: float = 240) -> None:
    """Until the running `proc` has written `lines` lines to `path` (or has ended, or the time is up)."""
    wait_until(proc, lambda: path.is_file() and len(path.read_text().splitlines()) >= lines, timeout_s)


def test_sigkill_midway_leaves_readable_outputs(drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "a2do_slam.cli", "run", str(drive), "--out", str(out), "--set", f"run.checkpoint={untrained_checkpoint}", "--set", "run.mcap_chunk_bytes=32768"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    kitti = out / "trajectory.kitti.txt"
    wait_for_lines(proc, kitti, 12)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    lines = kitti.read_text().splitlines()
    assert 12 <= len(lines) < FRAMES
    traj = read_trajectory(kitti, "kitti")  # every line written is whole
    assert np.all(np.isfinite(traj.poses_T_world_body))
    tum = read_trajectory(out / "trajectory.tum.txt", "tum")
    assert len(tum) >= len(traj) - 1
    summary = summarize_recording(out / "run.mcap")
    assert not summary["complete"]
    assert summary["topics"]["/fused/pose"]["messages"] >= 5
    decoded = [msg for _, _, _, msg in read_messages(out / "run.mcap", topics={"/fused/pose"})]
    assert all(np.isfinite(m.pose.position.x) for m in decoded)
    assert "mode imu_learned_icp" in (out / "run.log").read_text()
    assert not (out / "metrics.json").exists()
    # `info` on the folder says the run did not finish, and what its recording holds.
    info = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "info", str(out)], capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert info.stdout.startswith(f"{out}: the run did not finish (no timing.json); run.log ends: ")
    assert "MCAP recording" in info.stdout and "/fused/pose" in info.stdout


def test_a_run_into_an_earlier_runs_folder_leaves_none_of_that_runs_files(drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "again"
    first = ["dataset.max_frames=8", f"run.checkpoint={untrained_checkpoint}"]
    run(drive, load_config(None, first), out)
    (out / "keep.png").write_bytes(b"a plot of the first run")
    (out / "notes.txt").write_text("the user's own file")
    (out / "scans").mkdir()
    (out / "scans" / "map.f32").write_bytes(b"a killed run's scan store")
    assert (out / "trajectory_learned.tum.txt").is_file() and (out / "run.mcap").is_file()
    # The second run, another mode and without a recording: nothing of the first may pass for its own.
    summary = run(drive, load_config(None, ["dataset.max_frames=6", "run.mode=icp", "run.record_mcap=false", "run.write_map=false"]), out)
    assert summary.frames == 6
    for name in ("trajectory_learned.tum.txt", "trajectory_learned.kitti.txt", "keep.png", "run.mcap", "map.ply", "scans"):
        assert not (out / name).exists(), name
    assert (out / "notes.txt").read_text() == "the user's own file"
    log_text = (out / "run.log").read_text()
    assert log_text.count(" frames, mode ") == 1 and "mode icp" in log_text and "removed first" in log_text
    assert len(read_trajectory(out / "trajectory.tum.txt", "tum")) == 6
    assert json.loads((out / "timing.json").read_text())["sources"] == ["icp"]
    assert set(json.loads((out / "metrics.json").read_text())["sources"]) == {"fused", "icp"}
    # A folder that is the dataset, or holds it as a run's file, is refused before anything goes.
    with pytest.raises(ConfigError, match="would overwrite the dataset"):
        run(drive, load_config(None, ["run.mode=icp", "dataset.max_frames=4"]), drive)
    assert (drive / "times.txt").is_file()


def test_a_run_without_map_or_loops_keeps_no_scans_and_finds_the_same_trajectory(drive):
    # With neither the map nor the loop search, no scan is deskewed or kept; the poses are unchanged.
    from a2do_slam.pipeline import build_system

    sequence = open_sequence(drive)
    poses, kept = {}, {}
    for write_map in (True, False):
        config = load_config(None, ["run.mode=icp", "kiss_icp.max_threads=1", f"run.write_map={str(write_map).lower()}"])
        system = build_system(sequence, config, recorder=None)
        try:
            poses[write_map] = np.array([system.step(sequence[i]).T_world_body for i in range(8)])
            kept[write_map] = len(system.keyframe_map)
        finally:
            system.close()
    assert kept == {True: 8, False: 0}
    # To rounding: TBB's thread count is the first KISS-ICP's of the process, which in the suite
    # can be every core (the last bits then move from run to run, bench.reruns).
    np.testing.assert_allclose(poses[True], poses[False], rtol=0, atol=1e-12)


@pytest.mark.parametrize(("stop", "status", "said"), [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_ctrl_c_or_a_kill_midway_says_so_and_leaves_readable_outputs(stop, status, said, drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "a2do_slam.cli", "run", str(drive), "--out", str(out), "--set", f"run.checkpoint={untrained_checkpoint}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore_sigint)
    kitti = out / "trajectory.kitti.txt"
    wait_for_lines(proc, kitti, 8)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(stop)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == status
    assert "Traceback" not in stderr and f"{said}: {out} holds the frames done" in stderr
    done = len(read_trajectory(kitti, "kitti"))
    assert 8 <= done < FRAMES
    last = (out / "run.log").read_text().splitlines()[-1]
    counted = re.search(rf"run stopped: {re.escape(said)} after (\d+) of {FRAMES} frames$", last)
    assert counted, last
    # The signal can land between a frame's trajectory line and its count.
    assert int(counted.group(1)) in (done - 1, done)
    assert summarize_recording(out / "run.mcap")["complete"]  # closed on the way out
    assert not (out / "timing.json").exists()


def test_ctrl_c_in_a_comparison_stops_its_runs_and_begins_no_other(drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "report"
    cmd = [
        sys.executable, "-m", "a2do_slam.cli", "compare", str(drive), "--out", str(out), "--methods", "fused,a2do-lvio,kiss-icp",
        "--model", f"lvio={untrained_checkpoint}", "--jobs", "2",
    ]
    # A terminal's Ctrl-C goes to every process of the job: the comparison and its workers.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore_sigint, start_new_session=True)
    runs = out / "runs" / drive.name
    # Sent as soon as both runs have begun (their first lines). The network's alone is the
    # quicker: on a loaded machine it can finish (30 frames in 1.3 s) before the fused run, which
    # starts KISS-ICP's worker first, has a line, and its worker then begins the third run.
    under_way = [runs / "fused" / "trajectory.kitti.txt", runs / "a2do-lvio" / "trajectory.kitti.txt"]
    wait_until(proc, lambda: all(p.is_file() and p.read_text().strip() for p in under_way))
    assert proc.poll() is None, "the comparison ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in stderr
    assert f"interrupted: no report written; the runs so far are in {out / 'runs'}" in stderr

    def stopped(method: str) -> bool:
        last = (runs / method / "run.log").read_text().splitlines()[-1]
        return re.search(rf"run stopped: interrupted after \d+ of {FRAMES} frames$", last) is not None

    assert stopped("fused")
    if (runs / "a2do-lvio" / "timing.json").exists():  # it finished before the Ctrl-C: the third run was under way, and stopped
        assert stopped("kiss-icp")
    else:
        assert stopped("a2do-lvio")
        assert not (runs / "kiss-icp" / "run.log").exists()  # handed to a worker, not begun
    assert not (out / "report.md").exists() and not (out / "metrics.json").exists()


def test_a_kill_of_the_comparison_alone_stops_its_runs_under_way(drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "report"
    cmd = [
        sys.executable, "-m", "a2do_slam.cli", "compare", str(drive), "--out", str(out), "--methods", "fused,a2do-lvio,kiss-icp",
        "--model", f"lvio={untrained_checkpoint}", "--jobs", "2",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    runs = out / "runs" / drive.name
    # Sent once both runs have begun: the fused one (the slowest) is then always under way; the
    # network's alone may finish first, and its worker then begin KISS-ICP's run.
    under_way = [runs / "fused" / "trajectory.kitti.txt", runs / "a2do-lvio" / "trajectory.kitti.txt"]
    wait_until(proc, lambda: all(p.is_file() and p.read_text().strip() for p in under_way))
    assert proc.poll() is None, "the comparison ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)  # the comparison's process only: its workers are not sent it
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "Traceback" not in stderr, stderr
    assert f"terminated (SIGTERM): no report written; the runs so far are in {out / 'runs'}" in stderr
    stopped = rf"run stopped: interrupted after \d+ of {FRAMES} frames$"
    last = (runs / "fused" / "run.log").read_text().splitlines()[-1]
    assert re.search(stopped, last), last
    assert not (runs / "fused" / "timing.json").exists()
    for method in ("a2do-lvio", "kiss-icp"):
        # Each other run stopped too, or had finished before the signal, or never began.
        if (runs / method / "run.log").exists() and not (runs / method / "timing.json").exists():
            last = (runs / method / "run.log").read_text().splitlines()[-1]
            assert re.search(stopped, last), (method, last)
    assert not (out / "report.md").exists()


@pytest.fixture
def kitti07_config(kitti07, oxts07, kitti_gt_poses) -> list[str]:
    return [
        f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}", f"dataset.oxts_dir={oxts07}", f"dataset.gt_file={kitti_gt_poses / '07.txt'}",
    ]


@pytest.mark.parametrize("mode", ["learned", "icp", "imu_learned", "imu_learned_icp"])
def test_kitti07_with_oxts_runs_in_every_mode(mode, kitti07, kitti07_config, untrained_checkpoint, tmp_path):
    config = load_config(None, kitti07_config + [f"run.mode={mode}", f"run.checkpoint={untrained_checkpoint}"])
    summary = run(kitti07, config, tmp_path / mode)
    assert summary.frames == 10
    out = tmp_path / mode
    for name in ("trajectory.kitti.txt", "trajectory.tum.txt", "run.mcap", "map.ply", "metrics.json", "timing.json", "config.yaml"):
        assert (out / name).is_file(), name
    assert summarize_recording(out / "run.mcap")["topics"]["/fused/pose"]["messages"] == 10
    metrics = json.loads((out / "metrics.json").read_text())
    if "icp" in mode:
        # KISS-ICP on 10 real frames (about 10 m): well under a metre of APE.
        assert metrics["sources"]["icp"]["ape_rmse_m"] < 0.5


def test_kitti07_without_its_oxts_takes_the_learned_rotation_from_the_scans(kitti07, kitti_gt_poses, tmp_path, caplog):
    # A KITTI odometry folder as distributed, without an IMU: the shipped model's rotation is the
    # gyro's, so the scans give it (before: none, the identity each step, APE 0.139 m and 0.121 m fused).
    overrides = [f"dataset.calib_file={kitti07 / 'calib_with_Tr.txt'}", f"dataset.gt_file={kitti_gt_poses / '07.txt'}", "run.record_mcap=false", "run.write_map=false"]
    summary = run(kitti07, load_config(None, overrides + ["run.mode=learned"]), tmp_path / "learned")
    assert "frame 1: no gyro samples covering the step: the learned odometry takes its rotation from the LiDAR's scans" in caplog.text
    rows = [json.loads(line) for line in (tmp_path / "learned" / "diagnostics.jsonl").read_text().splitlines()]
    assert [r["learned"]["rotation_from"] for r in rows[1:]] == ["lidar"] * 9
    assert summary.metrics["sources"]["learned"]["ape_rmse_m"] < 0.03  # 0.007 measured
    fused = run(kitti07, load_config(None, overrides), tmp_path / "default")
    assert fused.metrics["sources"]["fused"]["ape_rmse_m"] < 0.03  # 0.006 measured
    assert fused.timing["crosscheck"]["learned"]["as_given"] == 9  # it agrees with KISS-ICP now
    from a2do_slam.info import format_summary, summarize_sequence

    summary_text = format_summary(summarize_sequence(open_sequence(kitti07, load_config(None, overrides).dataset)))
    assert "  imu: none; the learned odometry, whose rotation is the gyro's, takes it from the LiDAR's scans" in summary_text


def test_without_a_gyro_and_a_lidar_the_learned_rotation_is_the_cameras(kitti07, kitti_gt_poses, tmp_path, caplog):
    # KITTI 07's images alone: the VIO's rotation is the gyro's, and the camera gives it instead
    # (learned APE 0.053 m; 0.285 m before, with no rotation at all).
    images = tmp_path / "images"
    images.mkdir()
    for name in ("image_2", "times.txt"):
        (images / name).symlink_to(kitti07 / name)
    (images / "calib.txt").symlink_to(kitti07 / "calib_with_Tr.txt")
    overrides = ["run.mode=learned", "run.record_mcap=false", "run.write_map=false"]
    summary = run(images, load_config(None, overrides + [f"dataset.gt_file={kitti_gt_poses / '07.txt'}"]), tmp_path / "run")
    assert "no gyro samples covering the step and no LiDAR alignment: the learned odometry takes its rotation from the camera" in caplog.text
    rows = [json.loads(line) for line in (tmp_path / "run" / "diagnostics.jsonl").read_text().splitlines()][1:]
    assert {r["learned"]["rotation_from"] for r in rows} == {"camera"}
    assert all(r["learned"]["camera_rotation"]["inliers"] > 900 for r in rows)
    assert all(max(r["sigmas"]["learned"][:3]) < 0.01 for r in rows)  # the camera's sigma, not the unknown rotation's
    assert summary.metrics["sources"]["learned"]["ape_rmse_m"] < 0.15
    from a2do_slam.info import format_summary, summarize_sequence

    assert "  imu: none; the learned odometry, whose rotation is the gyro's, takes it from the camera" in format_summary(summarize_sequence(open_sequence(images)))


def test_without_a_gyro_a_lidar_and_a_camera_rotation_the_learned_rotation_is_unknown_to_the_smoother(kitti07, tmp_path, caplog):
    # Black images: nothing to track, so no rotation at all, and a sigma that says so.
    images = tmp_path / "black"
    (images / "image_2").mkdir(parents=True)
    for i in range(4):
        cv2.imwrite(str(images / "image_2" / f"{i:06d}.png"), np.zeros((376, 1241, 3), np.uint8))
    (images / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(4)))
    (images / "calib.txt").symlink_to(kitti07 / "calib_with_Tr.txt")
    run(images, load_config(None, ["run.mode=learned", "run.record_mcap=false", "run.write_map=false"]), tmp_path / "run")
    assert "no gyro samples covering the step, no LiDAR alignment and no camera rotation: the learned odometry has no rotation there (its sigma set to 0.5 rad)" in caplog.text
    rows = [json.loads(line) for line in (tmp_path / "run" / "diagnostics.jsonl").read_text().splitlines()][1:]
    assert {r["learned"]["rotation_from"] for r in rows} == {"none"}
    assert all(r["sigmas"]["learned"][:3] == pytest.approx([0.5, 0.5, 0.5]) for r in rows)


def test_cli_run_and_info(drive, untrained_checkpoint, tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "a2do_slam.cli"]
    done = subprocess.run(cmd + ["run", str(drive), "--out", str(out), "--set", f"run.checkpoint={untrained_checkpoint}", "--set", "dataset.max_frames=8"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "results:" in done.stdout
    pngs = ("trajectories.png", "errors.png", "keep.png", "map_bev.png")
    assert "plots:   " + "  ".join(str(out / p) for p in pngs) in done.stdout
    assert re.search(r"  cross-check: learned \d+ as given, \d+ down-weighted, \d+ dropped of 7; icp ", done.stdout)
    assert re.search(r"  learned  APE \d+\.\d{3} m  t_rel .*  steps' errors inside 1 / 2 sigma \d+ / \d+ % \(Gaussian 68 / 95\)", done.stdout)
    assert all((out / p).stat().st_size > 10_000 for p in pngs)
    info = subprocess.run(cmd + ["info", str(out / "run.mcap")], capture_output=True, text=True)
    assert info.returncode == 0 and "/fused/pose" in info.stdout and "complete" in info.stdout
    of_folder = subprocess.run(cmd + ["info", str(out)], capture_output=True, text=True)  # the run's folder: its end, then its recording
    assert of_folder.returncode == 0 and of_folder.stdout.endswith(info.stdout)
    assert of_folder.stdout.startswith("8 frames in ") and "  cross-check: learned " in of_folder.stdout
    as_json = json.loads(subprocess.run(cmd + ["info", str(out), "--json"], capture_output=True, text=True).stdout)
    assert as_json["run"]["timing"]["frames"] == 8 and as_json["recording"]["complete"]
    bad = subprocess.run(cmd + ["run", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode != 0 and "nowhere" in bad.stderr and "Traceback" not in bad.stderr
    bad_mode = subprocess.run(cmd + ["run", str(drive), "--out", str(tmp_path / "y"), "--set", "run.mode=magic"], capture_output=True, text=True)
    assert bad_mode.returncode != 0 and "run.mode" in bad_mode.stderr and "Traceback" not in bad_mode.stderr


def test_run_with_loop_closure_on_logs_its_candidates(drive, untrained_checkpoint, tmp_path):
    config = load_config(None, ["run.mode=icp", "loops.enabled=true", "loops.keyframe_every=1", "loops.min_separation_s=0.5", "loops.search_radius_m=100", "dataset.max_frames=20"])
    summary = run(drive, config, tmp_path / "loops")
    assert summary.metrics["loops"]["candidates"] > 0
    assert summary.metrics["loops"]["accepted"] == 0  # a 20-frame drive along one street has no revisit
    topics = summarize_recording(tmp_path / "loops" / "run.mcap")["topics"]
    assert topics["/backend/loops"]["messages"] == summary.metrics["loops"]["candidates"]
    assert "loops" in json.loads((tmp_path / "loops" / "timing.json").read_text())["stages_ms"]


def test_long_drive_mode_writes_a_map_on_the_scene_surfaces(drive, tmp_path):
    """Bounded smoother (8 keyframes in iSAM2), scans on disk, loops on, the map in the camera's
    colours: every pose is written, the working scan files are gone, and the map lies on the
    town's true meshes (median distance under two map voxels; moving cars and fog returns are in
    the map but not in the meshes)."""
    import trimesh

    from a2do_slam.simulation.writer import build_world

    from a2do_slam.plots import plot_map

    config = load_config(None, ["run.mode=icp", "smoother.window_keyframes=8", "run.scans_to_disk=true", "loops.enabled=true", "run.record_mcap=false", "run.map_colors=true"])
    summary = run(drive, config, tmp_path / "long")
    assert summary.frames == FRAMES and len(read_trajectory(tmp_path / "long" / "trajectory.tum.txt", "tum")) == FRAMES
    assert not (tmp_path / "long" / "scans").exists()
    map_xyz, map_rgb = read_ply(tmp_path / "long" / "map.ply")
    assert map_rgb is not None and len(map_rgb) == len(map_xyz) and map_rgb.std(axis=0).min() > 5.0
    assert plot_map(tmp_path / "long").is_file()
    # The run's world is the estimate's; its ground-truth file and the simulated world's LiDAR pose
    # at the first frame give the way into the town's.
    gt_run = read_trajectory(tmp_path / "long" / "ground_truth.tum.txt", "tum").poses_T_world_body
    world = build_world(SCENARIOS["Town05_dynamic_foggy_noon"], FRAMES, 4)
    T_town_run = world.T_world_lidar(world.stamps_ns[:1])[0] @ geometry.inverse(gt_run[0])
    town = world.town
    sample = geometry.transform_points(T_town_run, map_xyz[np.random.default_rng(0).choice(len(map_xyz), 3000, replace=False)])
    # Only the triangles near the drive: the query then builds a small tree.
    centroids = town.triangles.mean(axis=1)
    near = np.linalg.norm(centroids[:, :2] - sample[:, :2].mean(axis=0), axis=1) < 150.0 + np.linalg.norm(np.ptp(town.triangles, axis=1), axis=1)
    mesh = trimesh.Trimesh(town.triangles[near].reshape(-1, 3), np.arange(3 * near.sum()).reshape(-1, 3), process=False)
    _, distance_m, _ = trimesh.proximity.closest_point(mesh, sample)
    print(f"map: {len(map_xyz)} points, distance to the meshes median {np.median(distance_m):.3f} m, p90 {np.percentile(distance_m, 90):.3f} m")
    assert np.median(distance_m) < 2 * config.run.map_voxel_m


def test_a_ros2_bag_of_the_drive_runs_like_the_drive(drive, untrained_checkpoint, tmp_path):
    """The bag reader feeds the run: KISS-ICP on the bag equals KISS-ICP on the folder."""
    from a2do_slam.datasets.bag_writer import write_sequence_bag

    bag = write_sequence_bag(open_sequence(drive), tmp_path / "drive_bag", storage="mcap")
    overrides = ["run.mode=icp", "run.record_mcap=false", "dataset.max_frames=15"]
    from_bag = run(bag, load_config(None, overrides + ["dataset.kind=bag"]), tmp_path / "bag")
    from_folder = run(drive, load_config(None, overrides), tmp_path / "folder")
    assert from_bag.frames == from_folder.frames == 15
    a = read_trajectory(tmp_path / "bag" / "trajectory.tum.txt", "tum")
    b = read_trajectory(tmp_path / "folder" / "trajectory.tum.txt", "tum")
    np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)
    np.testing.assert_allclose(a.poses_T_world_body[:, :3, 3], b.poses_T_world_body[:, :3, 3], atol=0.05)
    assert from_bag.metrics["sources"]["icp"]["ape_rmse_m"] < 1.0


def test_run_plots_are_written(default_run):
    from a2do_slam.plots import plot_run

    paths = plot_run(default_run)
    assert [p.name for p in paths] == ["trajectories.png", "errors.png", "keep.png", "map_bev.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_backend_replay_gives_the_run_again(default_run, drive):
    """bench.backend_replay rebuilds the run's motions from its trajectories, sigmas and
    correlations and feeds them to a fresh smoother: with the run's settings its trajectory is
    the run's. Without the correlations (runs recorded before them: diagonal covariances) it is
    not: KISS-ICP's cross terms moved this short drive by 0.18 m."""
    from a2do_slam.types import Motion
    from bench.backend_replay import recorded_motions, replay

    stamps_ns, motions = recorded_motions(default_run, ["learned", "icp"])
    assert len(stamps_ns) == FRAMES and all(len(step) == 2 for step in motions[1:])
    replayed = replay(open_sequence(drive), stamps_ns, motions, False, [])
    fused = read_trajectory(default_run / "trajectory.tum.txt")
    np.testing.assert_array_equal(replayed.stamps_ns, fused.stamps_ns)
    np.testing.assert_allclose(replayed.positions_xyz, fused.positions_xyz, atol=1e-6)
    diagonal = [[Motion(m.T_prev_curr, np.diag(np.diag(m.covariance)), m.source, m.stamp_ns) for m in step] for step in motions]
    without_correlations = replay(open_sequence(drive), stamps_ns, diagonal, False, [])
    assert np.linalg.norm(without_correlations.positions_xyz - fused.positions_xyz, axis=1).max() > 0.05
    # Another setting gives another trajectory: the replay runs the settings it is given.
    loose = replay(open_sequence(drive), stamps_ns, motions, False, ["smoother.use_imu=false"])
    assert np.abs(loose.positions_xyz - replayed.positions_xyz).max() > 1e-4


def test_euroc_runs_without_a_lidar(euroc_micro, untrained_checkpoint, tmp_path):
    """EuRoC has a camera and an IMU: the default mode runs without KISS-ICP (a warning)."""
    gt = f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}"
    config = load_config(None, [f"run.checkpoint={untrained_checkpoint}", "run.record_mcap=false", gt])
    summary = run(euroc_micro, config, tmp_path / "euroc")
    assert summary.frames == 95
    assert set(summary.metrics["sources"]) == {"fused", "learned"}
    assert len(read_trajectory(tmp_path / "euroc" / "trajectory.tum.txt", "tum")) == 95
    assert "without KISS-ICP" in (tmp_path / "euroc" / "run.log").read_text()
    with pytest.raises(Exception, match="needs a LiDAR"):
        run(euroc_micro, load_config(None, ["run.mode=icp"]), tmp_path / "euroc_icp")


@pytest.mark.parametrize("pitch_deg, setting, levelled", [(2.0, "auto", False), (22.0, "auto", True), (22.0, False, False), (2.0, True, True)])
def test_a_camera_body_is_levelled_by_gravity_where_it_is_tilted_more_than_5_degrees(pitch_deg, setting, levelled):
    from a2do_slam.config import DatasetConfig
    from a2do_slam.pipeline import level_camera
    from a2do_slam.types import Calibration, ImuSamples, Sequence
    from frontend.network_frame import R_CAM_VEHICLE

    up_cam = (geometry.so3_exp([-np.radians(pitch_deg), 0.0, 0.0]) @ R_CAM_VEHICLE)[:, 2]  # a camera pitched down, at rest
    stamps_ns = np.arange(40, dtype=np.int64) * 5_000_000
    imu = ImuSamples(stamps_ns, np.zeros((40, 3)), np.tile(9.81 * up_cam, (40, 1)))
    camera_body = Sequence("camera", Calibration(T_body_imu=np.eye(4), T_body_cam=np.eye(4)), stamps_ns[::10], imu)
    assert level_camera(camera_body, range(4), DatasetConfig(level_camera_by_gravity=setting), None) is levelled
    lidar_body = Sequence("lidar", Calibration(T_body_imu=np.eye(4), T_body_cam=geometry.make_pose(R_CAM_VEHICLE, [0.3, 0.0, -0.1])), stamps_ns[::10], imu)
    assert level_camera(lidar_body, range(4), DatasetConfig(), None) is False
