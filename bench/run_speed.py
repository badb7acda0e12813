"""Speed of the whole run: the default hybrid mode (IMU + learned + KISS-ICP, MCAP recording on)
against KISS-ICP alone on the same simulated frames, with per-stage times; and the default with
KISS-ICP in the run's process instead of its worker (kiss_icp.worker_process: false). The learned
frontend runs at its shipped size (reported). Prints JSON.

    .venv/bin/python -m bench.run_speed [--frames 300] [--checkpoint PATH]

The drive (the demo scenario, full camera resolution) is cached under data/bench/.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from a2do_slam.config import load_config
from a2do_slam.pipeline import run
from a2do_slam.simulation.provenance import render_mismatch
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate


def demo_drive(frames: int, scenario: str = "demo") -> Path:
    """The bench drive (full camera resolution) under data/bench/, rendered where it is not
    there as this simulator renders it."""
    drive = Path("data/bench") / f"{scenario}-{frames}"
    if render_mismatch(drive, frames, seed=0, camera_scale=1.0, camera=True) is not None:
        simulate(SCENARIOS[scenario], frames, 0, drive)
    return drive


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--scenario", default="demo")
    parser.add_argument("--checkpoint", default=None, help="default: the shipped model")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    drive = demo_drive(args.frames, args.scenario)
    results = {"frames": args.frames, "scenario": args.scenario}
    common = [f"run.device={args.device}"] + ([f"run.checkpoint={args.checkpoint}"] if args.checkpoint else [])
    with tempfile.TemporaryDirectory() as tmp:
        runs = (
            ("kiss_icp_only", ["run.mode=icp", "run.record_mcap=false", "run.write_map=false"]), ("default", []),
            ("default_kiss_icp_in_process", ["kiss_icp.worker_process=false"]),
        )
        for name, overrides in runs:
            summary = run(drive, load_config(None, common + overrides), Path(tmp) / name)
            t = summary.timing
            results[name] = {
                "fps": t["fps"], "frame_ms": t["frame_ms"], "stages_ms": {k: v["median"] for k, v in t["stages_ms"].items()},
                "model": t["model"], "sources": t["sources"],
                "ape_rmse_m": {s: m.get("ape_rmse_m") for s, m in summary.metrics["sources"].items()},
            }
    results["default_over_kiss_time_ratio"] = results["kiss_icp_only"]["fps"] / results["default"]["fps"]
    results["in_process_over_kiss_time_ratio"] = results["kiss_icp_only"]["fps"] / results["default_kiss_icp_in_process"]["fps"]
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
