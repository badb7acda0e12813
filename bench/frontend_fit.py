"""How fast the compact network fits the translation of one training drive, with the last LiDAR
and visual features pooled to a global mean (the shipped model, head_grid 1x1) or to azimuth
sectors (head_grid 1x8). A capacity check, not an accuracy figure: the windows it is scored on
are the ones it trains on. Prints JSON: the mean squared per-step translation error (m^2, the
loss's local_t) over every window of the drive after each block of steps, and the level of
always predicting the drive's mean motion.

    .venv/bin/python -m bench.frontend_fit [--sequence data/sim/training/Town01_static_clear_noon] [--steps 150]

Every modality is kept (no Gumbel draw) so the two heads see the same inputs; Adam at the
training schedule's learning rate, batch 8, windows of 11 frames every 5 frames.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.data import DataLoader

from a2do_slam.config import TrainingConfig
from frontend.losses import A2doLoss
from frontend.model import MODALITIES, A2do, A2doConfig
from frontend.train import TrainModule, _prepared


def window_error(module: TrainModule, loader) -> float:
    """Mean over windows of the per-step squared translation error."""
    module.eval()
    total, windows = 0.0, 0
    with torch.no_grad():
        for batch in loader:
            keep = torch.ones(*batch["present"].shape[:2], len(MODALITIES))
            _, losses = module(batch, keep)
            total += float(losses["local_t"]) * len(batch["motion"])
            windows += len(batch["motion"])
    module.train()
    return total / windows


def fit(prepared, head_grid: tuple[int, int], steps: int, every: int, lr: float, seed: int) -> dict:
    from frontend.data import WindowDataset

    torch.manual_seed(seed)
    model = A2do(A2doConfig.compact(head_grid=head_grid))
    module = TrainModule(model, A2doLoss())
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    data = WindowDataset(prepared, 11, 5)
    train_loader = DataLoader(data, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(seed))
    eval_loader = DataLoader(data, batch_size=8)
    curve = [{"step": 0, "local_t_m2": window_error(module, eval_loader)}]
    step, t0 = 0, time.perf_counter()
    while step < steps:
        for batch in train_loader:
            keep = torch.ones(*batch["present"].shape[:2], len(MODALITIES))
            _, losses = module(batch, keep)
            opt.zero_grad()
            losses["total"].backward()
            opt.step()
            step += 1
            if step % every == 0 or step == steps:
                curve.append({"step": step, "local_t_m2": window_error(module, eval_loader)})
            if step >= steps:
                break
    return {"head_grid": list(head_grid), "parameters": sum(p.numel() for p in model.parameters()), "seconds": time.perf_counter() - t0, "curve": curve}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", default="data/sim/training/Town01_static_clear_noon")
    parser.add_argument("--cache-dir", default=TrainingConfig().cache_dir)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    prepared = _prepared([args.sequence], A2doConfig.compact(), args.cache_dir)
    motion_t = prepared[0]["motion"][:, 3:]  # (N - 1, 3) true translations
    mean_level = float(((motion_t - motion_t.mean(0)) ** 2).sum(-1).mean())
    results = {"sequence": args.sequence, "steps": args.steps, "mean_motion_level_m2": mean_level, "heads": []}
    for grid in ((1, 1), (1, 8)):
        results["heads"].append(fit(prepared, grid, args.steps, args.every, args.lr, args.seed))
        print(json.dumps(results["heads"][-1]), flush=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
