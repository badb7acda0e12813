"""Loop closure on a simulated long drive with revisits: the run with KISS-ICP alone, open loop
and with configs/long_drive.yaml (loops on, bounded smoother, scans on disk). Prints JSON.

    .venv/bin/python -m bench.loop_closure_drive [--frames 2000] [--data data/bench/loop_drive] [--mode icp]

The drive is the `Town01_long_drive` preset (a random walk over the downtown grid, so it comes
back through intersections it has crossed), rendered LiDAR + IMU only; it is rendered once and
reused. Revisits counts the frames within 5 m of a ground-truth position passed at least 30 s
earlier.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from a2do_slam.config import load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.pipeline import run
from a2do_slam.simulation.provenance import render_mismatch
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate

REPO = Path(__file__).resolve().parents[1]


def revisits(positions_xyz: np.ndarray, stamps_s: np.ndarray, radius_m: float = 5.0, min_gap_s: float = 30.0) -> int:
    from scipy.spatial import cKDTree

    tree = cKDTree(positions_xyz[:, :2])
    count = 0
    for i, p in enumerate(positions_xyz[:, :2]):
        near = tree.query_ball_point(p, radius_m)
        count += any(stamps_s[i] - stamps_s[j] >= min_gap_s for j in near)
    return count


def accepted_loops(diagnostics: Path, gt_T_world_body: np.ndarray, true_within_m: float = 5.0) -> dict:
    """The accepted loops of a run (every frame a keyframe), each checked against the truth: true
    when the two keyframes are within `true_within_m` of each other."""
    accepted = {}
    for line in diagnostics.read_text().splitlines():
        for c in json.loads(line)["loops"]:
            if c["accepted"]:
                accepted[(c["query"], c["match"])] = c
    distances = [float(np.linalg.norm(gt_T_world_body[q, :3, 3] - gt_T_world_body[m, :3, 3])) for q, m in accepted]
    return {"count": len(accepted), "false": int(sum(d > true_within_m for d in distances)), "max_distance_m": max(distances, default=0.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--data", type=Path, default=Path("data/bench/loop_drive"))
    parser.add_argument("--mode", default="icp", help="run.mode of both runs")
    args = parser.parse_args()
    if render_mismatch(args.data, args.frames, args.seed, camera=False) is not None:
        simulate(SCENARIOS["Town01_long_drive"], args.frames, args.seed, args.data, camera=False)
    sequence = open_sequence(args.data)
    gt = sequence.ground_truth.interpolate(sequence.stamps_ns).poses_T_world_body
    out = {
        "bench": "loop_closure_drive", "frames": len(sequence),
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))),
        "revisit_frames": revisits(gt[:, :3, 3], sequence.stamps_ns * 1e-9), "runs": {},
    }
    out["mode"] = args.mode
    with tempfile.TemporaryDirectory() as tmp:
        for name, config_file in (("open_loop", None), ("long_drive", REPO / "configs" / "long_drive.yaml")):
            config = load_config(config_file, [f"run.mode={args.mode}", "run.record_mcap=false"])
            t0 = time.perf_counter()
            summary = run(args.data, config, Path(tmp) / name)
            fused = summary.metrics["sources"]["fused"]
            out["runs"][name] = {
                "wall_s": time.perf_counter() - t0, "ape_rmse_m": fused["ape_rmse_m"], "t_rel_pct": fused["t_rel_pct"],
                "loops": summary.metrics.get("loops"),
            }
            if config.loops.enabled:
                out["runs"][name]["accepted_loops"] = accepted_loops(Path(tmp) / name / "diagnostics.jsonl", gt)
            print(json.dumps({name: out["runs"][name]}), flush=True)
    out["ape_ratio_closed_over_open"] = out["runs"]["long_drive"]["ape_rmse_m"] / out["runs"]["open_loop"]["ape_rmse_m"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
