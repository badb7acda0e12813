"""Does road spray in heavy rain break the LiDAR's translation prior? Prints JSON.

The simulator's rain (drop-outs, returns from drops near the sensor, range noise, attenuation)
leaves out what a wet road adds in traffic: the plume of spray the tyres throw up behind each car,
the ego car's own included, which a LiDAR sees as a cloud of returns a few metres long (Walz et
al., "A Benchmark for Spray from Nearby Cutting Vehicles", ITSC 2021, arXiv 2108.10800). This
bench adds it to the LiDAR only, without changing the simulator: a box of droplets 8 m long,
2.4 m wide and 1.6 m high behind every car, whose first droplet along a ray returns at an
exponential free path of 1 / density metres (a ray that leaves the box first goes on to what
it would have hit). On the held-out town's static and dynamic drive in constant heavy rain by
day (rain 1.0 unless --rain says otherwise), with the true rotation given to the prior, it
scores the prior's translation of each step against the truth, per plume density (0: the
simulator's rain alone), with the prior's median inlier share.

    .venv/bin/python -m bench.lidar_spray [--frames 120] [--densities 0,0.5,2] [--rain 1.0] [--gate-start 1.0] [--neighbours all|one]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from a2do_slam import geometry
from a2do_slam.simulation.conditions import Conditions
from a2do_slam.simulation.raycast import Hits
from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, TOWNS, Scenario
from a2do_slam.simulation.town import MATERIAL_IDS
from a2do_slam.simulation.writer import World, build_world, frame_rng
from frontend.lidar_prior import INLIER_SHARE, LidarPriorConfig, LidarTranslationPrior

PLUME_SIZE_M = np.array([8.0, 2.4, 1.6])  # length behind the car, width, height over the road
CAR_HALF_LENGTH_M = 2.2  # the simulator's cars are 4.4 m long


def car_poses_xy_yaw(world: World, stamp_ns: int) -> list[tuple[np.ndarray, float]]:
    """Ground position and heading of the ego car and of every other car at `stamp_ns`."""
    poses = [world.drive.poses(np.array([stamp_ns])).poses_T_world_body[0]]
    if world.traffic is not None:
        t_s = stamp_ns * 1e-9
        for drive, speed, offset_s in world.traffic.cars:
            # As Traffic.scene_at places them: round and round their own routes.
            tau = (t_s + offset_s) % max(drive.path_length_m / speed - 1.0, 1.0)
            poses.append(drive.poses(np.array([int(tau * 1e9)])).poses_T_world_body[0])
    return [(T[:2, 3], float(np.arctan2(T[1, 0], T[0, 0]))) for T in poses]


def with_spray(cast, cars: list[tuple[np.ndarray, float]], density_per_m: float, rng: np.random.Generator):
    """`cast` with a plume of spray behind each car: a ray's first droplet inside a plume returns."""

    def spray_cast(origins: np.ndarray, directions: np.ndarray) -> Hits:
        hits = cast(origins, directions)
        range_m, material, normal = hits.range_m.copy(), hits.material.copy(), hits.normal.copy()
        half = PLUME_SIZE_M / 2
        for xy, yaw in cars:
            c, s = np.cos(yaw), np.sin(yaw)
            centre = np.array([xy[0] - c * (CAR_HALF_LENGTH_M + half[0]), xy[1] - s * (CAR_HALF_LENGTH_M + half[0]), half[2]])
            # Rays in the plume's frame (x along the car), (N, 3).
            rel = origins - centre
            o = np.stack([rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c, rel[:, 2]], axis=1)
            d = np.stack([directions[:, 0] * c + directions[:, 1] * s, -directions[:, 0] * s + directions[:, 1] * c, directions[:, 2]], axis=1)
            # Slab test: where each ray enters and leaves the box, before its own hit.
            with np.errstate(divide="ignore", invalid="ignore"):
                t_a, t_b = (-half - o) / d, (half - o) / d
            enter = np.maximum(np.nanmax(np.minimum(t_a, t_b), axis=1), 0.0)
            leave = np.minimum(np.nanmin(np.maximum(t_a, t_b), axis=1), range_m)
            inside = np.nonzero(leave > enter)[0]
            if inside.size == 0:
                continue
            # The first droplet along the ray: an exponential free path from where it enters.
            t = enter[inside] - np.log(rng.random(inside.size)) / density_per_m
            returned = t < leave[inside]
            idx = inside[returned]
            range_m[idx], material[idx], normal[idx] = t[returned], MATERIAL_IDS["car"], -directions[idx]
        return Hits(range_m, normal, material, hits.object_id)

    return spray_cast


