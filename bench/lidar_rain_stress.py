"""Does the temporal filter drop the LiDAR once rain breaks it? The simulator's heavy rain
(severity 1.0: a quarter of the returns lost, 3 % of the beams returning from drops within 12 m,
twice the range noise) leaves the LiDAR prior as good as at clear noon, so keeping the LiDAR
there is right. This bench renders the held-out town's static drive in constant rain past that
severity (a stress test outside the range the simulator is calibrated for: at 2.0 half the
returns are gone, at 3.0 three quarters, at 3.5 seven eighths, the near drops and the range
noise growing with them) and runs each model as it is and with its LiDAR treated as missing:
APE, the LiDAR's keep rate, the share of steps whose translation is the LiDAR prior's, and the
scan's returns. Where the model without its LiDAR does better, the filter should drop it.
Prints JSON.

    .venv/bin/python -m bench.lidar_rain_stress [--rain 1.0 2.0 3.0 3.5] [--frames 200] [--model lvio=PATH ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.conditions import Conditions
from a2do_slam.simulation.provenance import render_mismatch
from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.trajectory import Trajectory
from bench.frontend_accuracy import compose, run_models, scores
from frontend.model import MODALITIES
from frontend.odometry import A2doOdometry

MODEL_DIR = Path(__file__).resolve().parents[1] / "frontend" / "models"
DEFAULT_MODELS = ("lvio", "lio", "lvio_fused")


def rain_drive(rain: float, frames: int, seed: int, data: Path, camera_scale: float) -> Path:
    """The held-out static drive in constant rain of this severity (rendered once, then reused
    while this simulator rendered it with these settings)."""
    base = SCENARIOS[f"{HELD_OUT_TOWN}_static_rain_s3"]
    name = f"{HELD_OUT_TOWN}_static_rain_x{rain:g}"
    out = data / name
    if render_mismatch(out, frames=frames, seed=seed, camera_scale=camera_scale, camera=True) is None:
        return out
    scenario = dataclasses.replace(base, name=name, weather=f"rain_x{rain:g}", constant=Conditions(rain=rain))
    return simulate(scenario, frames, seed, out, workers=1, camera_scale=camera_scale)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rain", type=float, nargs="+", default=[1.0, 2.0, 3.0, 3.5])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seed", type=int, default=900)
    parser.add_argument("--camera-scale", type=float, default=0.5)
    parser.add_argument("--data", type=Path, default=Path("data/sim/rain-stress"))
    parser.add_argument("--model", action="append", default=[], help="name=checkpoint (default: the shipped LVIO, LIO and fused LVIO)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    models = dict(m.split("=", 1) for m in args.model) or {n: str(MODEL_DIR / f"a2do_compact_{n}.pt") for n in DEFAULT_MODELS}
    odometries = {}
    for name, path in models.items():  # each model as it is and without its LiDAR
        odometries[name] = A2doOdometry.from_checkpoint(path, args.device, per_step=True)
        odometries[f"{name}-without-lidar"] = A2doOdometry.from_checkpoint(path, args.device, per_step=True, drop_modalities=("lidar",))
    results = {"models": models, "drives": {}}
    for rain in args.rain:
        path = rain_drive(rain, args.frames, args.seed, args.data, args.camera_scale)
        seq = open_sequence(path)
        frames = len(seq)
        poses = seq.ground_truth.interpolate(seq.stamps_ns[:frames]).poses_T_world_body
        traj_ref = Trajectory(poses, seq.stamps_ns[:frames])
        returns = [len(seq[i].points) for i in range(0, frames, 10)]  # every tenth scan
        row = {"rain": rain, "frames": frames, "returns_per_scan_mean": float(np.mean(returns)), "methods": {}}
        for name, out in run_models(odometries, seq, frames).items():
            s = scores(traj_ref, compose(poses[0], out["motions"]))
            s["keep_rate"] = dict(zip(MODALITIES, out["keep"].mean(axis=0).round(4).tolist()))
            s["prior_taken_rate"] = round(float(out["prior_taken"].mean()), 4)
            if out["prior_motions"]:  # the priors alone: the gyro's rotation, the LiDAR's translation
                s["gyro_lidar_prior_ape_rmse_m"] = scores(traj_ref, compose(poses[0], out["prior_motions"]))["ape_rmse_m"]
            row["methods"][name] = s
        for name in models:  # would dropping the LiDAR have been the better call?
            kept, dropped = row["methods"][name], row["methods"][f"{name}-without-lidar"]
            row["methods"][name]["lidar_worth_keeping"] = bool(kept["ape_rmse_m"] <= dropped["ape_rmse_m"])
        results["drives"][path.name] = row
        print(json.dumps({path.name: row}), flush=True)
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
