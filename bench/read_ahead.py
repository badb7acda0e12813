"""Reading frames ahead against reading each in the loop: the default run on the demo drive with
run.read_ahead_frames 0 and 1, interleaved (A B, B A, ...) so that the machine's drifts fall on
both. Prints the frames per second of each run, the per-stage medians and each pair's ratio as JSON.

    .venv/bin/python -m bench.read_ahead [--frames 150] [--pairs 4]

The drive is the one bench.run_speed renders (data/bench/demo-300).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from a2do_slam.config import load_config
from a2do_slam.pipeline import run
from bench.run_speed import demo_drive


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--pairs", type=int, default=4)
    args = parser.parse_args()
    drive = demo_drive(300)
    runs = {0: [], 1: []}
    with tempfile.TemporaryDirectory() as tmp:
        for pair in range(args.pairs):
            for ahead in (0, 1) if pair % 2 == 0 else (1, 0):
                config = load_config(None, [f"dataset.max_frames={args.frames}", f"run.read_ahead_frames={ahead}"])
                summary = run(drive, config, Path(tmp) / f"ahead{ahead}-{pair}")
                stages = {k: round(v["median"], 1) for k, v in summary.timing["stages_ms"].items()}
                runs[ahead].append({"fps": summary.timing["fps"], "stages_ms": stages, "ape_learned_m": summary.metrics["sources"]["learned"]["ape_rmse_m"]})
    ratios = [b["fps"] / a["fps"] for a, b in zip(runs[0], runs[1])]
    print(json.dumps({"frames": args.frames, "read_ahead_0": runs[0], "read_ahead_1": runs[1], "fps_ratio_1_over_0": ratios}, indent=2))


if __name__ == "__main__":
    main()
