"""PNG plots of runs: top-down trajectories against ground truth, error along the path, the
network's keep decisions over time and the map from above; a training's epochs. Each function
reads a run's (or a training's) folder and returns what it wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from a2do_slam.errors import EvaluationError
from a2do_slam.metrics import align_trajectory, associate
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_trajectory

SOURCE_STYLE = {"fused": ("tab:red", "fused"), "learned": ("tab:blue", "learned (A2DO)"), "icp": ("tab:green", "KISS-ICP")}


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path, dpi: int = 110) -> Path:
    """Lay out, write and close a figure; returns its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return Path(path)


def load_run_trajectories(run_dir: Path) -> tuple[Trajectory | None, dict[str, Trajectory]]:
    """Ground truth (or None) and each source's trajectory of a run folder."""
    run_dir = Path(run_dir)
    gt_path = run_dir / "ground_truth.tum.txt"
    traj_ref = read_trajectory(gt_path, "tum") if gt_path.is_file() else None
    out = {"fused": read_trajectory(run_dir / "trajectory.tum.txt", "tum")}
    for path in sorted(run_dir.glob("trajectory_*.tum.txt")):
        out[path.name[len("trajectory_"):-len(".tum.txt")]] = read_trajectory(path, "tum")
    return traj_ref, out


def ground_plane(positions_xyz: np.ndarray) -> tuple[int, int]:
    """The two axes a path spreads over most, in order: (x, y) for a z-up world, (x, z) for
    KITTI's camera frame (y down); the top-down view of a ground vehicle."""
    spread = np.ptp(positions_xyz, axis=0) if len(positions_xyz) else np.ones(3)
    i, j = sorted(np.argsort(spread)[1:])
    return int(i), int(j)


def draw_paths(ax, traj_ref: Trajectory | None, trajs: dict[str, Trajectory], alignment: str = "se3", styles: dict | None = None) -> bool:
    """Top-down view of every trajectory on ax (the ground plane of the reference, else of the
    first), aligned onto the reference where there is one; True if every one was aligned (a
    trajectory with too few poses matched is drawn as estimated). styles: name -> (colour,
    label), SOURCE_STYLE's by default."""
    styles = SOURCE_STYLE if styles is None else styles
    i, j = ground_plane((traj_ref if traj_ref is not None else next(iter(trajs.values()))).positions_xyz)
    if traj_ref is not None:
        p = traj_ref.positions_xyz
        ax.plot(p[:, i], p[:, j], color="black", lw=2.0, label="ground truth")
        ax.plot(p[0, i], p[0, j], "ko", ms=6)
    aligned_all = traj_ref is not None
    for name, traj in trajs.items():
        if traj_ref is not None:
            try:
                traj, _ = align_trajectory(traj_ref, traj, alignment)
            except EvaluationError:
                aligned_all = False  # too few poses matched: drawn as estimated
        color, label = styles.get(name, (None, name))
        p = traj.positions_xyz
        ax.plot(p[:, i], p[:, j], color=color, lw=1.2, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{'xyz'[i]} (m)")
    ax.set_ylabel(f"{'xyz'[j]} (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return aligned_all


def _draw_errors(ax, traj_ref: Trajectory, trajs: dict[str, Trajectory], alignment: str = "se3") -> int:
    """Position error of every trajectory (aligned, poses paired with the reference's by stamp
    or frame) against the reference's distance travelled; how many were drawn."""
    p_ref = traj_ref.positions_xyz
    distance = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p_ref, axis=0), axis=1))]
    drawn = 0
    for name, traj in trajs.items():
        try:
            aligned, _ = align_trajectory(traj_ref, traj, alignment)
        except EvaluationError:
            continue  # too few poses matched the reference
        ref_idx, est_idx = associate(traj_ref, aligned)
        err = np.linalg.norm(aligned.positions_xyz[est_idx] - p_ref[ref_idx], axis=1)
        color, label = SOURCE_STYLE.get(name, (None, name))
        ax.plot(distance[ref_idx], err, color=color, label=label)
        drawn += 1
    ax.set_xlabel("distance travelled (m)")
    ax.set_ylabel("position error (m)")
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(loc="best")
    return drawn


