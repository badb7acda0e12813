"""The plots of a comparison: per sequence the top-down trajectories of every method against GT,
translation and rotation error against distance, and the network's keep decisions beside the
condition timeline and the cross-check's decisions; over all sequences, APE bars per condition."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.errors import EvaluationError
from a2do_slam.metrics import align_trajectory, associate
from a2do_slam.plots import draw_paths, pyplot, save_figure
from a2do_slam.simulation.provenance import read_description
from a2do_slam.trajectory_io import read_trajectory

log = logging.getLogger(__name__)

# The names a report's plots take in its folder: what an earlier report there wrote and this one
# does not (a sequence or method left out this time) is removed, so the folder shows this report.
PLOT_PATTERNS = ("ape_by_condition.png", "trajectories_*.png", "errors_*.png", "decisions_*.png")

COLORS = {"a2do-lvio": "tab:blue", "a2do-vio": "tab:orange", "a2do-lio": "tab:green", "kiss-icp": "tab:olive", "imu": "tab:gray", "fused": "tab:red"}


def _load(out_dir: Path, name: str, methods: list[str]):
    traj_ref, trajs = None, {}
    for m in methods:
        run_dir = out_dir / "runs" / name / m
        if traj_ref is None and (run_dir / "ground_truth.tum.txt").is_file():
            traj_ref = read_trajectory(run_dir / "ground_truth.tum.txt", "tum")
        if (run_dir / "trajectory.tum.txt").is_file():
            trajs[m] = read_trajectory(run_dir / "trajectory.tum.txt", "tum")
    return traj_ref, trajs


def plot_sequence(out_dir: Path, dataset: Path, methods: list[str]) -> list[Path]:
    plt = pyplot()
    name = Path(dataset).name
    traj_ref, trajs = _load(out_dir, name, methods)
    if traj_ref is None:
        return []
    aligned = {}
    for m, t in trajs.items():
        try:
            aligned[m] = align_trajectory(traj_ref, t, "se3")[0]
        except EvaluationError:
            pass  # too few poses matched the ground truth: the report's tables say so
    p_ref = traj_ref.positions_xyz
    written = []
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_paths(ax, traj_ref, aligned, "none", styles={m: (COLORS.get(m), m) for m in aligned})  # aligned above
    ax.set_title(f"{name}: top-down, SE(3)-aligned")
    written.append(save_figure(fig, out_dir / f"trajectories_{name}.png", dpi=100))

    distance = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p_ref, axis=0), axis=1))]
    fig, (ax_t, ax_r) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for m, t in aligned.items():
        ref_idx, est_idx = associate(traj_ref, t)  # poses paired by frame or stamp
        err_t = np.linalg.norm(t.positions_xyz[est_idx] - p_ref[ref_idx], axis=1)
        R_err = np.einsum("nji,njk->nik", traj_ref.poses_T_world_body[ref_idx, :3, :3], t.poses_T_world_body[est_idx, :3, :3])
        err_r = np.degrees(geometry.rotation_angle_rad(R_err))
        ax_t.plot(distance[ref_idx], err_t, color=COLORS.get(m), label=m)
        ax_r.plot(distance[ref_idx], err_r, color=COLORS.get(m), label=m)
    ax_t.set(ylabel="translation error (m)", title=f"{name}: error against distance (SE(3)-aligned)")
    ax_r.set(ylabel="rotation error (deg)", xlabel="distance travelled (m)")
    for a in (ax_t, ax_r):
        a.grid(alpha=0.3)
    ax_t.legend(loc="upper left", fontsize=8)
    written.append(save_figure(fig, out_dir / f"errors_{name}.png", dpi=100))
    decisions = plot_decisions(out_dir, dataset, methods)
    return written + ([decisions] if decisions else [])


def plot_decisions(out_dir: Path, dataset: Path, methods: list[str]) -> Path | None:
    """Condition timeline, the network's keep probabilities and decisions (and, for the fused
    LVIO, the LiDAR's share of the forward translation), the cross-check."""
    name = Path(dataset).name
    source_run = next((m for m in ("fused", "a2do-lvio", "a2do-vio", "a2do-lio") if m in methods), None)
    if source_run is None:
        return None
    run_dir = out_dir / "runs" / name / source_run
    diag_path = run_dir / "diagnostics.jsonl"
    if not diag_path.is_file():
        return None
    rows = [json.loads(line) for line in diag_path.read_text().splitlines() if line.strip()]
    plt = pyplot()
    t = np.array([r["stamp_ns"] for r in rows]) * 1e-9
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [1.2, 2, 1.2]})
    description = read_description(Path(dataset))
    if description is not None:
        # The conditions of each processed frame, by its number in the drive (frames may be skipped).
        every_frame = description["conditions_per_frame"]
        shown = [(tt, every_frame[r["index"]]) for tt, r in zip(t, rows) if 0 <= r["index"] < len(every_frame)]
        t_shown = np.array([tt for tt, _ in shown])
        for key, color, scale, label in (("fog_beta_per_m", "tab:gray", 20.0, "fog beta x20 (1/m)"), ("rain", "tab:blue", 1.0, "rain"), ("night", "black", 1.0, "night"), ("glare", "gold", 1.0, "glare"), ("lens_occlusion", "tab:brown", 1.0, "lens occlusion")):
            v = np.array([c.get(key, 0.0) for _, c in shown]) * scale
            if np.any(v > 0):
                axes[0].plot(t_shown, v, color=color, label=label)
        if axes[0].lines:
            axes[0].legend(loc="upper left", fontsize=7, ncol=3)
        else:
            axes[0].text(0.01, 0.5, "clear noon throughout", transform=axes[0].transAxes, fontsize=8)
    axes[0].set(ylabel="condition", title=f"{name}: conditions, keep decisions ({source_run}), cross-check")
    learned = [(tt, r["learned"]) for tt, r in zip(t, rows) if r.get("learned")]
    if learned:
        tl = np.array([x[0] for x in learned])
        for i, (mod, color) in enumerate((("lidar", "tab:green"), ("visual", "tab:orange"), ("imu", "tab:purple"))):
            prob = np.array([x[1]["keep_prob"][mod] for x in learned])
            keep = np.array([x[1]["keep"][mod] for x in learned], float)
            axes[1].plot(tl, prob, color=color, label=f"{mod} keep probability")
            axes[1].scatter(tl[keep < 0.5], np.full((keep < 0.5).sum(), -0.08 - 0.06 * i), color=color, marker="|", s=30)
        # A model that fuses the LiDAR's and the camera's translations: the LiDAR's forward share.
        share = [(tt, x["lidar_weight"][0]) for tt, x in learned if "lidar_weight" in x]
        if share:
            ts, ws = np.array(share).T
            axes[1].plot(ts, ws, color="tab:green", linestyle=":", label="LiDAR share of forward translation")
        axes[1].set_ylim(-0.3, 1.05)
        axes[1].legend(loc="lower right", fontsize=7)
    shares = learned and any("lidar_weight" in x for _, x in learned)
    axes[1].set(ylabel=("keep probability, LiDAR share" if shares else "keep probability") + "\n(ticks: dropped)")
    for source, level, color in (("learned", 2, "tab:blue"), ("icp", 1, "tab:olive")):
        dropped = np.array([source in r["crosscheck"]["dropped"] for r in rows])
        down = np.array([source in r["crosscheck"]["downweighted"] for r in rows])
        axes[2].scatter(t[dropped], np.full(dropped.sum(), level), color=color, marker="x", s=14, label=f"{source} dropped")
        axes[2].scatter(t[down], np.full(down.sum(), level - 0.3), color=color, marker=".", s=10, label=f"{source} down-weighted")
    axes[2].set_yticks([0.7, 1, 1.7, 2], ["icp dw", "icp drop", "learned dw", "learned drop"], fontsize=7)
    axes[2].set_ylim(0.4, 2.3)
    axes[2].set(xlabel="time (s)")
    for a in axes:
        a.grid(alpha=0.3)
    return save_figure(fig, out_dir / f"decisions_{name}.png", dpi=100)


