"""Training data: sequences turned into per-frame network inputs once (cached on disk), then
windows of S frames (S - 1 steps of consecutive pairs) with the true relative motions."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from a2do_slam import geometry
from a2do_slam.types import Sequence
from frontend.imu_prior import sequence_rotation_priors, sequence_rotation_priors_and_presence
from frontend.lidar_prior import PRIOR_WIDTH, PROBE_ITERATIONS, PROBE_POINT_STRIDE, QUALITY_COLUMN, QUALITY_NAMES, SOLVE_QUALITY, LidarPriorConfig, sequence_lidar_motion, start_ages
from frontend.model import A2doConfig
from frontend.network_frame import body_is_camera
from frontend.projection import ProjectionConfig, frame_inputs
from frontend.visual_prior import VisualPriorConfig, sequence_visual_priors

log = logging.getLogger(__name__)


def _cache_key(seq: Sequence, source: str, cfg: A2doConfig | None, prior_settings: dict | None = None) -> str:
    # A simulated drive rendered again (another seed, another simulator) at the same path is new data.
    render = {"render": {k: v for k, v in seq.provenance.items() if k != "current_simulator"}} if seq.provenance is not None else {}
    if prior_settings is not None:  # a prior depends on the sensor data and its solver's settings only
        text = json.dumps({"source": source, "frames": len(seq), "prior": prior_settings, "v": 1, **render}, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]
    # An IMU whose axes are not the body's is fed turned into them (older caches held it unturned).
    T_body_imu = seq.calibration.T_body_imu
    turned = {} if T_body_imu is None or np.array_equal(np.asarray(T_body_imu)[:3, :3], np.eye(3)) else {"imu_axes": "body"}
    text = json.dumps({"source": source, "frames": len(seq), "lidar_hw": cfg.lidar_hw, "rgb_hw": cfg.rgb_hw, "imu": cfg.imu_samples, "v": 1, **render, **turned}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def true_relative_motions(seq: Sequence) -> np.ndarray:
    """(N - 1, 6) [rotation vector, translation] of T_prev_curr from the ground truth."""
    gt = seq.ground_truth
    if gt is None:
        raise ValueError(f"sequence {seq.name} has no ground truth to train on")
    if gt.stamps_ns is not None:
        poses = gt.interpolate(seq.stamps_ns).poses_T_world_body
    else:
        poses = gt.poses_T_world_body[: len(seq)]
    rel = geometry.relative(poses[:-1], poses[1:])
    return np.array([np.r_[geometry.so3_log(T[:3, :3]), T[:3, 3]] for T in rel], dtype=np.float32)


def prepare_sequence(seq: Sequence, source: str, cfg: A2doConfig, cache_dir: Path | None) -> dict[str, torch.Tensor]:
    """Per-frame tensors: vertex, normal (N, 3, H, W) float16, rgb (N, 3, h, w) float16,
    imu (N, S, 6), present (N, 3), motion (N - 1, 6), rot_prior (N, 3), the gyro's rotation
    since the previous frame (computed fresh: it needs only the IMU stream), and, for models
    with a translation prior, lidar_prior (N, PRIOR_WIDTH) (frontend.lidar_prior; cached apart), and for
    models with the camera's, visual_prior (N, 7) (frontend.visual_prior; cached apart)."""
    if body_is_camera(seq.calibration.T_body_cam):
        raise ValueError(f"sequence {seq.name}: its body is its camera; training takes a body with a car's axes (x forward, z up), as a LiDAR's")
    data = _prepare_frames(seq, source, cfg, cache_dir)
    gyro_rotations, has_gyro = sequence_rotation_priors_and_presence(seq)
    rot_prior = gyro_rotations
    if cfg.uses_translation_prior:
        prior, rotations = lidar_priors_and_rotations(seq, source, cache_dir, gyro_rotations, cfg.lidar_prior_config, has_gyro)
        data["lidar_prior"] = prior
        rot_prior = rotations.numpy()  # the gyro's, or the scans' where a step has none or the model takes those (lidar_prior_rotation)
    data["rot_prior"] = torch.from_numpy(rot_prior)
    if cfg.uses_visual_prior:
        data["visual_prior"] = visual_priors(seq, source, cache_dir, rot_prior, cfg.visual_prior_config, rotations_cache_key(gyro_rotations, rot_prior))
    return data


def step_rotations(seq: Sequence, source: str, cache_dir: Path | None, cfg: A2doConfig) -> tuple[np.ndarray, np.ndarray]:
    """The gyro's rotation of each step (N, 3) (frontend.imu_prior) and the one a model takes, as
    prepare_sequence gives it (N, 3): the gyro's, or with the LiDAR prior the scans' where a step
    has no gyro samples or lidar_prior_rotation says so."""
    gyro_rotations, has_gyro = sequence_rotation_priors_and_presence(seq)
    if cfg.uses_translation_prior:
        return gyro_rotations, lidar_priors_and_rotations(seq, source, cache_dir, gyro_rotations, cfg.lidar_prior_config, has_gyro)[1].numpy()
    return gyro_rotations, gyro_rotations