def plot_trajectories(run_dir: Path, out_path: Path | None = None, title: str | None = None) -> Path:
    """Top-down view of every source, SE(3)-aligned onto the ground truth when there is one."""
    plt = pyplot()
    traj_ref, trajs = load_run_trajectories(run_dir)
    fig, ax = plt.subplots(figsize=(7, 7))
    aligned_all = draw_paths(ax, traj_ref, trajs)
    ax.set_title(title or f"{Path(run_dir).name}: top-down" + (", SE(3)-aligned" if aligned_all else ""))
    return save_figure(fig, Path(out_path or Path(run_dir) / "trajectories.png"))


def plot_errors(run_dir: Path, out_path: Path | None = None) -> Path | None:
    """Translation error of every source (after SE(3) alignment) against distance travelled."""
    traj_ref, trajs = load_run_trajectories(run_dir)
    if traj_ref is None:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    if not _draw_errors(ax, traj_ref, trajs):
        plt.close(fig)
        return None
    ax.set_title("absolute position error along the drive")
    return save_figure(fig, Path(out_path or Path(run_dir) / "errors.png"))


def plot_evaluation(traj_ref: Trajectory, traj_est: Trajectory, out_path: Path, alignment: str, est_label: str = "estimate") -> Path:
    """`a2do-slam evaluate --plot`: the estimate beside the reference from above and its
    position error along the path, both after the evaluation's alignment."""
    plt = pyplot()
    fig, (ax_paths, ax_errors) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    trajs = {est_label: traj_est}
    aligned = draw_paths(ax_paths, traj_ref, trajs, alignment)
    names = {"se3": "SE(3)", "sim3": "Sim(3)"}
    ax_paths.set_title("top-down" + (f", {names[alignment]}-aligned" if aligned and alignment in names else ""))
    _draw_errors(ax_errors, traj_ref, trajs, alignment)
    ax_errors.set_title("absolute position error along the path")
    return save_figure(fig, Path(out_path))


def plot_keep(run_dir: Path, out_path: Path | None = None) -> Path | None:
    """The network's keep probability per modality over time, and the cross-check's flags."""
    path = Path(run_dir) / "diagnostics.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    rows = [r for r in rows if r.get("learned")]
    if not rows:
        return None
    plt = pyplot()
    t = np.array([r["stamp_ns"] for r in rows]) * 1e-9
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for m, color in (("lidar", "tab:green"), ("visual", "tab:orange"), ("imu", "tab:purple")):
        prob = np.array([r["learned"]["keep_prob"][m] for r in rows])
        ax.plot(t, prob, color=color, label=f"{m} keep probability")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("keep probability")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    flagged = np.array([bool(r["crosscheck"]["dropped"] or r["crosscheck"]["downweighted"]) for r in rows])
    ax2.fill_between(t, 0, flagged.astype(float), step="mid", color="tab:red", alpha=0.6)
    ax2.set_yticks([0, 1], ["ok", "flagged"])
    ax2.set_xlabel("time (s)")
    ax2.set_title("cross-check", fontsize=9)
    fig.suptitle("temporal filter decisions and cross-check over the drive")
    return save_figure(fig, Path(out_path or Path(run_dir) / "keep.png"))


def plot_map(run_dir: Path, out_path: Path | None = None, max_points: int = 400_000) -> Path | None:
    """Bird's-eye view of map.ply (height-coloured, or the camera's colours) with the fused
    trajectory on top."""
    from a2do_slam.pointcloud_io import read_ply

    map_path = Path(run_dir) / "map.ply"
    if not map_path.is_file():
        return None
    xyz, rgb = read_ply(map_path, max_points)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 8))
    order = np.argsort(xyz[:, 2])  # the highest points drawn last, on top
    if rgb is not None:
        ax.set_facecolor("black")  # the camera's colours read better on a dark ground
        ax.scatter(xyz[order, 0], xyz[order, 1], c=rgb[order] / 255.0, s=1.0, marker=".", linewidths=0)
    else:
        lo, hi = np.percentile(xyz[:, 2], [2, 98]) if len(xyz) else (0.0, 1.0)
        sc = ax.scatter(xyz[order, 0], xyz[order, 1], c=xyz[order, 2], cmap="viridis", vmin=lo, vmax=hi, s=1.0, marker=".", linewidths=0)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="height (m)")
    fused = read_trajectory(Path(run_dir) / "trajectory.tum.txt", "tum").poses_T_world_body[:, :3, 3]
    ax.plot(fused[:, 0], fused[:, 1], color="tab:red", lw=1.0, label="fused trajectory")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best")
    ax.set_title(f"{Path(run_dir).name}: map, bird's-eye view ({len(xyz)} points shown)")
    return save_figure(fig, Path(out_path or Path(run_dir) / "map_bev.png"), dpi=130)


