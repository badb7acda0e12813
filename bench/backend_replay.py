"""The backend again on a finished run's odometry, under other smoother settings. Prints JSON.

A run (`a2do-slam run`) leaves each source's trajectory (trajectory_<source>.tum.txt) and each
keyframe's sigmas and correlations per source (diagnostics.jsonl). This feeds the drive's IMU and those
motions, keyframe by keyframe, to a fresh smoother (with its cross-check) for each variant and
scores the trajectory as the run's metrics do (APE RMSE after an SE(3) alignment). A 600-frame
drive takes a second or two instead of the run's minutes, so backend settings can be compared on
the network's and KISS-ICP's real outputs without running either again. Each covariance is
rebuilt from the recorded sigmas and correlations, so the default settings give the run again
(a test checks it); runs recorded before the correlations were kept give diagonal covariances,
which leave out KISS-ICP's cross terms (the "default" variant's APE says how close that comes).

    .venv/bin/python -m bench.backend_replay runs/X/Town05_static_clear_noon=data/sim/heldout/Town05_static_clear_noon ... \\
        --variant "rot3e-4:smoother.relinearize_threshold_rot_rad=0.0003" [--sources learned,icp]

Each RUN=DRIVE pair is a run folder and the drive it ran on; a variant is NAME:key=value[,key=value]
(the keys of `a2do-slam run --set`: the smoother and crosscheck sections, and
run.learned_factor_inflation, which scales the recorded learned covariances by the checkpoint's
factor inflation). The smoother uses the IMU unless a variant says smoother.use_imu=false: for a
run in a mode without it, say so, and give --sources as that mode had them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from a2do_slam import geometry, metrics
from a2do_slam.config import Config, load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.pipeline import checkpoint_path, covariance_from
from a2do_slam.trajectory_io import read_trajectory
from a2do_slam.types import Motion
from backend.smoother import Smoother


def recorded_motions(run_dir: Path, sources: list[str]) -> tuple[list[int], list[list[Motion]]]:
    """Per keyframe of the run: its stamp and the motions of `sources` it had, rebuilt from the
    sources' trajectories and the recorded sigmas and correlations (runs from before the
    correlations were recorded: diagonal covariances)."""
    rows = [json.loads(line) for line in (run_dir / "diagnostics.jsonl").read_text().splitlines() if line.strip()]
    poses = {s: read_trajectory(run_dir / f"trajectory_{s}.tum.txt").poses_T_world_body for s in sources}
    for s, p in poses.items():
        if len(p) != len(rows):
            raise SystemExit(f"{run_dir}: trajectory_{s}.tum.txt has {len(p)} poses, diagnostics.jsonl {len(rows)} keyframes")
    stamps_ns, motions = [], []
    for k, row in enumerate(rows):
        stamps_ns.append(int(row["stamp_ns"]))
        step = []
        for s in sources:
            if k == 0 or s not in row["sigmas"]:
                continue
            covariance = covariance_from(row["sigmas"][s], row.get("correlations", {}).get(s))  # rotation first
            step.append(Motion(geometry.relative(poses[s][k - 1], poses[s][k]), covariance, s, stamps_ns[-1]))
        motions.append(step)
    return stamps_ns, motions


def learned_inflation(run_inflated: bool, config: Config) -> np.ndarray:
    """Per DoF, what the learned covariances recorded by the run are multiplied by so that they
    are the variant's: the checkpoint's factor inflation where only the variant has
    `run.learned_factor_inflation` on, its inverse where only the run had it."""
    if run_inflated == config.run.learned_factor_inflation:
        return np.ones(6)
    inflation = np.asarray(torch.load(checkpoint_path(config), map_location="cpu", weights_only=False)["factor_inflation"], dtype=np.float64)
    return inflation if config.run.learned_factor_inflation else 1.0 / inflation


def replay(sequence, stamps_ns: list[int], motions: list[list[Motion]], run_inflated: bool, overrides: list[str]):
    """The smoother of `overrides` over the recorded keyframes; its trajectory."""
    config = load_config(None, overrides)
    smoother = Smoother(sequence.calibration, config.smoother, config.crosscheck)
    inflation = learned_inflation(run_inflated, config)
    scaled = lambda m: Motion(m.T_prev_curr, m.covariance * np.sqrt(np.outer(inflation, inflation)), m.source, m.stamp_ns) if m.source == "learned" else m  # noqa: E731
    previous_ns = None
    for stamp_ns, step in zip(stamps_ns, ([scaled(m) for m in step] for step in motions)):
        smoother.add_imu(sequence.imu.between(previous_ns, stamp_ns))
        smoother.add_keyframe(stamp_ns, step)
        previous_ns = stamp_ns
    return smoother.trajectory()


def ape_se3_m(traj_ref, traj_est) -> float:
    aligned, _ = metrics.align_trajectory(traj_ref, traj_est, "se3")
    return float(metrics.ape_translation(traj_ref, aligned).rmse)


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, settings = text.partition(":")
    if not name or not settings:
        raise SystemExit(f"--variant {text!r}: expected NAME:key=value[,key=value]")
    return name, [s for s in settings.split(",") if s]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("pairs", nargs="+", help="RUN_DIR=DRIVE")
    parser.add_argument("--variant", action="append", default=[], help="NAME:key=value[,key=value]")
    parser.add_argument("--sources", default="learned,icp")
    args = parser.parse_args()
    sources = [s for s in args.sources.split(",") if s]
    variants = {"default": []} | dict(parse_variant(v) for v in args.variant)
    out = {"bench": "backend_replay", "sources": sources, "variants": variants, "runs": {}}
    for pair in args.pairs:
        run_text, _, drive_text = pair.partition("=")
        if not drive_text:
            raise SystemExit(f"{pair!r}: expected RUN_DIR=DRIVE")
        run_dir = Path(run_text)
        sequence = open_sequence(drive_text)
        stamps_ns, motions = recorded_motions(run_dir, sources)
        gt = read_trajectory(run_dir / "ground_truth.tum.txt")
        # Only this setting of the run's is read (its saved config may hold keys of another version).
        run_inflated = bool((yaml.safe_load((run_dir / "config.yaml").read_text()) or {}).get("run", {}).get("learned_factor_inflation", False))
        recorded = json.loads((run_dir / "metrics.json").read_text())["sources"]["fused"]["ape_rmse_m"]
        row = {"run_ape_m": recorded}
        for name, overrides in variants.items():
            t0 = time.perf_counter()
            row[name] = {"ape_m": ape_se3_m(gt, replay(sequence, stamps_ns, motions, run_inflated, overrides)), "seconds": time.perf_counter() - t0}
        out["runs"][run_dir.name] = row
    out["mean_ape_m"] = {name: float(np.mean([r[name]["ape_m"] for r in out["runs"].values()])) for name in variants}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
