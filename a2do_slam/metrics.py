"""Trajectory error metrics: APE, RPE and the KITTI odometry devkit protocol.

Names follow evo's conventions (`traj_ref` / `traj_est`). All functions take Trajectory objects
in the same world frame convention; `align_trajectory` fits an SE(3) or Sim(3) (Umeyama) first.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from a2do_slam import geometry
from a2do_slam.errors import EvaluationError
from a2do_slam.trajectory import Trajectory

ALIGNMENTS = ("none", "se3", "sim3")
KITTI_SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_FIRST_FRAME_STEP = 10
DEFAULT_MAX_STAMP_DIFF_NS = 10_000_000  # 10 ms, evo's default for association


@dataclass(frozen=True)
class ErrorStats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, errors: np.ndarray) -> "ErrorStats":
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            raise EvaluationError("no error samples: the trajectories do not overlap enough")
        return cls(
            rmse=float(np.sqrt(np.mean(e**2))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            count=int(e.size),
        )

    def as_dict(self) -> dict:
        return asdict(self)


def associate(
    traj_ref: Trajectory, traj_est: Trajectory, max_diff_ns: int = DEFAULT_MAX_STAMP_DIFF_NS
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ref_idx, est_idx) of matched poses: by frame index when both carry one, else by
    nearest stamp within max_diff_ns."""
    if traj_ref.frame_indices is not None and traj_est.frame_indices is not None:
        common, ref_idx, est_idx = np.intersect1d(
            traj_ref.frame_indices, traj_est.frame_indices, assume_unique=True, return_indices=True
        )
        order = np.argsort(est_idx, kind="stable")
        ref_idx, est_idx = ref_idx[order], est_idx[order]
    elif traj_ref.stamps_ns is not None and traj_est.stamps_ns is not None:
        ref_stamps = traj_ref.stamps_ns
        pos = np.clip(np.searchsorted(ref_stamps, traj_est.stamps_ns), 1, len(ref_stamps) - 1) if len(ref_stamps) > 1 else np.zeros(len(traj_est), int)
        left = np.maximum(pos - 1, 0)
        pick = np.where(
            np.abs(ref_stamps[left] - traj_est.stamps_ns) <= np.abs(ref_stamps[pos] - traj_est.stamps_ns), left, pos
        )
        ok = np.abs(ref_stamps[pick] - traj_est.stamps_ns) <= max_diff_ns
        est_idx = np.nonzero(ok)[0]
        ref_idx = pick[ok]
        # One estimate per reference pose: keep the first.
        _, first = np.unique(ref_idx, return_index=True)
        keep = np.sort(first)
        ref_idx, est_idx = ref_idx[keep], est_idx[keep]
    else:
        raise EvaluationError(
            "cannot match poses: one trajectory has only frame indices and the other only stamps "
            "(give the KITTI file its times.txt)"
        )
    if ref_idx.size == 0:
        raise EvaluationError("no estimated pose matches a reference pose")
    return ref_idx, est_idx


def align_trajectory(traj_ref: Trajectory, traj_est: Trajectory, mode: str) -> tuple[Trajectory, dict]:
    """traj_est moved onto traj_ref by Umeyama on matched positions ('none', 'se3', 'sim3')."""
    if mode not in ALIGNMENTS:
        raise EvaluationError(f"unknown alignment {mode!r}; expected one of {', '.join(ALIGNMENTS)}")
    if mode == "none":
        return traj_est, {"R": np.eye(3).tolist(), "t": [0.0, 0.0, 0.0], "scale": 1.0}
    ref_idx, est_idx = associate(traj_ref, traj_est)
    if ref_idx.size < 3:
        raise EvaluationError(f"alignment needs at least 3 matched poses, got {ref_idx.size}")
    R, t, s = geometry.umeyama_alignment(
        traj_est.positions_xyz[est_idx], traj_ref.positions_xyz[ref_idx], with_scale=(mode == "sim3")
    )
    aligned = traj_est.transformed(geometry.make_pose(R, t), scale=s)
    return aligned, {"R": R.tolist(), "t": t.tolist(), "scale": float(s)}


def ape_translation(traj_ref: Trajectory, traj_est: Trajectory) -> ErrorStats:
    """Absolute position error (m) of matched poses, no alignment applied here."""
    ref_idx, est_idx = associate(traj_ref, traj_est)
    err = np.linalg.norm(traj_ref.positions_xyz[ref_idx] - traj_est.positions_xyz[est_idx], axis=1)
    return ErrorStats.of(err)


