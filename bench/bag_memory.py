"""What opening a bag holds in memory and costs: a drive written as a ROS 2 bag (MCAP storage, by
`a2do-slam convert` in a process of its own), opened as a run opens it, then every frame read as a
run reads it. Prints JSON: the bag's size,
the frames' decoded bytes, the memory the open sequence holds (Python's and NumPy's allocations,
tracemalloc) and the peak resident size of the process, the time to open it and each frame's
median read time; and the time to decode one of its clouds (the median of five rounds over all).

    .venv/bin/python -m bench.bag_memory [--data data/demo/demo-300] [--memory-mb 1024]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/demo/demo-300"))
    parser.add_argument("--memory-mb", type=int, default=None, help="dataset.bag_frames_memory_mb (default: the config's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "drive_bag"
        subprocess.run([sys.executable, "-m", "a2do_slam.cli", "convert", str(args.data), "--out", str(bag)], check=True, capture_output=True)
        bag_bytes = sum(f.stat().st_size for f in bag.iterdir())
        rss_before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tracemalloc.start()
        t0 = time.perf_counter()
        config = DatasetConfig() if args.memory_mb is None else DatasetConfig(bag_frames_memory_mb=args.memory_mb)
        seq = open_sequence(bag, config)
        open_s = time.perf_counter() - t0
        held_bytes, open_peak_bytes = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        read_ms, decoded_bytes = [], 0
        for i in range(len(seq)):
            t0 = time.perf_counter()
            frame = seq[i]
            read_ms.append((time.perf_counter() - t0) * 1e3)
            decoded_bytes += sum(a.nbytes for a in (frame.points, frame.point_times_s, frame.image) if a is not None)
        decode_ms = cloud_decode_ms(bag)
        print(json.dumps({
            "bench": "bag_memory", "data": str(args.data), "bag_frames_memory_mb": config.bag_frames_memory_mb, "frames": len(seq), "bag_mb": round(bag_bytes / 1e6, 1),
            "decoded_frames_mb": round(decoded_bytes / 1e6, 1), "held_after_open_mb": round(held_bytes / 1e6, 2),
            "peak_while_opening_mb": round(open_peak_bytes / 1e6, 1),
            "max_rss_before_open_mb": round(rss_before_kib / 1024, 1), "max_rss_after_reading_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "open_s": round(open_s, 2), "frame_read_ms_median": round(float(np.median(read_ms)), 2),
            "cloud_decode_ms": round(decode_ms, 2),
        }, indent=2))


def cloud_decode_ms(bag: Path, rounds: int = 5) -> float:
    """ms to decode one of the bag's PointCloud2 messages (ros_messages.decode_pointcloud2)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from a2do_slam.datasets.ros_messages import decode_pointcloud2

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        connections = [c for c in reader.connections if c.msgtype.endswith("PointCloud2")]
        clouds = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
    times_s = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for msg in clouds:
            decode_pointcloud2(msg)
        times_s.append(time.perf_counter() - t0)
    return float(np.median(times_s)) / max(len(clouds), 1) * 1e3


if __name__ == "__main__":
    main()
