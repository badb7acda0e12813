"""The k-d tree of KISS-ICP's covariance (backend.kiss_icp_source.point_to_plane_covariance):
build and query time of each tree setting on the same local maps and registered scans, and
whether every setting finds the same neighbours. Prints JSON.

    .venv/bin/python -m bench.icp_covariance_tree [--data DRIVE] [--frames 120] [--repeats 3]

Without --data the bench drive of bench.run_speed (the demo scenario) is used. KISS-ICP runs on
one thread; the settings are timed in turn on each frame, so a slower minute of the machine
falls on all of them.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.spatial import cKDTree

from a2do_slam.config import KissIcpConfig
from a2do_slam.datasets.registry import open_sequence
from backend import kiss_icp_source

SETTINGS = {
    "default": {},
    "midpoint_16": {"balanced_tree": False, "compact_nodes": False},
    "midpoint_64": {"leafsize": 64, "balanced_tree": False, "compact_nodes": False},
    "midpoint_128": {"leafsize": 128, "balanced_tree": False, "compact_nodes": False},
}


def covariance_queries(data: str, frames: int) -> list[tuple[np.ndarray, np.ndarray, float, int]]:
    """(registered scan (N, 3), local map (M, 3), distance bound m, k) of each frame the
    covariance is computed for, captured from a KISS-ICP run over the first `frames` frames."""
    captured = []
    fit = kiss_icp_source.point_to_plane_covariance

    def capture(source_world, source_local, R, map_points, max_distance_m, neighbours, *args, **kwargs):
        captured.append((source_world.copy(), map_points.copy(), float(max_distance_m), min(neighbours, len(map_points))))
        return fit(source_world, source_local, R, map_points, max_distance_m, neighbours, *args, **kwargs)

    kiss_icp_source.point_to_plane_covariance = capture
    try:
        odometry = kiss_icp_source.KissIcpOdometry(KissIcpConfig(max_threads=1))
        for index, frame in enumerate(open_sequence(data)):
            if index >= frames:
                break
            odometry.step(frame)
    finally:
        kiss_icp_source.point_to_plane_covariance = fit
    return captured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.data is None:
        from bench.run_speed import demo_drive

        args.data = str(demo_drive(300))
    queries = covariance_queries(args.data, args.frames)
    build_ms = {name: [] for name in SETTINGS}
    query_ms = {name: [] for name in SETTINGS}
    differing = {name: 0 for name in SETTINGS}
    for source_world, map_points, bound_m, k in queries:
        reference = None
        for _ in range(args.repeats):
            for name, options in SETTINGS.items():
                t0 = time.perf_counter()
                tree = cKDTree(map_points, **options)
                t1 = time.perf_counter()
                dist, idx = tree.query(source_world, k=k, distance_upper_bound=bound_m)
                t2 = time.perf_counter()
                build_ms[name].append((t1 - t0) * 1e3)
                query_ms[name].append((t2 - t1) * 1e3)
                if reference is None:
                    reference = (dist, idx)
                elif not (np.array_equal(dist, reference[0]) and np.array_equal(idx, reference[1])):
                    differing[name] += 1
    results = {
        "data": args.data, "frames_with_covariance": len(queries), "repeats": args.repeats,
        "map_points_median": int(np.median([len(q[1]) for q in queries])),
        "scan_points_median": int(np.median([len(q[0]) for q in queries])),
        "settings": {
            name: {
                "build_ms_median": round(float(np.median(build_ms[name])), 3),
                "query_ms_median": round(float(np.median(query_ms[name])), 3),
                "build_and_query_ms_median": round(float(np.median(np.add(build_ms[name], query_ms[name]))), 3),
                "queries_with_other_neighbours": differing[name],
            }
            for name in SETTINGS
        },
    }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
