"""KISS-ICP in its worker process against KISS-ICP in the run's process: the default run on the
demo drive with kiss_icp.worker_process true and false, interleaved (A B, B A, ...) so that the
machine's drifts fall on both. Prints the frames per second of each run, its stage medians, each
pair's ratio, and whether the two wrote the same KISS-ICP and learned trajectories, as JSON.

    .venv/bin/python -m bench.source_worker [--frames 150] [--pairs 4] [--kiss-threads 0]

The drive is the one bench.run_speed renders (data/bench/demo-300). With --kiss-threads 0
(KISS-ICP's default, every core) the fused trajectory's last digits can differ from run to run
either way (python -m bench.reruns); KISS-ICP's own and the network's do not.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from a2do_slam.config import load_config
from a2do_slam.pipeline import run
from bench.run_speed import demo_drive

COMPARED = ("trajectory_icp.kitti.txt", "trajectory_learned.kitti.txt", "trajectory.kitti.txt")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--pairs", type=int, default=4)
    parser.add_argument("--kiss-threads", type=int, default=0)
    args = parser.parse_args()
    drive = demo_drive(300)
    runs: dict[str, list] = {"in_process": [], "worker": []}
    same = {name: True for name in COMPARED}
    with tempfile.TemporaryDirectory() as tmp:
        for pair in range(args.pairs):
            order = ("in_process", "worker") if pair % 2 == 0 else ("worker", "in_process")
            for where in order:
                overrides = [f"dataset.max_frames={args.frames}", f"kiss_icp.max_threads={args.kiss_threads}", f"kiss_icp.worker_process={where == 'worker'}"]
                summary = run(drive, load_config(None, overrides), Path(tmp) / f"{where}-{pair}")
                stages = {k: round(v["median"], 1) for k, v in summary.timing["stages_ms"].items()}
                runs[where].append({"fps": round(summary.timing["fps"], 3), "frame_ms_median": round(summary.timing["frame_ms"]["median"], 1), "stages_ms": stages})
            for name in COMPARED:
                same[name] &= (Path(tmp) / f"worker-{pair}" / name).read_bytes() == (Path(tmp) / f"in_process-{pair}" / name).read_bytes()
    ratios = [round(w["fps"] / h["fps"], 3) for h, w in zip(runs["in_process"], runs["worker"])]
    print(json.dumps({
        "frames": args.frames, "kiss_threads": args.kiss_threads, **runs,
        "fps_ratio_worker_over_in_process": ratios, "median_ratio": statistics.median(ratios), "same_bytes": same,
    }, indent=2))


if __name__ == "__main__":
    main()
