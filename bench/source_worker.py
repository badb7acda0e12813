"""KISS-ICP in its worker process against KISS-ICP in the run's process: the default run on the
demo drive three ways, interleaved (the order rotates from round to round, so that the machine's
drifts fall on all three): KISS-ICP in the run's process (kiss_icp.worker_process false), in its
worker given each frame at the frame's turn, and in its worker given the next frame as soon as
this frame's odometry is in (the default: it registers beside this frame's smoother, map and
recording). Prints the frames per second of each run, its stage medians, each round's ratios to
the default, and whether the three wrote the same KISS-ICP and learned trajectories, as JSON.

    .venv/bin/python -m bench.source_worker [--frames 150] [--rounds 4] [--kiss-threads 0]

The drive is the one bench.run_speed renders (data/bench/demo-300). With --kiss-threads 0
(KISS-ICP's default, every core) the fused trajectory's last digits can differ from run to run
either way (python -m bench.reruns); KISS-ICP's own and the network's do not.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from contextlib import nullcontext
from pathlib import Path
from unittest import mock

from a2do_slam.config import load_config
from a2do_slam.pipeline import run
from a2do_slam.source_worker import SourceWorker
from bench.run_speed import demo_drive

COMPARED = ("trajectory_icp.kitti.txt", "trajectory_learned.kitti.txt", "trajectory.kitti.txt")
DEFAULT = "worker_ahead"
# Each way: whether KISS-ICP has its worker, and whether the next frame goes to it ahead.
WAYS = {"in_process": (False, False), "worker_at_its_turn": (True, False), DEFAULT: (True, True)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--kiss-threads", type=int, default=0)
    args = parser.parse_args()
    drive = demo_drive(300)
    names = list(WAYS)
    runs: dict[str, list] = {name: [] for name in names}
    same = {name: True for name in COMPARED}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for way in names[k % 3:] + names[:k % 3]:
                worker, ahead = WAYS[way]
                overrides = [f"dataset.max_frames={args.frames}", f"kiss_icp.max_threads={args.kiss_threads}", f"kiss_icp.worker_process={worker}"]
                # At its turn: the frame sent ahead is not sent (the step submits it itself).
                at_its_turn = nullcontext() if ahead else mock.patch.object(SourceWorker, "submit_ahead", lambda self, frame: None)
                with at_its_turn:
                    summary = run(drive, load_config(None, overrides), Path(tmp) / f"{way}-{k}")
                stages = {s: round(v["median"], 1) for s, v in summary.timing["stages_ms"].items()}
                runs[way].append({"fps": round(summary.timing["fps"], 3), "frame_ms_median": round(summary.timing["frame_ms"]["median"], 1), "stages_ms": stages})
            for name in COMPARED:
                same[name] &= len({(Path(tmp) / f"{way}-{k}" / name).read_bytes() for way in names}) == 1
    ratios = {way: [round(d["fps"] / r["fps"], 3) for r, d in zip(runs[way], runs[DEFAULT])] for way in names if way != DEFAULT}
    print(json.dumps({
        "frames": args.frames, "kiss_threads": args.kiss_threads, **runs,
        "fps_ratio_default_over": ratios, "median_ratio": {way: statistics.median(r) for way, r in ratios.items()}, "same_bytes": same,
    }, indent=2))


if __name__ == "__main__":
    main()
