"""Backend speed: smoother update latency around keyframe 1 000 and 10 000, and IMU
preintegration cost per sample. Prints JSON.

    .venv/bin/python -m bench.backend_latency [--keyframes 10000]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gtsam
import numpy as np

from backend.imu import ImuIntegrator, preintegration_params
from backend.smoother import Smoother
from a2do_slam.config import SmootherConfig
from tests.sim_backend import make_case, noisy_motion


def window_stats(latencies_s: np.ndarray, center: int, half: int = 100) -> dict:
    w = latencies_s[max(0, center - half) : center + half] * 1e3
    return {"median_ms": float(np.median(w)), "p99_ms": float(np.percentile(w, 99)), "samples": int(w.size)}


def update_latencies(case, window_keyframes: int = 0) -> np.ndarray:
    """Seconds per smoother update (IMU + one noisy odometry motion a keyframe) over the case."""
    rng = np.random.default_rng(11)
    smoother = Smoother(case.calibration, SmootherConfig(window_keyframes=window_keyframes), initial_T_world_body=case.gt.poses_T_world_body[0])
    stamps = case.gt.stamps_ns
    motions = [None] + [noisy_motion(case.true_motion(k), 5e-4, 0.02, rng, "learned") for k in range(1, len(stamps))]
    latencies = np.zeros(len(stamps))
    for k, stamp in enumerate(stamps):
        imu = case.imu.between(None if k == 0 else int(stamps[k - 1]), int(stamp))
        t0 = time.perf_counter()
        smoother.add_imu(imu)
        smoother.add_keyframe(int(stamp), [] if k == 0 else [motions[k]])
        latencies[k] = time.perf_counter() - t0
    return latencies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--keyframes", type=int, default=10_000)
    args = parser.parse_args()
    case = make_case(args.keyframes / 10.0 - 0.01, seed=11, initial_speed_m_s=5.0)
    latencies = update_latencies(case)
    stamps = case.gt.stamps_ns
    # IMU preintegration alone: the integrator's cost per sample over the whole stream.
    integrator = ImuIntegrator(preintegration_params(case.calibration.imu_noise, case.calibration.T_body_imu, SmootherConfig()), gtsam.imuBias.ConstantBias())
    t0 = time.perf_counter()
    integrator.add(case.imu)
    per_sample_us = (time.perf_counter() - t0) / len(case.imu) * 1e6
    out = {
        "bench": "backend_latency",
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
        "keyframes": int(len(stamps)),
        "imu_samples": int(len(case.imu)),
        "update_latency_at_1000": window_stats(latencies, 1000),
        f"update_latency_at_{len(stamps)}": window_stats(latencies, len(stamps) - 100),
        "update_latency_overall": {"median_ms": float(np.median(latencies) * 1e3), "p99_ms": float(np.percentile(latencies, 99) * 1e3)},
        "imu_preintegration_us_per_sample": per_sample_us,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