def rotations_cache_key(gyro_rotations: np.ndarray, rotations: np.ndarray) -> dict:
    """What a camera prior's cache key adds for the rotations (N, 3) it was solved with: nothing
    where they are the gyro's, else their digest."""
    if np.array_equal(np.asarray(gyro_rotations, np.float32), np.asarray(rotations, np.float32)):
        return {}
    return {"rotations": hashlib.sha1(np.ascontiguousarray(rotations, np.float32).tobytes()).hexdigest()[:16]}


def lidar_priors(
    seq: Sequence, source: str, cache_dir: Path | None, rot_prior: np.ndarray | None = None, settings: LidarPriorConfig = LidarPriorConfig(),
) -> torch.Tensor:
    """(N, PRIOR_WIDTH) the sequence's LiDAR priors (frontend.lidar_prior), cached apart from the
    frames (lidar_priors_and_rotations)."""
    return lidar_priors_and_rotations(seq, source, cache_dir, rot_prior, settings)[0]


def lidar_priors_and_rotations(
    seq: Sequence, source: str, cache_dir: Path | None, rot_prior: np.ndarray | None = None, settings: LidarPriorConfig = LidarPriorConfig(),
    has_gyro: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The sequence's LiDAR priors (N, PRIOR_WIDTH) and the rotations (N, 3) they were solved
    with, as the stream solves them (frontend.lidar_prior.sequence_lidar_motion): the gyro's
    rot_prior, the scans' where a step has no gyro samples (has_gyro (N,) bool; from the
    sequence's IMU when None) or where settings.rotation says so; cached apart from the frames.
    The cache holds the solve's columns (without start_retained_x where the settings have no
    probe, so that caches written before it still hit; then the rotations where they are not all
    the gyro's); start_retained_x is then 0, and the start's age is counted from the others
    (frontend.lidar_prior.start_ages)."""
    if rot_prior is None or has_gyro is None:
        gyro_rotations, present = sequence_rotation_priors_and_presence(seq)
        rot_prior = gyro_rotations if rot_prior is None else rot_prior
        has_gyro = present if has_gyro is None else has_gyro
    has_gyro = np.asarray(has_gyro, bool)
    key_settings, columns = asdict(settings), QUALITY_NAMES[:SOLVE_QUALITY]
    if settings.min_range_keep == 0:
        del key_settings["min_range_keep"]  # a fixed cut keeps the key of caches written before the setting existed
    if settings.probe_shift_m > 0:
        key_settings |= {"probe_iterations": PROBE_ITERATIONS, "probe_point_stride": PROBE_POINT_STRIDE}  # how the probe solves
    else:
        # Without the probe its column says nothing and is left out: caches written before it still hit.
        del key_settings["probe_shift_m"]
        columns = tuple(c for c in columns if c != "start_retained_x")
    if settings.rotation == "gyro":
        del key_settings["rotation"]  # the gyro's: the key of caches written before the setting existed
    without_gyro = not has_gyro[1:].all()
    if without_gyro:  # steps without gyro samples take the scans' rotation (caches before that took none)
        key_settings["without_gyro"] = "scans"
    with_rotations = settings.rotation != "gyro" or without_gyro

    def compute(s: Sequence, r: np.ndarray) -> np.ndarray:
        priors, rotations = sequence_lidar_motion(s, r, cfg=settings, has_gyro=has_gyro)
        return np.concatenate([priors[:, : 3 + len(columns)]] + ([rotations] if with_rotations else []), axis=1)

    cached = _sequence_priors(seq, source, cache_dir, rot_prior, "lidar_prior", "prior", key_settings, compute, columns)
    width = 3 + len(columns)
    priors = torch.zeros(len(cached), PRIOR_WIDTH, dtype=cached.dtype)
    priors[:, :width] = cached[:, :width]  # without the probe start_retained_x, the solve's last column, stays 0
    priors[:, QUALITY_COLUMN["start_age_steps"]] = torch.from_numpy(start_ages(priors.numpy()))
    rotations = cached[:, width : width + 3].float() if with_rotations else torch.from_numpy(np.asarray(rot_prior, np.float32))
    return priors, rotations


def visual_priors(
    seq: Sequence, source: str, cache_dir: Path | None, rot_prior: np.ndarray | None = None, settings: VisualPriorConfig = VisualPriorConfig(),
    rotation_key: dict | None = None,
) -> torch.Tensor:
    """(N, 7) the sequence's camera priors (frontend.visual_prior), cached apart from the frames;
    rotation_key names the rotations rot_prior holds where they are not the gyro's (rotations_cache_key)."""
    compute = lambda s, r: sequence_visual_priors(s, r, settings)  # noqa: E731
    return _sequence_priors(seq, source, cache_dir, rot_prior, "visual_prior", "vprior", asdict(settings) | (rotation_key or {}), compute)


def _sequence_priors(
    seq: Sequence, source: str, cache_dir: Path | None, rot_prior: np.ndarray | None, name: str, tag: str, settings: dict, compute, columns: tuple[str, ...] = (),
) -> torch.Tensor:
    """compute(seq, rot_prior) -> (N, F) priors, cached under the sequence's name, `tag` and a key
    of the solver's settings (`settings`, a dict) and the quality columns (`columns`, where they
    have grown since the first cache files); the gyro's rotations are recomputed when not given."""
    if rot_prior is None:
        rot_prior = sequence_rotation_priors(seq)
    settings = settings | ({"columns": list(columns)} if columns else {})
    key = _cache_key(seq, source, None, prior_settings=settings)
    return _cached(cache_dir, f"{seq.name}-{tag}-{key}.pt", lambda: {name: torch.from_numpy(compute(seq, rot_prior))})[name]


def _cached(cache_dir: Path | None, name: str, make) -> dict[str, torch.Tensor]:
    """make() once per cache file: several training processes may prepare the same sequence, so
    each writes its own temporary file and the atomic rename leaves one complete cache file."""
    if cache_dir is None:
        return make()
    path = Path(cache_dir) / name
    if path.is_file():
        return torch.load(path, weights_only=True)
    data = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    torch.save(data, tmp)
    tmp.replace(path)
    return data


def _prepare_frames(seq: Sequence, source: str, cfg: A2doConfig, cache_dir: Path | None) -> dict[str, torch.Tensor]:
    return _cached(cache_dir, f"{seq.name}-{_cache_key(seq, source, cfg)}.pt", lambda: _frames(seq, cfg))


def _frames(seq: Sequence, cfg: A2doConfig) -> dict[str, torch.Tensor]:
    proj = ProjectionConfig(height=cfg.lidar_hw[0], width=cfg.lidar_hw[1])
    cols = {k: [] for k in ("vertex", "normal", "rgb", "imu", "present")}
    prev_stamp = None
    # The IMU's axes turned into the body's, as the learned odometry sees them (frontend.network_frame).
    T_body_imu = seq.calibration.T_body_imu
    R_body_imu = None if T_body_imu is None else np.asarray(T_body_imu, np.float64)[:3, :3]
    for frame in seq.frames:
        x = frame_inputs(frame, prev_stamp, proj, cfg.rgb_hw, cfg.imu_samples, R_body_imu)
        prev_stamp = frame.stamp_ns
        for k in ("vertex", "normal", "rgb"):
            cols[k].append(x[k].half())  # half precision keeps the cache small
        cols["imu"].append(x["imu"])
        cols["present"].append(x["present"])
    data = {k: torch.stack(v) for k, v in cols.items()}
    data["motion"] = torch.from_numpy(true_relative_motions(seq))
    return data


class WindowDataset(Dataset):
    """Windows of `window` frames every `stride` frames over prepared sequences. An item is the
    model's window input (T = window - 1 steps, two frames stacked per step) and the targets."""

    def __init__(self, prepared: list[dict[str, torch.Tensor]], window: int, stride: int):
        self.prepared = prepared
        self.window = window
        self.index = [(s, start) for s, d in enumerate(prepared) for start in range(0, len(d["present"]) - window + 1, stride)]
        if not self.index:
            raise ValueError(f"no window of {window} frames fits the training sequences")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s, a = self.index[i]
        d = self.prepared[s]
        b = a + self.window

        def pairs(x):  # (W, C, H, W) frames -> (W - 1, 2C, H, W) consecutive pairs
            return torch.cat([x[a : b - 1], x[a + 1 : b]], dim=1).float()

        return {
            "vertex": pairs(d["vertex"]),
            "normal": pairs(d["normal"]),
            "rgb": pairs(d["rgb"]),
            "imu": torch.stack([d["imu"][a : b - 1], d["imu"][a + 1 : b]], dim=1),  # (T, 2, S, 6)
            "present": d["present"][a : b - 1] * d["present"][a + 1 : b],
            "motion": d["motion"][a : b - 1],
            "rot_prior": d["rot_prior"][a + 1 : b],  # (T, 3) the gyro's rotation of each step
            **({"lidar_prior": d["lidar_prior"][a + 1 : b]} if "lidar_prior" in d else {}),  # (T, PRIOR_WIDTH)
            **({"visual_prior": d["visual_prior"][a + 1 : b]} if "visual_prior" in d else {}),  # (T, 7)
        }