def _general_relative(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """inv(T_w_a) @ T_w_b with a true matrix inverse: estimates read from files are not always
    orthonormal, and the KITTI devkit and the published tools invert them in full."""
    return np.linalg.inv(T_w_a) @ T_w_b


def _relative_errors(
    ref_poses: np.ndarray, est_poses: np.ndarray, pairs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (rad) of E = inv(inv(G_a) G_b) inv(P_a) P_b for index pairs (K, 2)."""
    a, b = pairs[:, 0], pairs[:, 1]
    delta_ref = _general_relative(ref_poses[a], ref_poses[b])
    delta_est = _general_relative(est_poses[a], est_poses[b])
    E = np.linalg.inv(delta_ref) @ delta_est
    return np.linalg.norm(E[:, :3, 3], axis=1), geometry.rotation_angle_rad(E[:, :3, :3])


def rpe_by_frames(traj_ref: Trajectory, traj_est: Trajectory, delta: int = 1) -> tuple[ErrorStats, ErrorStats]:
    """RPE over matched pose pairs `delta` matches apart (non-overlapping consecutive pairs for
    delta > 1, every consecutive pair for delta = 1). Returns (translation m, rotation deg)."""
    if delta < 1:
        raise EvaluationError(f"RPE frame delta must be >= 1, got {delta}")
    ref_idx, est_idx = associate(traj_ref, traj_est)
    ids = np.arange(0, ref_idx.size, delta)
    pairs = np.stack([ids[:-1], ids[1:]], axis=1)
    if pairs.size == 0:
        raise EvaluationError(f"RPE with delta {delta} needs more than {ref_idx.size} matched poses")
    t_err, r_err = _relative_errors(
        traj_ref.poses_T_world_body[ref_idx], traj_est.poses_T_world_body[est_idx], pairs
    )
    return ErrorStats.of(t_err), ErrorStats.of(np.degrees(r_err))


def rpe_by_distance(traj_ref: Trajectory, traj_est: Trajectory, delta_m: float) -> tuple[ErrorStats, ErrorStats]:
    """RPE over consecutive pose pairs about `delta_m` of reference path apart.

    Pair selection walks the matched reference poses accumulating path length and marks a pose each
    time at least delta_m was travelled since the last mark (the path is restarted from zero); the
    marks pair up consecutively. Returns (translation m, rotation deg).
    """
    ref_idx, est_idx = associate(traj_ref, traj_est)
    ref_poses = traj_ref.poses_T_world_body[ref_idx]
    steps = np.linalg.norm(np.diff(ref_poses[:, :3, 3], axis=0), axis=1)
    marks = []
    travelled = 0.0
    for i, step in enumerate(steps, start=1):
        travelled += float(step)
        if travelled >= delta_m:
            marks.append(i)
            travelled = 0.0
    marks = np.asarray(marks, dtype=np.int64)
    pairs = np.stack([marks[:-1], marks[1:]], axis=1) if marks.size > 1 else np.zeros((0, 2), np.int64)
    if pairs.size == 0:
        raise EvaluationError(f"the reference path is too short for RPE with delta {delta_m} m")
    t_err, r_err = _relative_errors(ref_poses, traj_est.poses_T_world_body[est_idx], pairs)
    return ErrorStats.of(t_err), ErrorStats.of(np.degrees(r_err))


@dataclass(frozen=True)
class KittiErrors:
    t_rel_pct: float
    r_rel_deg_per_100m: float
    segments: int
    per_length: dict

    def as_dict(self) -> dict:
        return asdict(self)


def kitti_relative_errors(
    traj_ref: Trajectory,
    traj_est: Trajectory,
    lengths_m: tuple[float, ...] = KITTI_SEGMENT_LENGTHS_M,
    step: int = KITTI_FIRST_FRAME_STEP,
) -> KittiErrors:
    """The KITTI odometry devkit's t_rel (%) and r_rel (deg/100 m).

    Segments of each length start every `step` reference frames; path distances are summed over all
    reference poses; a segment counts when both its ends have an estimate. Errors average over all
    segments of all lengths.
    """
    ref_idx, est_idx = associate(traj_ref, traj_est)
    est_of_ref = np.full(len(traj_ref), -1, dtype=np.int64)
    est_of_ref[ref_idx] = est_idx
    dist = traj_ref.distances_m
    G = traj_ref.poses_T_world_body
    P = traj_est.poses_T_world_body
    firsts, lasts, seg_len = [], [], []
    for first in range(0, len(traj_ref), step):
        if est_of_ref[first] < 0:
            continue
        for length in lengths_m:
            last = int(np.searchsorted(dist, dist[first] + length, side="right"))
            if last >= len(traj_ref) or est_of_ref[last] < 0:
                continue
            firsts.append(first)
            lasts.append(last)
            seg_len.append(length)
    if not firsts:
        raise EvaluationError(
            f"no KITTI segment fits: the reference path is {dist[-1]:.1f} m, the shortest segment {min(lengths_m):.0f} m"
        )
    firsts, lasts, seg_len = np.array(firsts), np.array(lasts), np.array(seg_len)
    delta_ref = _general_relative(G[firsts], G[lasts])
    delta_est = _general_relative(P[est_of_ref[firsts]], P[est_of_ref[lasts]])
    E = np.linalg.inv(delta_est) @ delta_ref
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / seg_len
    r_err = geometry.rotation_angle_rad(E[:, :3, :3]) / seg_len
    per_length = {}
    for length in lengths_m:
        sel = seg_len == length
        if np.any(sel):
            per_length[f"{length:.0f}"] = {
                "t_rel_pct": float(100.0 * t_err[sel].mean()),
                "r_rel_deg_per_100m": float(np.degrees(r_err[sel].mean()) * 100.0),
                "segments": int(sel.sum()),
            }
    return KittiErrors(
        t_rel_pct=float(100.0 * t_err.mean()),
        r_rel_deg_per_100m=float(np.degrees(r_err.mean()) * 100.0),
        segments=int(firsts.size),
        per_length=per_length,
    )


def evaluate(
    traj_ref: Trajectory,
    traj_est: Trajectory,
    align: str = "se3",
    rpe_delta_frames: int = 1,
    rpe_delta_m: float = 100.0,
) -> dict:
    """Every metric of one estimate against its reference, after the chosen alignment.

    Keys: ape_rmse_m (and the other APE stats), rpe_trans_m / rpe_rot_deg (mean over pairs
    `rpe_delta_frames` apart), rpe_by_distance (stats at rpe_delta_m, when the path allows),
    t_rel_pct / r_rel_deg_per_100m (KITTI devkit; None when the path is under 100 m).
    """
    aligned, alignment = align_trajectory(traj_ref, traj_est, align)
    ref_idx, _ = associate(traj_ref, aligned)
    ape = ape_translation(traj_ref, aligned)
    rpe_t, rpe_r = rpe_by_frames(traj_ref, aligned, rpe_delta_frames)
    out: dict = {
        "alignment": align,
        "alignment_transform": alignment,
        "matched_poses": int(ref_idx.size),
        "ref_path_length_m": traj_ref.path_length_m,
        "ape_rmse_m": ape.rmse,
        "ape_mean_m": ape.mean,
        "ape_median_m": ape.median,
        "ape_max_m": ape.max,
        "ape": ape.as_dict(),
        "rpe_delta_frames": rpe_delta_frames,
        "rpe_trans_m": rpe_t.mean,
        "rpe_rot_deg": rpe_r.mean,
        "rpe_trans": rpe_t.as_dict(),
        "rpe_rot": rpe_r.as_dict(),
    }
    try:
        d_t, d_r = rpe_by_distance(traj_ref, aligned, rpe_delta_m)
        out["rpe_by_distance"] = {"delta_m": rpe_delta_m, "trans_m": d_t.as_dict(), "rot_deg": d_r.as_dict()}
    except EvaluationError:
        out["rpe_by_distance"] = None
    try:
        kitti = kitti_relative_errors(traj_ref, aligned)
        out["t_rel_pct"] = kitti.t_rel_pct
        out["r_rel_deg_per_100m"] = kitti.r_rel_deg_per_100m
        out["kitti"] = kitti.as_dict()
    except EvaluationError:
        out["t_rel_pct"] = None
        out["r_rel_deg_per_100m"] = None
        out["kitti"] = None
    return out