def prior_errors(world: World, frames: int, seed: int, density_per_m: float, prior_cfg: LidarPriorConfig) -> dict:
    """The LiDAR prior's step errors (truth from the sensor's poses), the scans' near returns, and
    on the steps off by more than 0.1 m the forward error and how far the nearest other car was."""
    prior = LidarTranslationPrior(world.lidar.model, world.lidar.columns, prior_cfg)
    T_world_lidar = world.T_world_lidar(world.stamps_ns[:frames])
    errors, near_counts, nearest_car_m, inlier_shares = [], [], [], []
    for i in range(frames):
        stamp = int(world.stamps_ns[i])
        cast = world.cast_at(stamp)
        cars = car_poses_xy_yaw(world, stamp)
        if density_per_m > 0:
            cast = with_spray(cast, cars, density_per_m, np.random.default_rng([seed, 7, i]))
        conditions = world.scenario.timeline(world.duration_s).at(stamp * 1e-9)
        points, _ = world.lidar.scan(cast, world.T_world_lidar(stamp + world.lidar.column_offsets_ns()), conditions, frame_rng(seed, i))
        near_counts.append(int((np.linalg.norm(points[:, :3], axis=1) < 10.0).sum()))
        nearest_car_m.append(min((float(np.linalg.norm(xy - cars[0][0])) for xy, _ in cars[1:]), default=None))  # None: no other car
        T_prev_curr = geometry.relative(T_world_lidar[i - 1], T_world_lidar[i]) if i > 0 else np.eye(4)
        step = prior.step(points, geometry.so3_log(T_prev_curr[:3, :3]))
        if i > 1:  # the first step starts the damping from zero
            errors.append(step[:3] - T_prev_curr[:3, 3])
            inlier_shares.append(float(step[INLIER_SHARE]))
    err = np.array(errors)  # (steps, 3) forward, left, up
    norm = np.linalg.norm(err, axis=1)
    off = norm > 0.1
    return {
        "steps": len(err),
        "rms_m": [round(float(v), 4) for v in np.sqrt((err**2).mean(axis=0))],
        "median_norm_m": round(float(np.median(norm)), 4),
        "share_over_0.1_m": round(float(off.mean()), 3),
        "returns_within_10_m": int(np.median(near_counts)),
        "inlier_share_median": round(float(np.median(inlier_shares)), 4),  # of the scan's surface points
        "forward_error_over_0.1_m": [round(float(e), 3) for e in err[off, 0]],
        "nearest_car_m_over_0.1_m": [None if d is None else round(d, 1) for d, o in zip(nearest_car_m[2:], off) if o],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--seed", type=int, default=905)
    parser.add_argument("--densities", default="0,0.5,2", help="plume densities, 1/m (0: the simulator's rain alone)")
    parser.add_argument("--rain", type=float, default=1.0, help="the rain's severity, held over both drives")
    parser.add_argument("--gate-start", type=float, default=LidarPriorConfig().gate_start_m, help="the prior's first outlier gate, m")
    parser.add_argument("--neighbours", default=LidarPriorConfig().neighbours, choices=("all", "one"), help="the prior's neighbour rule")
    args = parser.parse_args()
    densities = [float(x) for x in args.densities.split(",")]
    prior_cfg = replace(LidarPriorConfig(), gate_start_m=args.gate_start, neighbours=args.neighbours)
    style, town_seed = TOWNS[HELD_OUT_TOWN]
    out = {"bench": "lidar_spray", "frames": args.frames, "seed": args.seed, "rain": args.rain, "gate_start_m": args.gate_start, "neighbours": args.neighbours, "plume_size_m": PLUME_SIZE_M.tolist(), "drives": {}}
    for dynamic in (False, True):
        name = f"{HELD_OUT_TOWN}_{'dynamic' if dynamic else 'static'}_rain"
        scenario = Scenario(name, HELD_OUT_TOWN, style, town_seed, dynamic, "rain", constant=Conditions(rain=args.rain))
        world = build_world(scenario, args.frames, args.seed)
        out["drives"][name] = {str(density): prior_errors(world, args.frames, args.seed, density, prior_cfg) for density in densities}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
