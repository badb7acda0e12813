"""Realism of the simulated LiDAR: KISS-ICP (our adapter, deskewing with azimuth-recovered
per-point times) on a clean static clear-noon drive of about 1 km in each town style, scored with
the KITTI t_rel / r_rel. Real KITTI gives KISS-ICP about 0.5 % (00-10 mean). Prints JSON.

    .venv/bin/python -m bench.simulator_realism [--distance-m 1000] [--styles downtown suburb highway]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from a2do_slam import metrics
from a2do_slam.config import KissIcpConfig
from a2do_slam.datasets.kitti import point_times_from_azimuth
from a2do_slam.simulation.scenarios import MAX_SPEED_M_S, SCENARIOS
from a2do_slam.simulation.writer import FRAME_RATE_HZ, build_world
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Frame
from backend.kiss_icp_source import KissIcpOdometry

STYLE_TOWN = {"downtown": "Town01", "suburb": "Town02", "highway": "Town03"}


def run_scenario(name: str, distance_m: float, seed: int) -> dict:
    scenario = SCENARIOS[name]
    style = scenario.style
    frames = int(distance_m / (0.6 * MAX_SPEED_M_S[style]) * FRAME_RATE_HZ)
    world = build_world(scenario, frames, seed)
    rng = np.random.default_rng(seed)
    odometry = KissIcpOdometry(KissIcpConfig(voxel_size_m=1.0))
    poses = [np.eye(4)]
    t0 = time.perf_counter()
    timeline = scenario.timeline(world.duration_s)
    for i, stamp in enumerate(world.stamps_ns):
        conditions = timeline.at(int(stamp) * 1e-9)
        points, _ = world.lidar.scan(world.cast_at(int(stamp)), world.T_world_lidar(int(stamp) + world.lidar.column_offsets_ns()), conditions, rng)
        frame = Frame(i, int(stamp), points=points, point_times_s=point_times_from_azimuth(points, 0.1))
        motion = odometry.step(frame)
        if motion is not None:
            poses.append(poses[-1] @ motion.T_prev_curr)
    elapsed = time.perf_counter() - t0
    traj_ref = Trajectory(world.T_world_lidar(world.stamps_ns), world.stamps_ns, np.arange(frames))
    traj_est = Trajectory(np.array(poses), world.stamps_ns, np.arange(frames))
    m = metrics.evaluate(traj_ref, traj_est, align="none")
    return {"scenario": name, "style": style, "town": scenario.town, "frames": frames, "path_length_m": traj_ref.path_length_m,
            "t_rel_pct": m["t_rel_pct"], "r_rel_deg_per_100m": m["r_rel_deg_per_100m"], "seconds": elapsed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--distance-m", type=float, default=1000.0)
    parser.add_argument("--styles", nargs="*", default=list(STYLE_TOWN))
    parser.add_argument("--scenarios", nargs="*", default=None, help="scenario names instead of one clean drive per style")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    names = args.scenarios or [f"{STYLE_TOWN[s]}_static_clear_noon" for s in args.styles]
    results = [run_scenario(n, args.distance_m, args.seed) for n in names]
    print(json.dumps({"bench": "simulator_realism", "kitti_reference_t_rel_pct": 0.5, "target_range_pct": [0.3, 1.0], "results": results}, indent=2))


if __name__ == "__main__":
    main()