# The files plot_run can write into a run's folder.
RUN_PLOTS = ("trajectories.png", "errors.png", "keep.png", "map_bev.png")


def plot_run(run_dir: Path) -> list[Path]:
    return [p for p in (plot_trajectories(run_dir), plot_errors(run_dir), plot_keep(run_dir), plot_map(run_dir)) if p is not None]


def plot_training(train_dir: Path, out_path: Path | None = None) -> Path | None:
    """A training folder's epochs: the translation errors in training and validation, the keep
    rates per modality (warm-up epochs shaded), and the validation's sigma coverage against the
    bands it should lie in; best.pt's epoch marked. None before the first epoch."""
    from a2do_slam.training_folder import TRAINING_PLOT, summarize_training

    summary = summarize_training(train_dir)
    history = summary["history"]
    if not history:
        return None
    plt = pyplot()
    epoch = np.array([h["epoch"] + 1 for h in history])
    fig, (ax_err, ax_keep, ax_cov) = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax in (ax_err, ax_keep, ax_cov):
        for e in epoch[[bool(h.get("warmup")) for h in history]]:
            ax.axvspan(e - 0.5, e + 0.5, color="0.9", lw=0)
        ax.grid(alpha=0.3)
    ax_err.plot(epoch, [h["global_t"] for h in history], "o-", color="tab:blue", label="training, window-composed")
    ax_err.plot(epoch, [h["local_t"] for h in history], "o--", color="tab:blue", alpha=0.6, label="training, per step")
    ax_err.plot(epoch, [h["val_global_t"] for h in history], "s-", color="tab:red", label="validation, window-composed")
    ax_err.plot(epoch, [h["val_local_t"] for h in history], "s--", color="tab:red", alpha=0.6, label="validation, per step")
    if summary["best_epoch"] is not None:
        best = history[summary["best_epoch"] - 1]
        ax_err.plot([summary["best_epoch"]], [best["val_global_t"]], "*", ms=16, color="gold", mec="k", label="best.pt")
    ax_err.set_yscale("log")
    ax_err.set_ylabel("translation error (m^2)")
    ax_err.legend(fontsize=8)
    for m, color, label in (("lidar", "tab:green", "LiDAR"), ("visual", "tab:orange", "camera"), ("imu", "tab:purple", "IMU")):
        ax_keep.plot(epoch, [h[f"keep_{m}"] for h in history], "o-", color=color, label=label)
    ax_keep.set_ylim(-0.05, 1.05)
    ax_keep.set_ylabel("keep rate (training)")
    ax_keep.legend(fontsize=8, loc="lower right")
    ax_cov.axhspan(0.60, 0.76, color="tab:blue", alpha=0.12)
    ax_cov.axhspan(0.85, 0.99, color="tab:red", alpha=0.12)
    ax_cov.plot(epoch, [h["coverage_1sigma"] for h in history], "o-", color="tab:blue", label="inside 1 sigma (band 60-76 %)")
    ax_cov.plot(epoch, [h["coverage_2sigma"] for h in history], "o-", color="tab:red", label="inside 2 sigma (band 85-99 %)")
    ax_cov.set_ylim(0.4, 1.02)
    ax_cov.set_ylabel("validation coverage")
    ax_cov.set_xlabel("epoch (warm-up shaded)")
    ax_cov.legend(fontsize=8, loc="lower right")
    planned = f"/{summary['epochs']}" if summary["epochs"] is not None else ""
    fig.suptitle(f"{Path(train_dir).name}: {len(history)}{planned} epochs, {summary['state']}")
    return save_figure(fig, Path(out_path or Path(train_dir) / TRAINING_PLOT))
