"""The default run on other LiDARs than the models were trained on: held-out drives rendered
with KITTI's HDL-64E, a Hesai PandarXT-32 (32 beams from +15 to -16 degrees) and a Velodyne
VLP-16 (16 beams from +15 to -15; the same route, seed and camera), each run in the default mode
with its sensor's model, and the other sensors' also with the HDL-64E taken as their model (a bag
without a lidar: block or preset). Per drive and case: APE and t_rel of the fused, learned and
KISS-ICP trajectories, the network's 1- and 2-sigma coverage, points per scan, the run's rate.
Prints JSON.

    .venv/bin/python -m bench.lidar_sensor [--data data/sim/lidar_sensor] [--frames 200] [--sensors hdl64e,pandar_xt32,vlp16] [--model MODEL]

--model runs another model file than the shipped one (a copy refitted for a sensor, README).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
from pathlib import Path

import numpy as np

from a2do_slam.coverage import coverage
from a2do_slam.config import load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.pipeline import run
from a2do_slam.simulation.provenance import render_mismatch
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.types import LidarModel

SCENARIO_NAMES = ("Town05_static_clear_noon", "Town05_dynamic_foggy_noon")
SENSORS = ("hdl64e", "pandar_xt32", "vlp16")
SEED = 900
CAMERA_SCALE = 0.5


def rendered(data: Path, scenario: str, sensor: str, frames: int) -> Path:
    """The drive, rendered unless this simulator already wrote it with these settings."""
    drive = data / sensor / scenario
    if render_mismatch(drive, frames, SEED, CAMERA_SCALE, True, sensor) is not None:
        simulate(SCENARIOS[scenario], frames, SEED, drive, camera_scale=CAMERA_SCALE, lidar_sensor=sensor)
    return drive


def run_figures(drive: Path, out_dir: Path, lidar: LidarModel | None = None, model: Path | None = None) -> dict:
    """The default run over the drive (its LiDAR model replaced by `lidar`, the model by `model`,
    where given)."""
    config = load_config(None, ["run.record_mcap=false", "run.write_map=false"] + ([f"run.checkpoint={model}"] if model else []))
    sequence = open_sequence(drive, config.dataset)
    if lidar is not None:
        sequence.calibration = dataclasses.replace(sequence.calibration, lidar=lidar)
    summary = run(drive, config, out_dir, sequence=sequence)
    points = [len(sequence[i].points) for i in range(0, len(sequence), max(1, len(sequence) // 10))]
    out = {"points_per_scan": float(np.mean(points)), "frames_per_s": summary.timing["fps"]}
    for name, m in summary.metrics["sources"].items():
        out[name] = {"ape_m": m["ape_rmse_m"], "t_rel_pct": m["t_rel_pct"]}
    # How often the network's per-step translation errors fall inside its 1 and 2 sigma.
    out["learned"]["coverage"] = coverage(out_dir, "learned")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/sim/lidar_sensor"))
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--sensors", default=",".join(SENSORS), help="comma-separated, of " + ", ".join(SENSORS))
    parser.add_argument("--model", type=Path, default=None, help="a model file to run instead of the shipped LVIO")
    args = parser.parse_args()
    sensors = [s for s in args.sensors.split(",") if s]
    unknown = sorted(set(sensors) - set(SENSORS))
    if unknown:
        raise SystemExit(f"unknown sensors {', '.join(unknown)}; known: {', '.join(SENSORS)}")
    logging.basicConfig(level=logging.WARNING)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in SCENARIO_NAMES:
            results[scenario] = {}
            for sensor in sensors:
                drive = rendered(args.data, scenario, sensor, args.frames)
                results[scenario][sensor] = run_figures(drive, Path(tmp) / scenario / sensor, model=args.model)
                if sensor != "hdl64e":
                    as_hdl = Path(tmp) / scenario / f"{sensor}_as_hdl64e"
                    results[scenario][f"{sensor}_taken_as_hdl64e"] = run_figures(drive, as_hdl, lidar=LidarModel(), model=args.model)
    model = str(args.model) if args.model else "shipped"
    print(json.dumps({"frames": args.frames, "seed": SEED, "camera_scale": CAMERA_SCALE, "model": model, "drives": results}, indent=2))


if __name__ == "__main__":
    main()
