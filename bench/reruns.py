"""Whether the same run, repeated, writes the same trajectories: the default hybrid mode on the
demo drive (its first frames), each run in a fresh process (TBB's thread count is fixed by the
first KISS-ICP of a process), with KISS-ICP on every core (`kiss_icp.max_threads: 0`, the
default) and on one.
Per trajectory file: how many of the reruns wrote the first run's bytes, and the largest
difference of any value (KITTI files, 10 significant digits); each run's frames per second.
Prints JSON (about 4 min).

    .venv/bin/python -m bench.reruns [--frames 60] [--runs 4]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.run_speed import demo_drive

FILES = ("trajectory.kitti.txt", "trajectory.tum.txt", "trajectory_learned.kitti.txt", "trajectory_icp.kitti.txt")


def rerun(drive: Path, out: Path, frames: int, max_threads: int) -> None:
    """One run of the default mode over the first `frames` frames, in its own process."""
    overrides = [f"dataset.max_frames={frames}", f"kiss_icp.max_threads={max_threads}", "run.record_mcap=false", "run.write_map=false"]
    cmd = [sys.executable, "-m", "a2do_slam.cli", "run", str(drive), "--out", str(out), "--no-plots"]
    for item in overrides:
        cmd += ["--set", item]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def compare_runs(run_dirs: list[Path]) -> dict:
    """Per file: reruns with the first run's bytes, and the largest absolute difference of a value."""
    result = {}
    for name in FILES:
        first = (run_dirs[0] / name).read_bytes()
        values = [np.loadtxt(d / name) for d in run_dirs]
        result[name] = {
            "same_bytes": sum((d / name).read_bytes() == first for d in run_dirs[1:]),
            "max_abs_difference": max(float(np.abs(v - values[0]).max()) for v in values[1:]),
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--runs", type=int, default=4)
    args = parser.parse_args()
    if args.runs < 2:
        parser.error("--runs: at least 2")
    drive = demo_drive(300)  # the drive bench.run_speed renders
    results = {"frames": args.frames, "runs": args.runs}
    with tempfile.TemporaryDirectory() as tmp:
        for max_threads in (0, 1):
            dirs = [Path(tmp) / f"threads{max_threads}_{k}" for k in range(args.runs)]
            for d in dirs:
                rerun(drive, d, args.frames, max_threads)
            results[f"max_threads_{max_threads}"] = compare_runs(dirs)
            results[f"max_threads_{max_threads}"]["fps"] = [json.loads((d / "timing.json").read_text())["fps"] for d in dirs]
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
