"""Training: the paper's two phases over windows of simulated or real drives, validation each
epoch, checkpoints with resume, fine-tuning from a checkpoint, DistributedDataParallel.

Phase 1 (warm-up): every modality of every frame is rejected with a fixed probability (50 %),
so the decoder learns to cope with missing inputs. Phase 2: the filters decide by
Gumbel-softmax, with the temperature decaying from tau_start to tau_end. After each epoch the
covariance scale is fitted on validation data (mean of error^2 / predicted variance, as TLIO
scales its covariance) and stored in the checkpoint.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from a2do_slam.config import DatasetConfig, TrainingConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import ConfigError
from frontend.checkpoint import load_checkpoint
from frontend.data import WindowDataset, lidar_priors, prepare_sequence, true_relative_motions
from frontend.losses import A2doLoss, LossWeights
from frontend.model import MODALITIES, A2do, A2doConfig
from frontend.prior_sigma import COVERAGE_1SIGMA, fit_prior_sigma
from frontend.visual_prior import with_failures

log = logging.getLogger(__name__)


class TrainModule(nn.Module):
    """Model and loss together, so DistributedDataParallel syncs the learnable s1, s2 too."""

    def __init__(self, model: A2do, loss: A2doLoss):
        super().__init__()
        self.model = model
        self.loss = loss

    def forward(self, batch: dict, forced_keep=None) -> tuple[dict, dict]:
        out = self.model(batch["vertex"], batch["normal"], batch["rgb"], batch["imu"], batch["present"], forced_keep, batch["rot_prior"], batch.get("lidar_prior"), batch.get("visual_prior"))
        return out, self.loss(out, batch["motion"])


def model_config(cfg: TrainingConfig) -> A2doConfig:
    """The size's defaults, then the overrides, then the variant and ablation."""
    base = A2doConfig.paper() if cfg.size == "paper" else A2doConfig.compact()
    return A2doConfig.from_dict(base.as_dict() | dict(cfg.model_overrides) | {"variant": cfg.variant, "ablation": cfg.ablation})


def _prepared(paths: list[str], mcfg: A2doConfig, cache_dir: str) -> list[dict]:
    out = []
    for p in paths:
        seq = open_sequence(p, DatasetConfig())
        out.append(prepare_sequence(seq, str(Path(p).resolve()), mcfg, Path(cache_dir)))
    return out


