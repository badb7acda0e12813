"""The IMU noise the samples carry against their calibration's (a2do_slam.datasets.imu_noise):
per dataset, the second-difference densities over its frames, and their ratio to the
calibration's; for the real EuRoC snippet also the standstill's over its first 0.5 s and the
second differences over all of its IMU. Prints JSON.

    .venv/bin/python -m bench.imu_noise [--data data/sim data/demo] [--euroc ../shared/data/euroc_v101_micro]

--data: folders searched for simulated drives (any folder with a scenario.json), the ones the
benches and the demo rendered; a simulated run keeps its calibration's noise where every ratio is
below NOISE_TAKEN_RATIO (2).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.datasets.gyro_bias import estimate_gyro_bias_at_rest
from a2do_slam.datasets.imu_noise import NOISE_TAKEN_RATIO, SENSORS, stream_noise
from bench.rendered import add_data_argument, rendered_drives


def ratios(sequence) -> dict | None:
    """The stream's densities over the frames and their ratio to the calibration's, per sensor."""
    measured = stream_noise(sequence.imu, int(sequence.stamps_ns[0]), int(sequence.stamps_ns[-1]))
    if measured is None:
        return None
    cal = sequence.calibration.imu_noise
    return {sensor: {"stream": getattr(measured, key), "calibration": getattr(cal, key), "ratio": getattr(measured, key) / getattr(cal, key)} for sensor, key, _ in SENSORS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_argument(parser)
    parser.add_argument("--euroc", type=Path, default=Path("../shared/data/euroc_v101_micro"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    drives = rendered_drives(args.data)
    simulated = {}
    for drive in drives:
        simulated[str(drive)] = ratios(open_sequence(drive, DatasetConfig()))
    all_ratios = np.array([[r[s]["ratio"] for s, _, _ in SENSORS] for r in simulated.values() if r is not None]).reshape(-1, len(SENSORS))
    out = {
        "noise_taken_ratio": NOISE_TAKEN_RATIO,
        "simulated": {
            "drives": len(simulated),
            "ratio_min": dict(zip([s for s, _, _ in SENSORS], all_ratios.min(axis=0).tolist())) if len(all_ratios) else None,
            "ratio_max": dict(zip([s for s, _, _ in SENSORS], all_ratios.max(axis=0).tolist())) if len(all_ratios) else None,
            "per_drive": simulated,
        },
    }
    if args.euroc.is_dir():
        euroc = open_sequence(args.euroc, DatasetConfig())
        imu = euroc.imu
        at_rest = estimate_gyro_bias_at_rest(imu, int(euroc.stamps_ns[0]), 0.5, 9.81, args.euroc, 0).noise
        whole = stream_noise(imu, int(imu.stamps_ns[0]), int(imu.stamps_ns[-1]))
        out["euroc"] = {"over_frames": ratios(euroc), "standstill_0.5s": at_rest.as_dict(), "whole_imu": whole.as_dict()}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
