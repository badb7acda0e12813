"""The streaming step's temporal window: the shipped model's decoder run over its context from
the oldest step, with every step's heads and priors computed and with only the last step's (the
others `state_only`, as the odometry runs it), on the demo drive's context at frame 40.
Interleaved repeats; prints JSON.

    .venv/bin/python -m bench.streaming_window [--repeats 60]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from a2do_slam import pipeline
from a2do_slam.config import load_config
from a2do_slam.datasets import open_sequence
from bench.run_speed import demo_drive
from frontend.odometry import decode_window


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=60)
    args = parser.parse_args()
    sequence = open_sequence(demo_drive(300))
    odometry = pipeline.build_sources(sequence, load_config(None, ["run.mode=learned"]))[0]
    for i in range(40):
        odometry.step(sequence[i])
    context, model = odometry._context, odometry.model
    every, last_only = decode_window(model, context, False)[0], decode_window(model, context, True)[0]
    same = all(torch.equal(every[key], last_only[key]) for key in ("pose", "logvar", "keep", "prior_taken"))
    times_s: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeats):
        for state_only in (False, True):
            t0 = time.perf_counter()
            decode_window(model, context, state_only)
            times_s[state_only].append(time.perf_counter() - t0)
    print(json.dumps({
        "window_steps": len(context), "repeats": args.repeats, "same_outputs": same,
        "every_step_ms": float(np.median(times_s[False]) * 1e3), "last_step_only_ms": float(np.median(times_s[True]) * 1e3),
    }, indent=2))


if __name__ == "__main__":
    main()