def _training_priors(cfg: TrainingConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The LiDAR priors (N, 9) of every step of the training sequences and the true translations
    (N, 3) of the same steps (cached priors are reused)."""
    if not cfg.train_sequences:
        raise ConfigError("training.train_sequences is empty: no steps to fit the prior's sigma on")
    priors, true_t = [], []
    for p in cfg.train_sequences:
        seq = open_sequence(p, DatasetConfig())
        priors.append(lidar_priors(seq, str(Path(p).resolve()), Path(cfg.cache_dir))[1:])  # row i: step i - 1 -> i
        true_t.append(torch.from_numpy(true_relative_motions(seq))[:, 3:])
    return torch.cat(priors), torch.cat(true_t)


def _validation_loader(cfg: TrainingConfig, mcfg: A2doConfig) -> DataLoader:
    """Non-overlapping windows of the validation sequences (the training ones when none are named)."""
    val_set = WindowDataset(_prepared(cfg.val_sequences or cfg.train_sequences, mcfg, cfg.cache_dir), cfg.window, cfg.window)
    return DataLoader(val_set, batch_size=cfg.batch_size)


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo" if not torch.cuda.is_available() else "nccl")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _to(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def validate(module: TrainModule, loader, device, scale: list[float] | None = None, fit: str = "coverage") -> tuple[list[float], dict]:
    """On held-out windows: the covariance scale per DoF (see fit_covariance_scale), the
    coverage of the translation errors at 1 and 2 sigma after scaling, the mean squared errors
    of the per-step (local) and window-composed (global) translation and rotation, and the
    factor inflation per DoF: mean over windows of (sum of the steps' errors)^2 / (sum of their
    scaled variances), at least 1. Errors that persist from step to step (a speed the network
    keeps getting wrong) add up over a window faster than independent ones; the smoother treats
    each step's factor as independent, so its covariance is inflated by this much. A given
    `scale` (6 values, or one for all) is used instead of the fitted one."""
    module.eval()
    ratios, trans_err, trans_sigma, window_err2, window_var = [], [], [], [], []
    sums, windows = {"val_local_t": 0.0, "val_global_t": 0.0, "val_global_r": 0.0}, 0
    with torch.no_grad():
        for batch in loader:
            batch = _to(batch, device)
            out, losses = module(batch)
            n = batch["motion"].shape[0]
            for k in sums:
                sums[k] += float(losses[k.removeprefix("val_")]) * n
            windows += n
            err2 = (out["pose"] - batch["motion"]) ** 2
            var = torch.exp(out["logvar"])
            ratios.append((err2 / var).reshape(-1, 6).cpu())
            trans_err.append(err2[..., 3:].reshape(-1, 3).sqrt().cpu())
            trans_sigma.append(var[..., 3:].reshape(-1, 3).sqrt().cpu())
            window_err2.append(((out["pose"] - batch["motion"]).sum(dim=1) ** 2).cpu())  # (B, 6) summed over the T steps
            window_var.append(var.sum(dim=1).cpu())  # (B, 6)
    r = torch.cat(ratios)  # (N, 6)
    scale_t = fit_covariance_scale(r, fit) if scale is None else torch.as_tensor(scale, dtype=r.dtype).expand(6).clone()
    e, s = torch.cat(trans_err), torch.cat(trans_sigma) * scale_t[3:].sqrt()
    inflation = (torch.cat(window_err2) / (scale_t * torch.cat(window_var))).mean(dim=0).clamp(min=1.0)
    scale = [float(x) for x in scale_t]
    metrics = {k: v / max(windows, 1) for k, v in sums.items()}
    return scale, {
        "coverage_1sigma": float((e <= s).float().mean()), "coverage_2sigma": float((e <= 2 * s).float().mean()),
        "factor_inflation": [float(x) for x in inflation], **metrics,
    }


def init_weights(model: A2do, init_model: A2do) -> None:
    """Fine-tuning: start from another model's weights. A model with the translation prior may
    start from one without it: its prior projection and correction head start at zero, so it
    starts with the prior's translation where the LiDAR is kept, the old model's elsewhere."""
    missing, unexpected = model.load_state_dict(init_model.state_dict(), strict=False)
    added = model.config.uses_translation_prior and not init_model.config.uses_translation_prior
    added_visual = model.config.uses_visual_prior and not init_model.config.uses_visual_prior
    prior_keys = ("prior_proj.", "prior_correction_head.")
    missing = [k for k in missing if not (added and k.startswith(prior_keys)) and not (added_visual and k.startswith("visual_prior_proj."))]
    # A model without a prior ignores its weights; the prior's sigma is refitted at calibration.
    unexpected = [k for k in unexpected if not k.startswith((*prior_keys, "prior_sigma_head.", "visual_prior_proj."))]
    if missing or unexpected:
        raise ConfigError(f"the init checkpoint does not fit this model: missing {missing}, unexpected {unexpected}")
    note = " (translation prior added)" if added else " (camera prior added)" if added_visual else ""
    log.info("fine-tuning from a %s %s model%s", init_model.config.size, init_model.config.variant, note)


def fit_covariance_scale(ratios: torch.Tensor, fit: str) -> torch.Tensor:
    """(6,) scale per DoF from ratios (N, 6) of err^2 / sigma^2. "mean": mean of the ratios (so
    mean(err^2 / (s sigma^2)) = 1, as TLIO scales its covariance). "coverage": the square of the
    68.27th percentile of |err| / sigma, so that as many errors fall inside 1 sigma as a Gaussian's
    would; with heavy-tailed errors (most steps very good, a few off) the mean is set by the few
    and leaves nearly every error inside 1 sigma."""
    if fit == "mean":
        return ratios.mean(dim=0)
    if fit == "coverage":
        return torch.quantile(ratios.double().sqrt(), COVERAGE_1SIGMA, dim=0).to(ratios.dtype).clamp(min=1e-12) ** 2
    raise ValueError(f"unknown covariance fit {fit!r} (mean or coverage)")


def train(cfg: TrainingConfig, init: Path | None = None, resume: bool = False, progress: bool = True) -> Path:
    """Run the schedule; returns the path of the best checkpoint (written by rank 0): `best.pt`,
    the epoch with the lowest validation error of the window-composed translation. `last.pt` is
    the latest epoch, the one `resume` continues from."""
    rank, world = _distributed()
    torch.manual_seed(cfg.seed + rank)
    device = torch.device(cfg.device)
    out_dir = Path(cfg.out_dir)
    ckpt_path = out_dir / "last.pt"
    best_path = out_dir / "best.pt"
    mcfg = model_config(cfg)
    model = A2do(mcfg).to(device)
    loss_fn = A2doLoss(LossWeights(cfg.usage_lidar, cfg.usage_visual, cfg.usage_imu, cfg.nll_weight)).to(device)
    module = TrainModule(model, loss_fn)
    opt = torch.optim.Adam(module.parameters(), lr=cfg.lr)
    start_epoch, history = 0, []
    if resume and ckpt_path.is_file():
        blob = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(blob["state_dict"])
        loss_fn.load_state_dict(blob["extra"]["loss_state"])
        opt.load_state_dict(blob["extra"]["optimizer"])
        start_epoch, history = blob["extra"]["epoch"] + 1, blob["extra"]["history"]
    elif init is not None:
        init_weights(model, load_checkpoint(init, device)[0])
    train_set = WindowDataset(_prepared(cfg.train_sequences, mcfg, cfg.cache_dir), cfg.window, cfg.stride)
    sampler = DistributedSampler(train_set, world, rank, shuffle=True, seed=cfg.seed) if world > 1 else None
    loader = DataLoader(train_set, batch_size=cfg.batch_size, shuffle=sampler is None, sampler=sampler, num_workers=cfg.num_workers, drop_last=False)
    val_loader = _validation_loader(cfg, mcfg)
    ddp = nn.parallel.DistributedDataParallel(module, find_unused_parameters=True) if world > 1 else module
    for epoch in range(start_epoch, cfg.epochs):
        if sampler is not None:
            sampler.set_epoch(epoch)
        warmup = epoch < cfg.warmup_epochs
        frac = 0.0 if cfg.epochs - cfg.warmup_epochs <= 1 else max(0, epoch - cfg.warmup_epochs) / (cfg.epochs - cfg.warmup_epochs - 1)
        model.config.gumbel_tau = cfg.tau_start * (cfg.tau_end / cfg.tau_start) ** frac
        module.train()
        sums, steps = {}, 0
        bar = None
        if progress and rank == 0:
            from tqdm import tqdm

            bar = tqdm(total=min(len(loader), cfg.max_steps_per_epoch or len(loader)), desc=f"epoch {epoch + 1}/{cfg.epochs}{' warm-up' if warmup else ''}", unit="batch", leave=False)
        for batch in loader:
            batch = _to(batch, device)
            forced = None
            if warmup:
                B, T = batch["present"].shape[:2]
                forced = (torch.rand(B, T, len(MODALITIES), device=device) >= cfg.warmup_rejection_probability).float()
            if cfg.visual_prior_failures > 0 and "visual_prior" in batch:
                batch["visual_prior"] = with_failures(batch["visual_prior"], cfg.visual_prior_failures)
            out, losses = ddp(batch, forced)
            opt.zero_grad()
            losses["total"].backward()
            opt.step()
            steps += 1
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            keep = out["keep"].detach().mean(dim=(0, 1)).cpu().numpy()
            for m, kv in zip(MODALITIES, keep):
                sums[f"keep_{m}"] = sums.get(f"keep_{m}", 0.0) + float(kv)
            if bar is not None:
                bar.set_postfix({k: f"{sums[k] / steps:.3g}" for k in ("total", "local_t", "local_r", "keep_lidar", "keep_visual", "keep_imu")})
                bar.update(1)
            if cfg.max_steps_per_epoch and steps >= cfg.max_steps_per_epoch:
                break
        if bar is not None:
            bar.close()
        scale, validation = validate(module, val_loader, device, fit=cfg.covariance_fit)
        record = {"epoch": epoch, "warmup": warmup, "tau": model.config.gumbel_tau, **{k: v / max(steps, 1) for k, v in sums.items()}, "covariance_scale": scale, **validation}
        history.append(record)
        if rank == 0:
            log.info("epoch %d: %s", epoch, json.dumps(record))
            _save(ckpt_path, model, loss_fn, opt, scale, epoch, history, cfg)
            if record["val_global_t"] <= min(h.get("val_global_t", float("inf")) for h in history):
                _save(best_path, model, loss_fn, opt, scale, epoch, history, cfg)
                log.info("epoch %d is the best so far (validation global_t %.4g m^2): %s", epoch, record["val_global_t"], best_path)
    if world > 1:
        dist.barrier()
    return best_path if best_path.is_file() else ckpt_path


def _save(path: Path, model, loss_fn, opt, scale, epoch, history, cfg) -> None:
    from frontend.checkpoint import save_checkpoint

    save_checkpoint(path, model, scale, factor_inflation=history[-1]["factor_inflation"], extra={
        "epoch": epoch, "history": history, "optimizer": opt.state_dict(), "loss_state": loss_fn.state_dict(),
        "training_config": cfg.model_dump(mode="json"),
    })
    (path.parent / "history.json").write_text(json.dumps(history, indent=1) + "\n")


def calibrate(model_path: Path, cfg: TrainingConfig, refit_scale: bool = False, prior_sigma: bool = False) -> tuple[list[float], list[float]]:
    """Fit a model's factor inflation on cfg's validation sequences (as training does after each
    epoch), relative to its covariance scale (or, with refit_scale, to a refitted one), and write
    both into the model file. prior_sigma first fits the LiDAR prior's sigma on cfg's training
    sequences (frontend.prior_sigma) and gives it to the model (which must take the prior as it is)."""
    from frontend.checkpoint import load_checkpoint, set_calibration, set_prior_sigma

    device = torch.device(cfg.device)
    if prior_sigma:
        model, _ = load_checkpoint(model_path, device)
        if not model.config.uses_translation_prior:
            raise ConfigError(f"{model_path}: a {model.config.variant} model without the LiDAR prior has no prior sigma to fit")
        priors, true_t = _training_priors(cfg)
        weight, bias = fit_prior_sigma(priors, true_t)
        set_prior_sigma(model_path, weight, bias)
        log.info("prior sigma fitted on %d steps of %d training sequences", len(priors), len(cfg.train_sequences))
    model, blob = load_checkpoint(model_path, device)
    module = TrainModule(model, A2doLoss().to(device))
    scale, validation = validate(module, _validation_loader(cfg, model.config), device, None if refit_scale else blob.get("covariance_scale", 1.0), cfg.covariance_fit)
    set_calibration(model_path, scale, validation["factor_inflation"])
    return scale, validation["factor_inflation"]
