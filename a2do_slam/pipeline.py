"""The runner: iterate a sequence through the SLAM step, time it, and write the results.

RUN_DIR gets config.yaml (resolved, written first), run.log, trajectory.kitti.txt and
trajectory.tum.txt (fused), trajectory_<source>.{kitti,tum}.txt per source, run.mcap, map.ply,
metrics.json (when there is ground truth) and timing.json. Trajectory lines are appended and
flushed frame by frame, so a run killed midway leaves every frame it finished; at the end the
fused files are rewritten with the smoothed trajectory. A run into a folder that holds an earlier
run's files removes them first (clear_previous_run), so that none of them passes for this run's.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from a2do_slam import __version__
from a2do_slam.config import Config, DatasetConfig, dump_config
from a2do_slam.coverage import coverage
from a2do_slam.datasets.gyro_bias import GyroBiasAtRest, estimate_gyro_bias_at_rest, without_gyro_bias
from a2do_slam.datasets.imu_gaps import ImuGaps, imu_gaps
from a2do_slam.datasets.imu_noise import SENSORS, ImuNoiseChoice, choose_imu_noise, stream_noise, with_imu_noise
from a2do_slam.datasets.lidar_fov import ScanElevations, fov_mismatch, scan_elevations
from a2do_slam.datasets.read_ahead import ReadAhead
from a2do_slam.datasets.registry import open_sequence
from a2do_slam.datasets.standstill import find_standstill
from a2do_slam.errors import ConfigError, DataError, EvaluationError
from a2do_slam.logfile import attach_log_file, detach_log_file, write_to_file_only
from a2do_slam.metrics import evaluate
from a2do_slam.plots import RUN_PLOTS
from a2do_slam.pointcloud_io import PlyWriter
from a2do_slam.recording import McapRecorder, NullRecorder
from a2do_slam.report import write_json
from a2do_slam.signals import stopped_by
from a2do_slam.slam import FRAME_STAGES, MODE_SOURCES, MODE_USES_IMU, STAGES, SlamSystem
from a2do_slam.source_worker import SourceWorker
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import format_kitti_line, format_tum_line, read_trajectory, write_trajectory
from a2do_slam.types import Frame, LidarModel, Sequence

log = logging.getLogger(__name__)

MAX_MOVED_AT_REST_M = 0.1  # a fused path longer than this in the gyro-bias window is no standstill
# What a run (and its plots) can write into RUN_DIR: names, then patterns.
RUN_FILES = ("config.yaml", "run.log", "diagnostics.jsonl", "ground_truth.tum.txt", "metrics.json", "timing.json", "run.mcap", "map.ply", *RUN_PLOTS)
RUN_FILE_PATTERNS = ("trajectory*.kitti.txt", "trajectory*.tum.txt", "scans/*.f32")  # scans/: a killed run's working files


@dataclass
class RunSummary:
    out_dir: Path
    frames: int
    skipped_frames: int
    wall_s: float
    metrics: dict | None
    timing: dict


class _TrajectoryFiles:
    """KITTI and TUM files per source, one line appended (and flushed) per frame."""

    def __init__(self, out_dir: Path, sources: list[str]):
        self.files = {}
        for source in sources:
            stem = "trajectory" if source == "fused" else f"trajectory_{source}"
            kitti = open(out_dir / f"{stem}.kitti.txt", "w", buffering=1)
            tum = open(out_dir / f"{stem}.tum.txt", "w", buffering=1)
            tum.write("# timestamp tx ty tz qx qy qz qw\n")
            self.files[source] = (kitti, tum)

    def append(self, stamp_ns: int, poses: dict[str, np.ndarray]) -> None:
        for source, (kitti, tum) in self.files.items():
            kitti.write(format_kitti_line(poses[source]) + "\n")
            tum.write(format_tum_line(stamp_ns, poses[source]) + "\n")

    def close(self) -> None:
        for kitti, tum in self.files.values():
            kitti.close()
            tum.close()


def checkpoint_path(config: Config, sequence: Sequence | None = None) -> Path:
    """run.checkpoint, else the shipped LVIO, or the shipped VIO for a sequence without a LiDAR."""
    from frontend.checkpoint import SHIPPED_MODEL, SHIPPED_VIO_MODEL

    path = Path(config.run.checkpoint) if config.run.checkpoint else SHIPPED_MODEL
    if not config.run.checkpoint and sequence is not None and not sequence.has_lidar:
        path = SHIPPED_VIO_MODEL
    if not path.is_file():
        raise ConfigError(f"run.checkpoint: {path} not found" + (" (the shipped model is missing; `make model` trains it)" if not config.run.checkpoint else ""))
    return path


def preflight(config: Config, sequence: Sequence, data: Path | str | None = None) -> GyroBiasAtRest | None:
    """The settings a run can fail on at once, checked before it writes anything: the model file
    and the torch device of a learned mode, a LiDAR for mode icp (ConfigError), the standstill
    dataset.gyro_bias_at_rest_s gives (DataError naming `data`, else the sequence). Returns that
    standstill's gyro bias (None where none is given; `auto` is searched by the run, which cannot
    fail on it)."""
    check_mode(config, sequence)
    return gyro_bias_at_rest(sequence, frame_window(len(sequence), config.dataset), config.dataset, config.smoother.gravity_m_s2, data or sequence.name)


def clear_previous_run(out_dir: Path, data: Path | str | None = None) -> list[str]:
    """Remove the files an earlier run wrote into out_dir (RUN_FILES, RUN_FILE_PATTERNS; nothing
    else there is touched) and return their names. A folder that is the dataset `data`, or holds
    it under one of those names (a run's run.mcap read as the dataset), is refused (ConfigError)."""
    if not out_dir.is_dir():
        return []
    found = [out_dir / n for n in RUN_FILES if (out_dir / n).is_file()]
    found += sorted(p for pattern in RUN_FILE_PATTERNS for p in out_dir.glob(pattern) if p.is_file())
    if data is not None:
        source = Path(data).resolve()
        if source == out_dir.resolve() or any(source == p.resolve() for p in found):
            raise ConfigError(f"--out {out_dir} would overwrite the dataset {data}: give the run another folder")
    for path in found:
        path.unlink()
    return [p.name for p in found]


def check_mode(config: Config, sequence: Sequence) -> None:
    """The model file and torch device of a learned mode, a LiDAR for mode icp (ConfigError)."""
    names = MODE_SOURCES[config.run.mode]
    if "learned" in names:
        from frontend.checkpoint import torch_device

        checkpoint_path(config, sequence)
        torch_device(config.run.device)
    if names == ("icp",) and not sequence.has_lidar:
        raise ConfigError(f"mode icp needs a LiDAR; {sequence.name} has none")


def build_sources(sequence: Sequence, config: Config, at_rest: GyroBiasAtRest | None = None) -> list:
    """The odometry sources the mode asks for, in step order (learned first); `at_rest` the
    standstill the run found (the direction of gravity it gives)."""
    check_mode(config, sequence)
    names = MODE_SOURCES[config.run.mode]
    # KISS-ICP first: its worker process gets ready while the network loads.
    icp = _kiss_icp_source(sequence, config, beside_learned="learned" in names) if "icp" in names else None
    try:
        learned = _learned_source(sequence, config, at_rest) if "learned" in names else None
    except BaseException:
        if isinstance(icp, SourceWorker):
            icp.close()
        raise
    return [source for source in (learned, icp) if source is not None]


def _learned_source(sequence: Sequence, config: Config, at_rest: GyroBiasAtRest | None):
    """The A2DO odometry of the configured (or the shipped) model file."""
    from frontend.checkpoint import torch_device
    from frontend.odometry import A2doOdometry

    path, cal = checkpoint_path(config, sequence), sequence.calibration
    if not config.run.checkpoint and not sequence.has_lidar:
        log.info("%s has no LiDAR: the learned odometry is the shipped VIO (%s)", sequence.name, path.name)
    learned = A2doOdometry.from_checkpoint(
        path, device=torch_device(config.run.device), T_body_imu=cal.T_body_imu, per_step=not config.run.learned_factor_inflation,
        lidar=cal.lidar, camera=cal.camera, T_body_cam=cal.T_body_cam, camera_height_m=config.dataset.camera_height_m,
        level_camera_by_gravity=level_camera(sequence, frame_window(len(sequence), config.dataset), config.dataset, at_rest),
        gravity_accel_m_s2=None if at_rest is None else at_rest.accel_m_s2,
    )
    c = learned.model.config
    if c.uses["lidar"] and not sequence.has_lidar:
        log.warning("%s has no LiDAR, and %s (%s) takes its translation from one: its own without it runs off (the VIO is the model for it)", sequence.name, path.name, c.variant.upper())
    if c.uses_visual_prior and not c.fuse_priors and (cal.camera is None or cal.T_body_cam is None):
        missing = "camera intrinsics (a calibration YAML's camera: or a CameraInfo topic)" if cal.camera is None else "T_body_cam"
        raise ConfigError(f"{path.name} takes the camera's translation from the road, and {sequence.name} has no {missing}")
    return learned


def _kiss_icp_source(sequence: Sequence, config: Config, beside_learned: bool):
    """KISS-ICP, in its worker process where it runs beside the learned step
    (kiss_icp.worker_process), else here; None without a LiDAR."""
    if not sequence.has_lidar:
        log.warning("%s has no LiDAR: mode %s runs without KISS-ICP", sequence.name, config.run.mode)
        return None
    from backend.kiss_icp_source import KissIcpOdometry

    # Alone, KISS-ICP has nothing to overlap, and sending its scan would cost it 5 ms a frame.
    if config.kiss_icp.worker_process and beside_learned:
        return SourceWorker(KissIcpOdometry, (config.kiss_icp,))
    return KissIcpOdometry(config.kiss_icp)


def level_camera(sequence: Sequence, frames: range, dataset: DatasetConfig, at_rest: GyroBiasAtRest | None) -> bool:
    """dataset.level_camera_by_gravity, with auto decided: where the body is a camera, level it
    where gravity says it is tilted more than AUTO_LEVEL_TILT_DEG; gravity from the standstill
    `at_rest` where there is one, else from the first two frames' IMU samples (as the odometry
    levels it by)."""
    if dataset.level_camera_by_gravity != "auto":
        return dataset.level_camera_by_gravity
    from frontend.network_frame import AUTO_LEVEL_TILT_DEG, body_is_camera, camera_tilt_deg

    cal, imu = sequence.calibration, sequence.imu
    if not body_is_camera(cal.T_body_cam) or imu is None or len(imu) == 0:
        return False
    if at_rest is not None:
        accel, over = at_rest.accel_m_s2[None], f"the standstill's {at_rest.window_s:g} s"
    else:
        # The samples up to the second frame, from 0.1 s before the first.
        first_ns, second_ns = int(sequence.stamps_ns[frames.start]), int(sequence.stamps_ns[min(frames.start + 1, frames.stop - 1)])
        inside = (imu.stamps_ns >= first_ns - 100_000_000) & (imu.stamps_ns <= second_ns)
        accel, over = imu.accel_m_s2[inside], "the first two frames"
    tilt_deg = camera_tilt_deg(cal.T_body_imu, accel)
    if tilt_deg is None:
        return False
    level = tilt_deg > AUTO_LEVEL_TILT_DEG
    log.info(
        "gravity over %s says the camera is tilted %.1f deg from level: the learned odometry %s (dataset.level_camera_by_gravity: auto, above %g deg)",
        over, tilt_deg, "levels it by gravity" if level else "takes it as level", AUTO_LEVEL_TILT_DEG,
    )
    return level


def build_system(sequence: Sequence, config: Config, recorder, out_dir: Path | None = None, at_rest: GyroBiasAtRest | None = None) -> SlamSystem:
    """The sources, the smoother (its starting tilt from the standstill `at_rest` where the run
    found one), the keyframe map and the loop detector the config asks for."""
    from backend.mapping import KeyframeMap
    from backend.scan_store import ScanStore
    from backend.smoother import Smoother

    smoother_config = config.smoother.model_copy(update={"use_imu": config.smoother.use_imu and MODE_USES_IMU[config.run.mode]})
    if smoother_config.imu_sample_rule == "auto":  # an OXTS's records are their interval's mean rates
        smoother_config = smoother_config.model_copy(update={"imu_sample_rule": "held" if config.dataset.oxts_dir is not None else "midpoint"})
    if smoother_config.use_imu and smoother_config.imu_sample_rule == "held":
        log.info("the smoother holds each IMU sample over the interval before it (smoother.imu_sample_rule: %s)", config.smoother.imu_sample_rule)
    if smoother_config.use_imu and (sequence.imu is None or len(sequence.imu) == 0):
        if config.run.mode == "imu":
            raise ConfigError(f"mode imu needs an IMU; {sequence.name} has none")
        log.warning("%s has no IMU: mode %s runs without it", sequence.name, config.run.mode)
        smoother_config = smoother_config.model_copy(update={"use_imu": False})
    smoother = Smoother(sequence.calibration, smoother_config, config.crosscheck, standstill_accel_m_s2=None if at_rest is None else at_rest.accel_m_s2)
    on_disk = config.run.scans_to_disk and out_dir is not None
    store = lambda name: ScanStore(Path(out_dir) / "scans" / f"{name}.f32" if on_disk else None)  # noqa: E731
    keyframe_map = KeyframeMap(config.run.map_scan_voxel_m, config.run.map_max_range_m, store("map"))
    loop_detector = None
    if config.loops.enabled:
        if not sequence.has_lidar:
            raise ConfigError(f"loops.enabled needs a LiDAR; {sequence.name} has none")
        from backend.loop_closure import LoopDetector

        loop_detector = LoopDetector(config.loops, store("loops"))
    return SlamSystem(sequence.calibration, config, build_sources(sequence, config, at_rest), smoother, keyframe_map, recorder, loop_detector=loop_detector)


def _recorder(config: Config, out_dir: Path, sequence: Sequence):
    if not config.run.record_mcap:
        return NullRecorder()
    from importlib.metadata import version

    packages = ("numpy", "gtsam", "kiss-icp", "torch", "mcap")
    metadata = {
        "a2do_slam": {"version": __version__, "sequence": sequence.name, "mode": config.run.mode},
        "versions": {"python": platform.python_version(), **{p: version(p) for p in packages}},
        "config": {"yaml": dump_config(config)},
    }
    r = config.run
    return McapRecorder(
        out_dir / "run.mcap", metadata, r.mcap_chunk_bytes, r.record_lidar_every, r.record_lidar_max_points, r.record_image_every,
        T_body_cam=sequence.calibration.T_body_cam, T_body_imu=sequence.calibration.T_body_imu,
    )


def _gt_poses(sequence: Sequence) -> np.ndarray | None:
    gt = sequence.ground_truth
    if gt is None:
        return None
    if gt.stamps_ns is not None and len(gt) >= 2:
        return gt.interpolate(sequence.stamps_ns).poses_T_world_body
    return gt.poses_T_world_body if len(gt) >= len(sequence) else None


def frame_window(sequence_frames: int, dataset: DatasetConfig) -> range:
    """Places in the sequence of the frames a run processes (dataset.first_frame, max_frames)."""
    if dataset.first_frame >= sequence_frames:
        raise ConfigError(f"dataset.first_frame: {dataset.first_frame}, but the sequence has {sequence_frames} frames (0-{sequence_frames - 1})")
    end = sequence_frames if dataset.max_frames is None else min(sequence_frames, dataset.first_frame + dataset.max_frames)
    return range(dataset.first_frame, end)


def gyro_bias_at_rest(sequence: Sequence, frames: range, dataset: DatasetConfig, gravity_m_s2: float, path) -> GyroBiasAtRest | None:
    """The gyro's bias over the standstill dataset.gyro_bias_at_rest_s says the run starts with
    (from its first frame); None where the setting is 0 or auto."""
    window_s = dataset.gyro_bias_at_rest_s
    if window_s == 0 or window_s == "auto":
        return None
    if sequence.imu is None or len(sequence.imu) == 0:
        raise DataError(path, f"no IMU, so no gyro bias to take at rest (dataset.gyro_bias_at_rest_s: {window_s:g})")
    return estimate_gyro_bias_at_rest(sequence.imu, int(sequence.stamps_ns[frames.start]), window_s, gravity_m_s2, path, frames.start)


def reads_imu(config: Config) -> bool:
    """Whether the run's estimate reads the IMU: the learned odometry does, and the smoother in a mode with it."""
    return "learned" in MODE_SOURCES[config.run.mode] or (config.smoother.use_imu and MODE_USES_IMU[config.run.mode])


def warn_on_imu_gaps(sequence: Sequence, frames: range, config: Config) -> ImuGaps | None:
    """A warning where the IMU stream over the run's frames has gaps (a2do_slam.datasets.imu_gaps)
    and the run reads it; the gaps, or None."""
    if not reads_imu(config):
        return None
    gaps = imu_gaps(sequence.imu, int(sequence.stamps_ns[frames.start]), int(sequence.stamps_ns[frames.stop - 1]))
    if gaps is not None:
        log.warning(
            "%s: %s; the smoother takes no IMU factor for a keyframe a gap falls in (velocity and bias held loosely across it), and the learned odometry takes such a step's rotation from the scans",
            sequence.name, gaps.describe(),
        )
    return gaps


def found_gyro_bias_at_rest(sequence: Sequence, frames: range, config: Config, path) -> GyroBiasAtRest | None:
    """For dataset.gyro_bias_at_rest_s auto: the gyro's bias over the standstill the sequence
    starts with, where its other sensors find one (a2do_slam.datasets.standstill) and the IMU
    agrees; None (and why, in the log) where not, or where the mode's estimate reads no gyro."""
    imu = sequence.imu
    if imu is None or len(imu) == 0 or not reads_imu(config):
        return None
    search = find_standstill(sequence, frames)
    if not search.found:
        log.info("no standstill at the start, the gyro as recorded: %s", search.reason)
        return None
    log.info("a standstill at the start: %s", search.reason)
    try:
        at_rest = estimate_gyro_bias_at_rest(imu, int(sequence.stamps_ns[frames.start]), search.window_s, config.smoother.gravity_m_s2, path, frames.start)
    except DataError as err:
        log.warning("the %s saw a standstill, but the IMU does not agree, so the gyro is taken as recorded: %s", " and the ".join(search.found_by), err.problem)
        return None
    return dataclasses.replace(at_rest, found_by=search.found_by)


def warn_on_lidar_model(sequence: Sequence, frames: range, config: Config) -> ScanElevations | None:
    """Warnings, for a mode with the learned odometry: where the run's first scan does not fit the
    calibration's LiDAR model (another sensor than KITTI's HDL-64E without its lidar: block), and
    where a shipped model (frontend/models/), calibrated on the HDL-64E, runs on another LiDAR. The scan's
    elevations, or None where nothing was checked."""
    lidar = sequence.calibration.lidar
    if lidar is None or "learned" not in MODE_SOURCES[config.run.mode]:
        return None
    from frontend.checkpoint import SHIPPED_MODEL

    shipped = checkpoint_path(config, sequence).resolve().parent == SHIPPED_MODEL.resolve().parent
    if shipped and lidar != LidarModel():
        log.warning(
            "the shipped model's confidence was calibrated on the HDL-64E; on this %d-beam LiDAR its sigmas do not hold "
            "(on simulated 32- and 16-beam scans its vertical sigma was 10-90 times below its errors); a copy refitted on drives of the sensor mends that (README, \"LiDAR sensors\")", lidar.beams,
        )
    try:
        frame = sequence[frames.start]
    except DataError:
        return None  # the run skips it with its own warning
    elevations = None if frame.points is None else scan_elevations(frame.points, lidar)
    message = None if elevations is None else fov_mismatch(elevations, lidar)
    if message is not None:
        log.warning("frame %d: %s", frames.start, message)
    return elevations


def imu_noise_of_run(sequence: Sequence, frames: range, config: Config, at_rest: GyroBiasAtRest | None) -> ImuNoiseChoice | None:
    """The IMU noise dataset.imu_noise gives the run's smoother, beside what the standstill and
    the samples over the run's frames show; None without an IMU or a mode that uses one."""
    imu = sequence.imu
    if imu is None or len(imu) == 0 or not (config.smoother.use_imu and MODE_USES_IMU[config.run.mode]):
        return None
    stream = stream_noise(imu, int(sequence.stamps_ns[frames.start]), int(sequence.stamps_ns[frames.stop - 1]))
    return choose_imu_noise(config.dataset.imu_noise, sequence.calibration.imu_noise, None if at_rest is None else at_rest.noise, stream)


def _log_imu_noise(noise: ImuNoiseChoice) -> None:
    """Say what white noise the smoother takes, against the calibration's and what the samples showed."""
    for sensor, key, unit in SENSORS:
        shown = ", ".join(f"{m.measure} {getattr(m, key):.2g}" for m in (noise.standstill, noise.stream) if m is not None)
        log.info(
            "%s white noise: calibration %.2g %s%s; the smoother takes %.2g (the %s's)", sensor, getattr(noise.calibrated, key), unit,
            f", the samples' {shown}" if shown else "", getattr(noise.used, key), noise.taken_from[sensor],
        )


def _check_at_rest(traj_est: Trajectory, at_rest: GyroBiasAtRest) -> None:
    """How far the fused path moves in the window the gyro's bias was taken from (at_rest.moved_m),
    and a warning where that is no standstill: the bias removed then holds the body's turning too."""
    stamps_ns = traj_est.stamps_ns
    inside = stamps_ns <= stamps_ns[0] + int(round(at_rest.window_s * 1e9))
    positions_xyz = traj_est.poses_T_world_body[inside, :3, 3]
    at_rest.moved_m = float(np.linalg.norm(np.diff(positions_xyz, axis=0), axis=1).sum())
    if at_rest.moved_m > MAX_MOVED_AT_REST_M:
        log.warning(
            "the fused path moves %.2f m in the first %g s, where %s says the body stands still: "
            "the %.2f deg/s taken as the gyro's bias holds its turning too", at_rest.moved_m, at_rest.window_s, at_rest.given_by, np.degrees(np.linalg.norm(at_rest.bias_gyro_rad_s)),
        )


def _gt_poses_at(sequence: Sequence, stamps_ns: np.ndarray) -> np.ndarray | None:
    """(N, 4, 4) ground truth of the processed frames, found by their stamps: a frame's index is
    its number in the recording (a KITTI file name), which need not be its place in the sequence."""
    gt_poses = _gt_poses(sequence)
    if gt_poses is None:
        return None
    return gt_poses[np.searchsorted(sequence.stamps_ns, stamps_ns)]


def _timing_summary(per_frame: list[dict[str, float]], wall_s: float) -> dict:
    out = {"frames": len(per_frame), "wall_s": wall_s, "fps": len(per_frame) / wall_s if wall_s > 0 else None, "stages_ms": {}}
    for stage in STAGES:
        values = np.array([t[stage] for t in per_frame if stage in t]) * 1e3
        if values.size:
            out["stages_ms"][stage] = {"mean": float(values.mean()), "median": float(np.median(values)), "p99": float(np.percentile(values, 99)), "total_s": float(values.sum() / 1e3)}
    totals = np.array([sum(t.get(stage, 0.0) for stage in FRAME_STAGES) for t in per_frame]) * 1e3
    if totals.size:
        out["frame_ms"] = {"mean": float(totals.mean()), "median": float(np.median(totals)), "p99": float(np.percentile(totals, 99))}
    return out


def read_run_summary(out_dir: Path | str) -> RunSummary | None:
    """The summary of a finished run from its folder (timing.json, metrics.json where there was
    ground truth); None where the run did not finish (no timing.json)."""
    out_dir = Path(out_dir)
    if not (out_dir / "timing.json").is_file():
        return None
    timing = json.loads((out_dir / "timing.json").read_text())
    metrics = json.loads((out_dir / "metrics.json").read_text()) if (out_dir / "metrics.json").is_file() else None
    return RunSummary(out_dir, timing["frames"], timing.get("skipped_frames", 0), timing["wall_s"], metrics, timing)


def run(
    data: Path | str, config: Config, out_dir: Path | str,
    progress: Callable[[int, dict], None] | None = None, sequence: Sequence | None = None,
) -> RunSummary:
    """Run the configured mode over the sequence at `data` and write RUN_DIR."""
    out_dir = Path(out_dir)
    sequence = sequence or open_sequence(data, config.dataset)
    frames = frame_window(len(sequence), config.dataset)
    n_frames = len(frames)
    at_rest = preflight(config, sequence, data)
    replaced = clear_previous_run(out_dir, data)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(dump_config(config))
    handler = attach_log_file(out_dir / "run.log")
    if replaced:
        log.info("%s held an earlier run: its %d files (%s) removed first", out_dir, len(replaced), ", ".join(replaced))
    log.info("run %s: %s, %d frames, mode %s", sequence.name, data, n_frames, config.run.mode)
    warn_on_lidar_model(sequence, frames, config)
    warn_on_imu_gaps(sequence, frames, config)
    if config.dataset.gyro_bias_at_rest_s == "auto":
        at_rest = found_gyro_bias_at_rest(sequence, frames, config, data)
    if at_rest is not None:
        sequence = without_gyro_bias(sequence, at_rest.bias_gyro_rad_s)
        log.info(
            "gyro bias at rest over the first %g s (%d samples; a standstill by %s): %s rad/s (%.2f deg/s), removed from every sample",
            at_rest.window_s, at_rest.samples, at_rest.given_by, np.array2string(at_rest.bias_gyro_rad_s, precision=5), np.degrees(np.linalg.norm(at_rest.bias_gyro_rad_s)),
        )
    noise = imu_noise_of_run(sequence, frames, config, at_rest)
    if noise is not None:
        sequence = with_imu_noise(sequence, noise.used)
        _log_imu_noise(noise)
    recorder = _recorder(config, out_dir, sequence)
    system, per_frame, threads_before = None, [], None
    try:
        system = build_system(sequence, config, recorder, out_dir, at_rest)
        threads_before = share_cores_with_workers(system)
        files = _TrajectoryFiles(out_dir, ["fused"] + [s.name for s in system.sources])
        diagnostics = open(out_dir / "diagnostics.jsonl", "w", buffering=1)
        gt_poses = _gt_poses(sequence)
        t_start = time.perf_counter()
        with ReadAhead(sequence, frames, config.run.read_ahead_frames) as frames_read:
            readable = _ReadableFrames(frames_read)
            upcoming = readable.next()
            while upcoming is not None:
                # The frame, and the one after it, which a source in a worker process starts on
                # while this one goes through the smoother, the map and the recording.
                i, frame, read_s = upcoming
                upcoming = readable.next()
                T_gt = gt_poses[i] if gt_poses is not None else None
                result = system.step(frame, read_s, T_gt, next_frame=None if upcoming is None else upcoming[1])
                files.append(result.stamp_ns, result.poses)
                per_frame.append(result.timing_s)
                diagnostics.write(json.dumps(_frame_diagnostics(result), default=float) + "\n")
                if progress is not None:
                    progress(1, _progress_info(system, result, T_gt, time.perf_counter() - t_start, len(per_frame)))
        wall_s = time.perf_counter() - t_start
        files.close()
        diagnostics.close()
        skipped = readable.skipped
        log.info("processed %d frames (%d skipped) in %.1f s", len(per_frame), skipped, wall_s)
        trajectories = _finish(system, sequence, config, out_dir, recorder)
        if at_rest is not None:
            _check_at_rest(trajectories["fused"], at_rest)
        metrics = _metrics(trajectories, sequence, config, system)
        if metrics is not None:
            _add_coverage(metrics, out_dir)
            write_json(out_dir / "metrics.json", metrics)
        timing = _timing_summary(per_frame, wall_s)
        timing.update({"skipped_frames": skipped, "mode": config.run.mode, "sources": [s.name for s in system.sources], "model": _model_info(system), "crosscheck": system.crosscheck_tally})
        if noise is not None:
            timing["imu_noise"] = noise.as_dict()
        if at_rest is not None:
            timing["gyro_bias_at_rest"] = at_rest.as_dict()
        write_json(out_dir / "timing.json", timing)
        return RunSummary(out_dir, len(per_frame), skipped, wall_s, metrics, timing)
    except (Exception, KeyboardInterrupt) as err:
        # run.log says why it ends here (the caller reports it itself, so only the file gets it).
        why = f"{stopped_by(err)} after {len(per_frame)} of {n_frames} frames" if isinstance(err, KeyboardInterrupt) else f"{type(err).__name__}: {err}"
        write_to_file_only(handler, log, "run stopped: %s", why)
        raise
    finally:
        recorder.close()
        if threads_before is not None:
            import torch

            torch.set_num_threads(threads_before)
        if system is not None:
            system.close()
            scans_dir = out_dir / "scans"
            if scans_dir.is_dir() and not any(scans_dir.iterdir()):
                scans_dir.rmdir()
        detach_log_file(handler)


class _ReadableFrames:
    """The frames read ahead that can be read, in order, each with the time the loop waited for it;
    a frame that cannot be read is skipped with a warning and counted."""

    def __init__(self, frames_read: ReadAhead):
        self._frames_read = iter(frames_read)
        self.skipped = 0

    def next(self) -> tuple[int, Frame, float] | None:
        """The next readable frame as (index, frame, read_s); None after the last."""
        for i, read in self._frames_read:
            t0 = time.perf_counter()
            try:
                frame = read()
            except DataError as err:
                log.warning("frame %d skipped: %s", i, err)
                self.skipped += 1
                continue
            return i, frame, time.perf_counter() - t0
        return None


def upper_correlations(covariance: np.ndarray) -> list[float]:
    """The 15 correlation coefficients above the diagonal of a 6x6 covariance, row by row: with
    the sigmas, what diagnostics.jsonl keeps of each motion's covariance."""
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    scale = np.outer(sigma, sigma)
    correlation = np.divide(covariance, scale, out=np.zeros((6, 6)), where=scale > 0)
    return correlation[np.triu_indices(6, k=1)].tolist()


def covariance_from(sigmas, correlations=None) -> np.ndarray:
    """The 6x6 covariance of recorded sigmas and upper correlations (diagonal without them)."""
    sigma = np.asarray(sigmas, dtype=np.float64)
    correlation = np.eye(6)
    if correlations is not None:
        correlation[np.triu_indices(6, k=1)] = correlations
        correlation = np.triu(correlation) + np.triu(correlation, k=1).T
    return correlation * np.outer(sigma, sigma)


def _frame_diagnostics(result) -> dict:
    """One line of diagnostics.jsonl: the frame, the keep decisions, the cross-check, times."""
    learned = result.motions.get("learned")
    return {
        "index": result.index, "stamp_ns": result.stamp_ns,
        "sources": sorted(result.motions),
        "learned": learned.diagnostics if learned is not None else None,
        "sigmas": {name: np.sqrt(np.diag(m.covariance)).tolist() for name, m in result.motions.items()},
        "correlations": {name: upper_correlations(m.covariance) for name, m in result.motions.items()},
        "crosscheck": result.crosscheck, "timing_s": result.timing_s, "events": result.events, "loops": result.loops,
    }


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the system tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def share_cores_with_workers(system: SlamSystem) -> int | None:
    """Where a source registers in a worker process beside the learned step and torch's threads
    take every core, half of them (at least one) for torch during the run: with both on every
    core they slow each other down more than they gain (measured on two cores, where torch then
    takes one); returns the thread count to restore, else None."""
    if not any(isinstance(s, SourceWorker) for s in system.sources) or not any(s.name == "learned" for s in system.sources):
        return None
    import torch

    cores, threads = usable_cores(), torch.get_num_threads()
    if cores < 2 or threads < cores:
        return None
    torch.set_num_threads(cores // 2)
    log.info("torch takes %d of %d cores' threads while %s registers in its worker process", cores // 2, cores, ", ".join(s.name for s in system.sources if isinstance(s, SourceWorker)))
    return threads


def _progress_info(system: SlamSystem, result, T_gt, elapsed_s: float, frames: int) -> dict:
    info = {"fps": frames / elapsed_s if elapsed_s > 0 else 0.0}
    if T_gt is not None and system.T_world_gt is not None:
        info["drift_m"] = float(np.linalg.norm(result.T_world_body[:3, 3] - (system.T_world_gt @ T_gt)[:3, 3]))
    return info


def _model_info(system: SlamSystem) -> dict | None:
    for s in system.sources:
        if s.name == "learned":
            c = s.model.config
            return {
                "size": c.size, "variant": c.variant, "ablation": c.ablation, "parameters": int(sum(p.numel() for p in s.model.parameters())), "device": str(s.device),
                "camera_levelled_by_gravity": bool(s.camera_body and s.level_camera_by_gravity),
            }
    return None


def _finish(system: SlamSystem, sequence: Sequence, config: Config, out_dir: Path, recorder) -> dict[str, Trajectory]:
    """Smoothed fused trajectory, per-source trajectories, the map; written and recorded."""
    stamps = np.array(system.stamps_ns, dtype=np.int64)
    indices = np.array(system.frame_indices, dtype=np.int64)
    fused = system.smoother.trajectory()
    trajectories = {"fused": Trajectory(fused.poses_T_world_body, stamps, indices)}
    write_trajectory(out_dir / "trajectory.kitti.txt", trajectories["fused"], "kitti")
    write_trajectory(out_dir / "trajectory.tum.txt", trajectories["fused"], "tum")
    if not np.array_equal(indices, np.arange(len(indices))):
        # A KITTI file's line number is its frame number to every tool that reads one.
        log.warning(
            "the processed frames are not frames 0-%d (first %d, last %d): line i of the KITTI trajectory files is "
            "the i-th processed frame, not frame i; match them to a reference by the TUM files' stamps",
            len(indices) - 1, int(indices[0]), int(indices[-1]),
        )
    gt_poses = _gt_poses_at(sequence, stamps)
    if gt_poses is not None:
        write_trajectory(out_dir / "ground_truth.tum.txt", Trajectory(gt_poses, stamps, indices), "tum")
    for source in system.sources:
        trajectories[source.name] = Trajectory(read_trajectory(out_dir / f"trajectory_{source.name}.kitti.txt", "kitti").poses_T_world_body, stamps, indices)
    end_ns = int(stamps[-1]) if len(stamps) else 0
    recorder.paths(end_ns, {name: t.poses_T_world_body for name, t in trajectories.items()})
    if config.run.write_map and len(system.keyframe_map):
        # The map tile by tile into map.ply, one /map message per tile.
        writer, tiles = None, 0
        for xyz, rgb in system.keyframe_map.tiles(fused.poses_T_world_body, config.run.map_voxel_m, config.run.map_tile_m):
            writer = writer or PlyWriter(out_dir / "map.ply", rgb is not None)
            writer.write(xyz, rgb)
            recorder.map(end_ns, xyz, rgb)
            tiles += 1
        if writer is not None:
            writer.close()
            log.info("map: %d points at %.2f m voxels in %d tiles", writer.count, config.run.map_voxel_m, tiles)
    return trajectories


def _add_coverage(metrics: dict, out_dir: Path) -> None:
    """Each odometry source's 1- and 2-sigma coverage of its per-step translation errors (the
    files just written), beside its accuracy: whether its confidence holds on this sequence."""
    for name, m in metrics["sources"].items():
        cov = None if "error" in m else coverage(out_dir, name)
        if cov is not None:
            m["coverage"] = cov


def _metrics(trajectories: dict[str, Trajectory], sequence: Sequence, config: Config, system: SlamSystem) -> dict | None:
    gt = sequence.ground_truth
    if gt is None:
        return None
    stamps = np.array(system.stamps_ns, dtype=np.int64)
    gt_poses = _gt_poses_at(sequence, stamps)
    if gt_poses is None:
        log.warning("%s: ground truth does not cover the frames; no metrics", sequence.name)
        return None
    traj_ref = Trajectory(gt_poses, stamps, np.array(system.frame_indices))
    e = config.evaluation
    out = {"sequence": sequence.name, "mode": config.run.mode, "frames": len(traj_ref), "sources": {}}
    if sequence.provenance is not None:
        out["provenance"] = sequence.provenance
    for name, traj_est in trajectories.items():
        try:
            out["sources"][name] = evaluate(traj_ref, traj_est, e.align, e.rpe_delta_frames, e.rpe_delta_m)
        except (EvaluationError, ValueError) as err:  # reported, not fatal
            log.warning("metrics for %s: %s", name, err)
            out["sources"][name] = {"error": str(err)}
    out["crosscheck_motions_dropped_span"] = system.motions_dropped
    if system.loop_detector is not None:
        out["loops"] = {"candidates": len(system.loop_detector.candidates), "accepted": system.loops_accepted}
    out["smoother_events"] = len(system.smoother.events)
    return json.loads(json.dumps(out, default=float))
