"""What a model's temporal filter decides on the drives it was trained on, per condition (the six
of the simulator's WEATHERS first, then any other the config's drives have, e.g. dense fog). Over the
config's training drives (the first N of each condition), in the training's windows (11 frames,
the decoder's state fresh at each window's start), at inference's argmax: the share of steps
each modality is kept and the median and smallest margin of its keep logit over its drop logit
(a margin near zero is a decision the Gumbel noise of training still flips). With --worth, also
what the decisions are worth: the window-composed translation's error as the filter decides, with
every modality kept and with each one dropped. Prints JSON.

    .venv/bin/python -m bench.filter_decisions --model frontend/models/a2do_compact_lvio_fused.pt \\
        [--model runs/train/compact_lvio_fused_filter/best.pt] [--config configs/train_compact_lvio_fused_filter.yaml] [--per-condition 2] [--worth]

The frames and priors come from the config's cache (a model needs its priors cached or computes them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from a2do_slam.config import load_config
from a2do_slam.simulation.scenarios import WEATHERS
from frontend.checkpoint import load_checkpoint
from frontend.data import WindowDataset
from frontend.losses import window_global_t
from frontend.model import MODALITIES
from frontend.train import _prepared

CONDITIONS = tuple(f"{traffic}_{weather}" for weather in WEATHERS for traffic in ("static", "dynamic"))  # the six, clear noon first


def condition_of(path: str) -> str:
    """A drive's condition from its scenario name (TownNN_condition), e.g. static_dense_fog."""
    return Path(path).name.split("_", 1)[1]


def decisions(model, sequences: list[str], cache_dir: str, window: int) -> dict:
    """Keep share (argmax) and margins per modality over the windows of `sequences`."""
    logits = []
    hook = model.temporal.register_forward_hook(lambda module, inputs, output: logits.append(output.detach()))
    try:
        loader = DataLoader(WindowDataset(_prepared(sequences, model.config, cache_dir), window, window), batch_size=8)
        with torch.no_grad():
            for b in loader:
                model(b["vertex"], b["normal"], b["rgb"], b["imu"], b["present"], None, b["rot_prior"], b.get("lidar_prior"), b.get("visual_prior"))
    finally:
        hook.remove()
    margin = torch.cat([x.reshape(-1, len(MODALITIES), 2) for x in logits]).diff(dim=-1)[..., 0]  # (steps, M) keep minus drop
    return {
        "steps": int(margin.shape[0]),
        "keep_rate": {m: round(float((margin[:, k] > 0).float().mean()), 4) for k, m in enumerate(MODALITIES)},
        "margin_median": {m: round(float(margin[:, k].median()), 3) for k, m in enumerate(MODALITIES)},
        "margin_min": {m: round(float(margin[:, k].min()), 3) for k, m in enumerate(MODALITIES)},
    }


def worth(model, sequences: list[str], cache_dir: str, window: int) -> dict:
    """What each modality's decision is worth over the windows of `sequences`: the mean squared
    error of the window-composed translation (as training's global_t, m^2) as the filter decides,
    with every modality kept, and with one dropped (the others kept)."""
    loader = DataLoader(WindowDataset(_prepared(sequences, model.config, cache_dir), window, window), batch_size=8)
    forced = {"filter": None, "all_kept": -1, **{f"{m}_dropped": k for k, m in enumerate(MODALITIES)}}
    sums, windows = dict.fromkeys(forced, 0.0), 0
    with torch.no_grad():
        for b in loader:
            B, T = b["present"].shape[:2]
            for name, k in forced.items():
                keep = None
                if k is not None:
                    keep = torch.ones(B, T, len(MODALITIES))  # (B, T, M)
                    if k >= 0:
                        keep[..., k] = 0.0
                out = model(b["vertex"], b["normal"], b["rgb"], b["imu"], b["present"], keep, b["rot_prior"], b.get("lidar_prior"), b.get("visual_prior"))
                sums[name] += float(window_global_t(out["pose"], b["motion"]).sum())
            windows += B
    return {name: round(v / max(windows, 1), 7) for name, v in sums.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", action="append", required=True, help="a model file or training checkpoint, repeatable")
    parser.add_argument("--config", default="configs/train_compact_lvio_fused_filter.yaml", help="the training config whose drives and cache to use")
    parser.add_argument("--per-condition", type=int, default=2, help="drives of each condition (the first in the config's order)")
    parser.add_argument("--worth", action="store_true", help="also the translation error with each modality forced kept or dropped")
    args = parser.parse_args()
    cfg = load_config(Path(args.config)).training
    by_condition = {c: [] for c in CONDITIONS}  # the six first, then any other condition in the config's order
    for path in cfg.train_sequences:
        drives = by_condition.setdefault(condition_of(path), [])
        if len(drives) < args.per_condition:
            drives.append(path)
    by_condition = {c: drives for c, drives in by_condition.items() if drives}
    out = {"bench": "filter_decisions", "config": args.config, "drives": dict(by_condition), "models": {}}
    for path in args.model:
        model, _ = load_checkpoint(path, "cpu")
        model.float().eval()
        out["models"][path] = {c: decisions(model, drives, cfg.cache_dir, cfg.window) for c, drives in by_condition.items()}
        if args.worth:
            for c, drives in by_condition.items():
                out["models"][path][c]["global_t_m2"] = worth(model, drives, cfg.cache_dir, cfg.window)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
