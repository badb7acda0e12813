"""Long drives in bounded mode: smoother update latency around keyframe 1 000 and 10 000, and
the memory of a 10 km run. Prints JSON.

    .venv/bin/python -m bench.long_drive [--keyframes 10000] [--km 10] [--skip-memory]

Latency: the backend alone on a simulated drive (exact IMU with noise, noisy odometry motions),
once with every keyframe in iSAM2 and once bounded (`smoother.window_keyframes`, 200 by
default); median and p99 over the 200 updates around each point, and their ratios.

Memory: `a2do_slam.pipeline.run` with configs/long_drive.yaml (bounded smoother, loop closure,
keyframe scans on disk, the map written at the end) in mode `imu`, over a simulated drive of
`--km` kilometres whose LiDAR scans are a bank of real simulator scans used in turn (rendering
10 000 scans would take hours here; the backend's memory depends on how many keyframes and
points it keeps, not on what they show). The network and KISS-ICP are left out: their state is
bounded by design (a fixed context of frames; KISS-ICP's local map drops far voxels). The
resident set size is sampled every 100 frames. For comparison the defaults (every keyframe in
iSAM2, scans in memory) run `--unbounded-km`; each run has a process of its own.
"""

from __future__ import annotations

import argparse
import multiprocessing
import json
import os
import platform
import resource
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from a2do_slam.config import load_config
from a2do_slam.pipeline import run
from a2do_slam.simulation.drive import Drive, SpeedProfile, default_T_body_imu, straight_then_turns
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import build_world
from a2do_slam.types import Calibration, Frame, ImuNoise, LidarModel, Sequence
from bench.backend_latency import update_latencies, window_stats
from tests.sim_backend import make_case

REPO = Path(__file__).resolve().parents[1]


def rss_mb() -> float:
    """Resident set size of this process now."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def latency_report(keyframes: int, window: int, full: bool = True) -> dict:
    case = make_case(keyframes / 10.0 - 0.01, seed=11, initial_speed_m_s=5.0)
    out = {}
    for name, w in ((("full", 0),) if full else ()) + (("bounded", window),):
        lat = update_latencies(case, w)
        early, late = window_stats(lat, 1000), window_stats(lat, keyframes - 100)
        out[name] = {
            "window_keyframes": w, "at_1000": early, f"at_{keyframes}": late,
            "median_ratio": late["median_ms"] / early["median_ms"], "p99_ratio": late["p99_ms"] / early["p99_ms"],
        }
    return out


class RecycledScansDrive(Sequence):
    """A simulated drive of the given length: exact poses and IMU, scans from a bank in turn."""

    def __init__(self, km: float, bank: list[np.ndarray], seed: int = 0):
        rng = np.random.default_rng(seed)
        duration_s = 120.0
        while True:  # the shortest whole-minute drive of the profile that covers the distance
            speed = SpeedProfile.random(duration_s, np.random.default_rng(seed), max_speed_m_s=16.0, v0_m_s=8.0)
            length_m = float(speed.evaluate(np.array([duration_s]))[0][0])
            if length_m >= km * 1000.0:
                break
            duration_s += 60.0
        drive = Drive(straight_then_turns(length_m * 1.2 + 200.0, seed), speed, duration_s)
        stamps_ns = np.round(np.arange(0.0, duration_s, 0.1) * 1e9).astype(np.int64)
        imu, _, _ = drive.imu(100.0, default_T_body_imu(), ImuNoise(), rng)
        super().__init__("recycled-scans", Calibration(T_body_imu=default_T_body_imu(), lidar=LidarModel()), stamps_ns, imu, drive.poses(stamps_ns))
        self.bank = bank

    def _load_frame(self, i: int) -> Frame:
        return Frame(i, int(self.stamps_ns[i]), points=self.bank[i % len(self.bank)])


def scan_bank(count: int) -> list[np.ndarray]:
    world = build_world(SCENARIOS["Town03_static_clear_noon"], count, seed=3)
    rng = np.random.default_rng(3)
    return [world.render_frame(i, rng, camera=False)["points"] for i in range(count)]


def memory_report(km: float, bank: list[np.ndarray], config_file: Path | None) -> dict:
    """One run over `km` of recycled scans with the config (None: the defaults), RSS sampled."""
    sequence = RecycledScansDrive(km, bank)
    travelled_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(sequence.ground_truth.poses_T_world_body[:, :3, 3], axis=0), axis=1))]
    config = load_config(config_file, ["run.mode=imu", "run.record_mcap=false"])
    samples = []
    frames = [0]

    def progress(n, info):
        frames[0] += n
        if frames[0] % 100 == 0:
            samples.append({"frame": frames[0], "km": float(travelled_m[frames[0] - 1] / 1000.0), "rss_mb": rss_mb()})

    start_mb = rss_mb()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = run("recycled-scans", config, Path(tmp) / "run", progress, sequence=sequence)
        wall_s = time.perf_counter() - t0
        map_mb = (Path(tmp) / "run" / "map.ply").stat().st_size / 2**20
    rss = np.array([s["rss_mb"] for s in samples])
    km_marks = np.array([s["km"] for s in samples])
    after_1km = rss[km_marks >= 1.0]
    return {
        "config": str(config_file.relative_to(REPO)) if config_file else "defaults",
        "km": float(travelled_m[-1] / 1000.0), "frames": summary.frames, "wall_s": wall_s, "bank_scans": len(bank),
        "mean_points_per_scan": float(np.mean([len(b) for b in bank])),
        "rss_mb_at_start": start_mb, "rss_mb_peak_during_frames": float(rss.max()),
        # The process's peak so far, the map's assembly at the end included.
        "rss_mb_peak_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "rss_mb_at_1km": float(after_1km[0]), "rss_mb_at_end": float(rss[-1]),
        "growth_mb_per_km_after_1km": float(np.polyfit(km_marks[km_marks >= 1.0], after_1km, 1)[0]),
        "rss_mb_per_km": {f"{k}": float(rss[np.argmin(np.abs(km_marks - k))]) for k in range(1, int(km_marks[-1]) + 1)},
        "map_ply_mb": map_mb,
        "loops": summary.metrics.get("loops") if summary.metrics else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keyframes", type=int, default=10_000)
    parser.add_argument("--window", type=int, default=200)
    parser.add_argument("--km", type=float, default=10.0)
    parser.add_argument("--bank", type=int, default=40)
    parser.add_argument("--unbounded-km", type=float, default=2.0, help="also run the defaults (all keyframes in iSAM2, scans in memory) this far; 0: skip")
    parser.add_argument("--skip-latency", action="store_true")
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--skip-full-latency", action="store_true", help="time the bounded mode only")
    args = parser.parse_args()
    out = {"bench": "long_drive", "machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}
    if not args.skip_latency:
        out["latency"] = latency_report(args.keyframes, args.window, full=not args.skip_full_latency)
        print(json.dumps(out["latency"]), flush=True)
    if not args.skip_memory:
        bank = scan_bank(args.bank)
        # Each run in a fresh process: memory freed by one run stays in the process's resident set.
        runs = [("memory_bounded", args.km, REPO / "configs" / "long_drive.yaml")]
        if args.unbounded_km > 0:
            runs.append(("memory_unbounded", args.unbounded_km, None))
        for key, km, config_file in runs:
            with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
                out[key] = pool.submit(memory_report, km, bank, config_file).result()
            print(json.dumps(out[key]), flush=True)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
