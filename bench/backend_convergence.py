"""How far the smoother's incremental estimate is from the optimum of its own graph. Prints JSON.

Simulated drives (tests.sim_backend: exact truth, the simulator's noisy, biased IMU) with an
odometry whose errors are white and whose covariance is exactly right (per step, rotation 0.3
mrad, forward 8 mm, sideways 1.5 mm, vertical 0.33 mm: the shipped LVIO's typical sigmas on the
held-out drives). For each variant of the smoother settings: iSAM2's graph error at its estimate
against the error Levenberg-Marquardt reaches over the same graph from there (the optimum, near
enough), the APE RMSE (SE(3)-aligned) of both, the APE of the odometry alone, and the seconds.
An odometry this consistent should not get worse with the IMU added.

    .venv/bin/python -m bench.backend_convergence [--seeds 4] [--seconds 60] \\
        [--variant "rot3e-4:smoother.relinearize_threshold_rot_rad=0.0003"]

A variant is NAME:key=value[,key=value] in `a2do-slam run --set`'s keys (its smoother section is
used), as in bench.backend_replay.
"""

from __future__ import annotations

import argparse
import json
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from a2do_slam import geometry
from a2do_slam.config import SmootherConfig, load_config
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Motion
from backend.smoother import Smoother
from bench.backend_replay import ape_se3_m, parse_variant
from tests.sim_backend import make_case, run_smoother

ODOMETRY_SIGMA = np.array([3e-4, 3e-4, 3e-4, 8e-3, 1.5e-3, 3.3e-4])  # rotation (rad), then translation (m)


def consistent_odometry(case, rng) -> list[Motion | None]:
    """The true motion of each step perturbed by ODOMETRY_SIGMA, with that covariance."""
    motions: list[Motion | None] = [None]
    for k in range(1, len(case.gt)):
        d = rng.normal(size=6) * ODOMETRY_SIGMA
        T = case.true_motion(k) @ geometry.make_pose(geometry.so3_exp(d[:3]), d[3:])
        motions.append(Motion(T, np.diag(ODOMETRY_SIGMA**2), "learned", int(case.gt.stamps_ns[k])))
    return motions


def graph_and_estimate(smoother: Smoother) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    factors = smoother.isam.getFactorsUnsafe()
    graph = gtsam.NonlinearFactorGraph()
    for i in range(factors.size()):
        if factors.at(i) is not None:  # slots of removed factors stay empty
            graph.push_back(factors.at(i))
    return graph, smoother.isam.calculateEstimate()


def optimum(graph, start: gtsam.Values, stamps_ns) -> tuple[float, Trajectory]:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    values = gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()
    poses = np.array([values.atPose3(X(k)).matrix() for k in range(len(stamps_ns))])
    return float(graph.error(values)), Trajectory(poses, np.asarray(stamps_ns, dtype=np.int64))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--variant", action="append", default=[])
    args = parser.parse_args()
    variants = {"default": []} | dict(parse_variant(v) for v in args.variant)
    out = {"bench": "backend_convergence", "odometry_sigma": ODOMETRY_SIGMA.tolist(), "variants": variants, "drives": []}
    for seed in range(args.seeds):
        case = make_case(args.seconds, seed=seed, initial_speed_m_s=8.0)
        motions = consistent_odometry(case, np.random.default_rng(100 + seed))
        odometry_only = Smoother(case.calibration, SmootherConfig(use_imu=False), initial_T_world_body=case.gt.poses_T_world_body[0])
        run_smoother(case, odometry_only, lambda k: [motions[k]])
        row = {"seed": seed, "path_m": float(case.gt.path_length_m), "odometry_only_ape_m": ape_se3_m(case.gt, odometry_only.trajectory())}
        for name, overrides in variants.items():
            t0 = time.perf_counter()
            smoother = Smoother(case.calibration, load_config(None, overrides).smoother, initial_T_world_body=case.gt.poses_T_world_body[0])
            run_smoother(case, smoother, lambda k: [motions[k]])
            seconds = time.perf_counter() - t0
            graph, estimate = graph_and_estimate(smoother)
            error_opt, traj_opt = optimum(graph, estimate, smoother.stamps_ns)
            row[name] = {
                "graph_error": float(graph.error(estimate)),
                "graph_error_optimum": error_opt,
                "ape_m": ape_se3_m(case.gt, smoother.trajectory()),
                "ape_optimum_m": ape_se3_m(case.gt, traj_opt),
                "seconds": seconds,
            }
        out["drives"].append(row)
    drives = out["drives"]
    out["mean"] = {"odometry_only_ape_m": float(np.mean([d["odometry_only_ape_m"] for d in drives]))} | {
        name: {key: float(np.mean([d[name][key] for d in drives])) for key in drives[0][name]} for name in variants
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