def plot_ape_bars(out_dir: Path, methods: list[str], result: dict) -> Path:
    plt = pyplot()
    names = list(result["sequences"])
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(names) + 2), 4.5))
    width = 0.8 / max(len(methods), 1)
    for j, m in enumerate(methods):
        values = [result["sequences"][n]["methods"][m]["ape_rmse_m"] or np.nan for n in names]
        ax.bar(np.arange(len(names)) + (j - (len(methods) - 1) / 2) * width, values, width, color=COLORS.get(m), label=m)
    labels = [result["sequences"][n].get("condition", {}).get("scenario", n) for n in names]
    ax.set_xticks(np.arange(len(names)), [lbl.replace("_", "\n", 1) for lbl in labels], fontsize=8)
    finished = any((result["sequences"][n]["methods"][m]["ape_rmse_m"] or 0) > 0 for n in names for m in methods)
    if finished:
        ax.set_yscale("log")
    else:  # a log axis has nothing to span: say so instead
        ax.text(0.5, 0.5, "no run finished with an APE", transform=ax.transAxes, ha="center")
    ax.set(ylabel="APE RMSE (m, log scale)" if finished else "APE RMSE (m)", title="APE per sequence and method (lower is better)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside the bars, never over them
    return save_figure(fig, out_dir / "ape_by_condition.png", dpi=100)


def plot_all(out_dir: Path, datasets: list[Path], methods: list[str], result: dict) -> list[Path]:
    paths = [plot_ape_bars(out_dir, methods, result)]
    for d in datasets:
        paths += plot_sequence(out_dir, Path(d), methods)
    remove_stale_plots(out_dir, paths)
    return paths


def remove_stale_plots(out_dir: Path, written: list[Path]) -> list[str]:
    """Remove the plots (PLOT_PATTERNS) in out_dir that are not among `written`; their names."""
    keep = {Path(p).resolve() for p in written}
    stale = sorted(p for pattern in PLOT_PATTERNS for p in Path(out_dir).glob(pattern) if p.is_file() and p.resolve() not in keep)
    for path in stale:
        path.unlink()
    if stale:
        log.info("removed an earlier report's plots in %s: %s", out_dir, ", ".join(p.name for p in stale))
    return [p.name for p in stale]
