"""Training: the paper's two phases over windows of simulated or real drives, validation each
epoch, checkpoints with resume, fine-tuning from a checkpoint, DistributedDataParallel.

Phase 1 (warm-up): every modality of every frame is rejected with a fixed probability (50 %),
so the decoder learns to cope with missing inputs. Phase 2: the filters decide by
Gumbel-softmax, with the temperature decaying from tau_start to tau_end. After each epoch the
covariance scale is fitted on validation data (mean of error^2 / predicted variance, as TLIO
scales its covariance) and stored in the checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig, TrainingConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import ConfigError
from a2do_slam.logfile import attach_log_file, detach_log_file, write_to_file_only
from a2do_slam.signals import stopped_by, stops_deferred
from a2do_slam.training_folder import HISTORY, TRAIN_LOG
from a2do_slam.trajectory_io import atomic_write_text
from frontend.checkpoint import load_checkpoint, torch_device
from frontend.data import WindowDataset, lidar_priors, prepare_sequence, rotations_cache_key, step_rotations, true_relative_motions, visual_priors
from frontend.imu_prior import sequence_rotation_priors_and_presence
from frontend.losses import A2doLoss, LossWeights, window_global_t
from frontend.model import MODALITIES, A2do, A2doConfig
from frontend.prior_sigma import COVERAGE_1SIGMA, RANGE_HELD_SETS, SIGMA_FEATURE_SETS, fit_prior_sigma, fit_visual_prior_sigma, sigma_feature_range
from frontend.visual_prior import VISUAL_INLIER_SHARE, with_failures

log = logging.getLogger(__name__)
MIN_STEPS_PER_SCALE = 50  # validation steps of a kind (prior taken or not) its own translation scale needs


class TrainModule(nn.Module):
    """Model and loss together, so DistributedDataParallel syncs the learnable s1, s2 too."""

    def __init__(self, model: A2do, loss: A2doLoss, drop_failed_visual_prior: bool = False):
        super().__init__()
        self.model = model
        self.loss = loss
        self.drop_failed_visual_prior = drop_failed_visual_prior

    def forward(self, batch: dict, forced_keep=None) -> tuple[dict, dict]:
        present = batch["present"]
        if self.drop_failed_visual_prior and batch.get("visual_prior") is not None:
            present = without_failed_road_solves(present, batch["visual_prior"])
        out = self.model(batch["vertex"], batch["normal"], batch["rgb"], batch["imu"], present, forced_keep, batch["rot_prior"], batch.get("lidar_prior"), batch.get("visual_prior"))
        return out, self.loss(out, batch["motion"])


def model_config(cfg: TrainingConfig) -> A2doConfig:
    """The size's defaults, then the overrides, then the variant and ablation."""
    base = A2doConfig.paper() if cfg.size == "paper" else A2doConfig.compact()
    return A2doConfig.from_dict(base.as_dict() | dict(cfg.model_overrides) | {"variant": cfg.variant, "ablation": cfg.ablation})


def _prepared(paths: list[str], mcfg: A2doConfig, cache_dir: str, without_imu: bool = False) -> list[dict]:
    """The sequences' prepared tensors; without_imu: each as if it had no IMU (cached apart)."""
    out = []
    for p in paths:
        seq, source = open_sequence(p, DatasetConfig()), str(Path(p).resolve())
        if without_imu:
            seq.imu, source = None, source + "#without-imu"
        out.append(prepare_sequence(seq, source, mcfg, Path(cache_dir)))
    return out


def _training_priors(cfg: TrainingConfig, mcfg: A2doConfig, kind: str = "lidar") -> tuple[torch.Tensor, torch.Tensor]:
    """The priors of every step of the training sequences, the LiDAR's (N, PRIOR_WIDTH) or the camera's
    (N, 7, with mcfg's settings) by `kind`, and the true translations (N, 3) of the same steps
    (cached priors are reused)."""
    if not cfg.train_sequences:
        raise ConfigError("training.train_sequences is empty: no steps to fit the prior's sigma on")
    def visual(seq, source, cache_dir):  # solved with the rotations the model takes (the gyro's, or the LiDAR prior's)
        gyro_rotations, rotations = step_rotations(seq, source, cache_dir, mcfg)
        return visual_priors(seq, source, cache_dir, rotations, mcfg.visual_prior_config, rotations_cache_key(gyro_rotations, rotations))

    of_sequence = {"lidar": lambda *a: lidar_priors(*a, settings=mcfg.lidar_prior_config), "visual": visual}[kind]
    priors, true_t = [], []
    for p in cfg.train_sequences:
        seq = open_sequence(p, DatasetConfig())
        priors.append(of_sequence(seq, str(Path(p).resolve()), Path(cfg.cache_dir))[1:])  # row i: step i - 1 -> i
        true_t.append(torch.from_numpy(true_relative_motions(seq))[:, 3:])
    return torch.cat(priors), torch.cat(true_t)


def _validation_loader(cfg: TrainingConfig, mcfg: A2doConfig, without_imu: bool = False) -> DataLoader:
    """Non-overlapping windows of the validation sequences (the training ones when none are
    named); without_imu: with their IMU left out."""
    val_set = WindowDataset(_prepared(cfg.val_sequences or cfg.train_sequences, mcfg, cfg.cache_dir, without_imu), cfg.window, cfg.window)
    return DataLoader(val_set, batch_size=cfg.batch_size)


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo" if not torch.cuda.is_available() else "nccl")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _to(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def validate(
    module: TrainModule, loader, device, scale: list[float] | None = None, fit: str = "coverage", own_scale: list[float] | None = None,
) -> tuple[list[float], list[float], dict]:
    """On held-out windows: the covariance scale per DoF (see fit_covariance_scale), the
    coverage of the translation errors at 1 and 2 sigma after scaling, the mean squared errors
    of the per-step (local) and window-composed (global) translation and rotation, and the
    factor inflation per DoF: mean over windows of (sum of the steps' errors)^2 / (sum of their
    scaled variances), at least 1. Errors that persist from step to step (a speed the network
    keeps getting wrong) add up over a window faster than independent ones; the smoother treats
    each step's factor as independent, so its covariance is inflated by this much.

    Where a prior's translation is taken and where the head's own is, the errors differ by an
    order of magnitude (the VIO's camera prior by day, its own at night in the rain) while the
    head's sigma hardly does; so the translation's scale is fitted on each kind of step apart:
    the returned scale's translation part is for the steps that take a prior, own_scale (3) for
    the others (either falls back to all steps when a kind has fewer than MIN_STEPS_PER_SCALE).
    A given `scale` (6 values, or one for all) and `own_scale` (3; by default scale's
    translation part) are used instead of fitted ones."""
    module.eval()
    errs, variances, taken, window_errors = [], [], [], []
    sums, windows = {"val_local_t": 0.0, "val_global_t": 0.0, "val_global_r": 0.0}, 0
    with torch.no_grad():
        for batch in loader:
            batch = _to(batch, device)
            out, losses = module(batch)
            n = batch["motion"].shape[0]
            for k in sums:
                sums[k] += float(losses[k.removeprefix("val_")]) * n
            windows += n
            window_errors.append(window_global_t(out["pose"], batch["motion"]).cpu())  # (B,)
            errs.append((out["pose"] - batch["motion"]).cpu())  # (B, T, 6)
            variances.append(torch.exp(out["logvar"]).cpu())  # (B, T, 6)
            taken.append(out["prior_taken"].cpu() > 0.5)  # (B, T)
    err, var, prior = torch.cat(errs), torch.cat(variances), torch.cat(taken)
    ratios = (err**2 / var).reshape(-1, 6)  # (N, 6)
    prior = prior.reshape(-1)  # (N,)
    if scale is None:
        scale_t, own_t = fit_scales(ratios, prior, fit)
    else:
        scale_t = torch.as_tensor(scale, dtype=ratios.dtype).expand(6).clone()
        own_t = scale_t[3:].clone() if own_scale is None else torch.as_tensor(own_scale, dtype=ratios.dtype).expand(3).clone()
    step_scale = scale_t.expand(len(ratios), 6).clone()  # (N, 6) the scale each step gets
    step_scale[~prior, 3:] = own_t
    scaled_var = var * step_scale.reshape(var.shape)  # (W, T, 6)
    e, s = err[..., 3:].abs().reshape(-1, 3), scaled_var[..., 3:].sqrt().reshape(-1, 3)
    inflation = (err.sum(dim=1) ** 2 / scaled_var.sum(dim=1)).mean(dim=0).clamp(min=1.0)  # (6,) over windows
    metrics = {k: v / max(windows, 1) for k, v in sums.items()}
    return [float(x) for x in scale_t], [float(x) for x in own_t], {
        "coverage_1sigma": float((e <= s).float().mean()), "coverage_2sigma": float((e <= 2 * s).float().mean()),
        "coverage_1sigma_axis": [float(x) for x in (e <= s).float().mean(dim=0)],
        "factor_inflation": [float(x) for x in inflation], "prior_taken_share": float(prior.float().mean()), **metrics,
        "val_window_global_t": torch.cat(window_errors).tolist(),
    }


def equilibrium_log_variances(module: TrainModule, loader, device) -> tuple[float, float]:
    """s1 and s2 that minimise the pose loss L exp(-s) + s for the model's errors as they are:
    s = log of the mean over the loader's windows of local_t + global_t (s1) and of
    local_r + global_r (s2), the decisions the filter's own (argmax)."""
    module.eval()
    sums, windows = torch.zeros(2, dtype=torch.float64), 0
    with torch.no_grad():
        for batch in loader:
            batch = _to(batch, device)
            _, losses = module(batch)
            n = batch["motion"].shape[0]
            sums += n * torch.tensor([float(losses["local_t"] + losses["global_t"]), float(losses["local_r"] + losses["global_r"])], dtype=torch.float64)
            windows += n
    if dist.is_initialized():  # every rank's share of the windows, so all ranks start alike
        totals = torch.cat([sums, torch.tensor([float(windows)], dtype=torch.float64)])
        dist.all_reduce(totals)
        sums, windows = totals[:2], int(totals[2])
    if windows == 0:
        raise ConfigError("training.homoscedastic_start is equilibrium, but the training sequences give no window")
    s1, s2 = (sums / windows).clamp(min=1e-12).log().tolist()
    return s1, s2


def paired_excess(window_errors: list[float], lowest_window_errors: list[float]) -> tuple[float, float]:
    """An epoch's validation error (the window-composed translation's, per validation window)
    against the lowest epoch's on the same windows: the mean excess and its standard error."""
    if len(window_errors) != len(lowest_window_errors) or not window_errors:
        raise ValueError(f"paired validation errors need the same windows: {len(window_errors)} against {len(lowest_window_errors)}")
    excess = torch.tensor(window_errors, dtype=torch.float64) - torch.tensor(lowest_window_errors, dtype=torch.float64)
    standard_error = float(excess.std() / len(excess) ** 0.5) if len(excess) > 1 else 0.0
    return float(excess.mean()), standard_error


def without_failed_road_solves(present: torch.Tensor, visual_prior: torch.Tensor) -> torch.Tensor:
    """present (B, T, M) with the camera marked missing where its road solve failed (no inliers
    in visual_prior (B, T, 7)), as streaming inference counts it with the model's
    drop_failed_visual_prior."""
    present = present.clone()
    k = MODALITIES.index("visual")
    present[..., k] *= (visual_prior[..., VISUAL_INLIER_SHARE] > 0).to(present.dtype)
    return present


def with_rejections(present: torch.Tensor, probability: dict[str, float]) -> torch.Tensor:
    """present (B, T, M) with each modality marked missing on a random share of the steps."""
    present = present.clone()
    for m, p in probability.items():
        k = MODALITIES.index(m)
        present[..., k] *= (torch.rand(present.shape[:-1], device=present.device) >= p).to(present.dtype)
    return present


def freeze_all_but(model: A2do, prefixes: list[str]) -> None:
    """Only the model's parameters whose names start with one of `prefixes` stay trainable (all
    of them when `prefixes` is empty); a prefix that names no parameter is an error."""
    if not prefixes:
        return
    names = [n for n, _ in model.named_parameters()]
    unmatched = [p for p in prefixes if not any(n.startswith(p) for n in names)]
    if unmatched:
        modules = sorted({n.split(".")[0] for n in names})
        raise ConfigError(f"training.trainable: {unmatched} name no parameter of this model; its modules: {', '.join(modules)}")
    trainable = 0
    for n, p in model.named_parameters():
        p.requires_grad_(n.startswith(tuple(prefixes)))
        trainable += p.numel() if p.requires_grad else 0
    log.info("fine-tuning %d of %d parameters (%s)", trainable, sum(p.numel() for p in model.parameters()), ", ".join(prefixes))


def hold_frozen_statistics(model: A2do) -> None:
    """Frozen parts in eval mode, so their batch norms keep the init model's running statistics
    (train mode would update them, changing what the frozen encoder computes)."""
    for m in model.modules():
        params = list(m.parameters())
        if m is not model and params and not any(p.requires_grad for p in params):
            m.eval()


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
    unexpected = [k for k in unexpected if not k.startswith((*prior_keys, "prior_sigma_head.", "visual_prior_proj.", "visual_prior_sigma_head."))]
    if missing or unexpected:
        raise ConfigError(f"the init checkpoint does not fit this model: missing {missing}, unexpected {unexpected}")
    note = " (translation prior added)" if added else " (camera prior added)" if added_visual else ""
    log.info("fine-tuning from a %s %s model%s", init_model.config.size, init_model.config.variant, note)


def fit_scales(ratios: torch.Tensor, prior_taken: torch.Tensor, fit: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The scale (6,) and the own-translation scale (3,) from ratios (N, 6) of err^2 / sigma^2 and
    prior_taken (N,) bool: rotation from every step, translation from the steps that take a prior
    and, apart, from those that do not; all steps for both when either kind has fewer than
    MIN_STEPS_PER_SCALE."""
    scale = fit_covariance_scale(ratios, fit)
    own = scale[3:].clone()
    if prior_taken.sum() >= MIN_STEPS_PER_SCALE and (~prior_taken).sum() >= MIN_STEPS_PER_SCALE:
        scale[3:] = fit_covariance_scale(ratios[prior_taken], fit)[3:]
        own = fit_covariance_scale(ratios[~prior_taken], fit)[3:]
    return scale, own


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


def check_out_dir(cfg: TrainingConfig, resume: bool = False, overwrite: bool = False) -> None:
    """An earlier training's last.pt in cfg.out_dir is continued (`resume`) or replaced
    (`overwrite`), never replaced unasked: ConfigError, before anything is written."""
    if resume and overwrite:
        raise ConfigError("resume continues the training in training.out_dir and overwrite starts it again: one or the other")
    last = Path(cfg.out_dir) / "last.pt"
    if last.is_file() and not (resume or overwrite):
        raise ConfigError(
            f"{cfg.out_dir} holds an earlier training ({last.name}): --resume continues it, --overwrite starts "
            "again from nothing (its checkpoints replaced epoch by epoch), or give training.out_dir another folder"
        )


def train(cfg: TrainingConfig, init: Path | None = None, resume: bool = False, progress: bool = True, overwrite: bool = False) -> Path:
    """Run the schedule; returns the path of the best checkpoint (written by rank 0): `best.pt`,
    the latest epoch whose validation error of the window-composed translation is no worse than
    the lowest so far (the lowest itself by default; cfg.best_within_standard_errors, paired_excess).
    `last.pt` is the latest epoch, the one `resume` continues from; a training folder that holds
    one already needs `resume` or `overwrite` (check_out_dir). `train.log` there has the epochs'
    records and, where the training stopped early, why and what last.pt then holds."""
    check_out_dir(cfg, resume, overwrite)
    rank, world = _distributed()
    state = TrainingState()
    if rank != 0:
        return _train(cfg, init, resume, progress, rank, world, state)
    # Rank 0 keeps train.log in the training folder (continued on resume) and says there why it stopped.
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    earlier = "resumed" if resume and (out_dir / "last.pt").is_file() else "replaced" if (out_dir / "last.pt").is_file() else None
    handler = attach_log_file(out_dir / TRAIN_LOG, mode="a" if resume else "w")
    try:
        log.info(
            "training into %s: epochs %d (warm-up %d), %d training and %d validation sequences, %d process(es), device %s%s",
            out_dir, cfg.epochs, cfg.warmup_epochs, len(cfg.train_sequences), len(cfg.val_sequences), world, cfg.device,
            {"resumed": ", resuming last.pt", "replaced": ", replacing an earlier training's last.pt as epochs finish", None: ""}[earlier],
        )
        path = _train(cfg, init, resume, progress, rank, world, state)
        ran = "no epoch left to run" if state.saved_epoch is None else f"last.pt holds epoch {state.saved_epoch + 1}/{cfg.epochs}"
        log.info("training finished (%s): %s", ran, path)
        return path
    except (Exception, KeyboardInterrupt) as err:
        what = stopped_by(err) if isinstance(err, KeyboardInterrupt) else f"{type(err).__name__}: {err}"
        write_to_file_only(handler, log, "training stopped: %s", f"{what} {state.describe(cfg.epochs, earlier)}")
        raise
    finally:
        detach_log_file(handler)


@dataclasses.dataclass
class TrainingState:
    """Where a training is, for the line train.log ends with when it stops early."""

    epoch: int | None = None  # the epoch under way (from 0)
    saved_epoch: int | None = None  # the latest epoch last.pt holds from this training

    def describe(self, epochs: int, earlier: str | None) -> str:
        where = "before its first epoch" if self.epoch is None else f"in epoch {self.epoch + 1}/{epochs}"
        if self.saved_epoch is not None:
            held = f"last.pt holds epoch {self.saved_epoch + 1}/{epochs} (--resume continues from it)"
        elif earlier == "resumed":
            held = "last.pt holds the resumed training's latest epoch, as before (--resume continues from it)"
        elif earlier == "replaced":
            held = "last.pt is still the earlier training's (no epoch of this one finished)"
        else:
            held = "no epoch finished, so there is no last.pt"
        return f"{where}; {held}"


def _train(cfg: TrainingConfig, init: Path | None, resume: bool, progress: bool, rank: int, world: int, state: TrainingState) -> Path:
    torch.manual_seed(cfg.seed + rank)
    device = torch_device(cfg.device, "training.device")
    out_dir = Path(cfg.out_dir)
    ckpt_path = out_dir / "last.pt"
    best_path = out_dir / "best.pt"
    mcfg = model_config(cfg)
    if cfg.drop_failed_visual_prior and not mcfg.uses_visual_prior:
        raise ConfigError("training.drop_failed_visual_prior counts a failed road solve as a missing camera: it needs a model with visual_prior=true")
    model = A2do(mcfg).to(device)
    model.reports_translation_gaps = cfg.decision_gradient == "midpoint"  # only the midpoint gradient reads them
    loss_fn = A2doLoss(LossWeights(
        cfg.usage_lidar, cfg.usage_visual, cfg.usage_imu, cfg.nll_weight, cfg.own_translation_weight, decision_midpoint=cfg.decision_gradient == "midpoint",
    )).to(device)
    module = TrainModule(model, loss_fn, cfg.drop_failed_visual_prior)
    freeze_all_but(model, cfg.trainable)
    opt = torch.optim.Adam([p for p in module.parameters() if p.requires_grad], lr=cfg.lr)
    start_epoch, history = 0, []
    lowest_val, lowest_window_errors = float("inf"), None  # the lowest validation epoch so far, per window
    if resume and ckpt_path.is_file():
        blob = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(blob["state_dict"])
        loss_fn.load_state_dict(blob["extra"]["loss_state"])
        opt.load_state_dict(blob["extra"]["optimizer"])
        start_epoch, history = blob["extra"]["epoch"] + 1, blob["extra"]["history"]
        lowest_val = min(h["val_global_t"] for h in history)
        lowest_window_errors = blob["extra"].get("lowest_val_window_global_t")  # None in a checkpoint that predates them
    elif init is not None:
        init_weights(model, load_checkpoint(init, device)[0])
    train_set = WindowDataset(_prepared(cfg.train_sequences, mcfg, cfg.cache_dir), cfg.window, cfg.stride)
    sampler = DistributedSampler(train_set, world, rank, shuffle=True, seed=cfg.seed) if world > 1 else None
    loader = DataLoader(train_set, batch_size=cfg.batch_size, shuffle=sampler is None, sampler=sampler, num_workers=cfg.num_workers, drop_last=False)
    val_loader = _validation_loader(cfg, mcfg)
    if cfg.homoscedastic_start == "equilibrium" and start_epoch == 0:
        s1, s2 = equilibrium_log_variances(module, loader, device)
        with torch.no_grad():
            loss_fn.s1.fill_(s1)
            loss_fn.s2.fill_(s2)
        log.info("the loss's log variances start at their equilibrium for the starting model: s1 %.3f, s2 %.3f", s1, s2)
    ddp = nn.parallel.DistributedDataParallel(module, find_unused_parameters=True) if world > 1 else module
    for epoch in range(start_epoch, cfg.epochs):
        state.epoch = epoch
        if sampler is not None:
            sampler.set_epoch(epoch)
        warmup = epoch < cfg.warmup_epochs
        frac = 0.0 if cfg.epochs - cfg.warmup_epochs <= 1 else max(0, epoch - cfg.warmup_epochs) / (cfg.epochs - cfg.warmup_epochs - 1)
        model.config.gumbel_tau = cfg.tau_start * (cfg.tau_end / cfg.tau_start) ** frac
        module.train()
        hold_frozen_statistics(model)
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
            elif cfg.rejection_after_warmup:
                batch["present"] = with_rejections(batch["present"], cfg.rejection_after_warmup)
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
        scale, own_scale, validation = validate(module, val_loader, device, fit=cfg.covariance_fit)
        record = {
            "epoch": epoch, "warmup": warmup, "tau": model.config.gumbel_tau, **{k: v / max(steps, 1) for k, v in sums.items()},
            "covariance_scale": scale, "own_translation_scale": own_scale, **validation,
        }
        window_errors = record.pop("val_window_global_t")
        # The selected epoch: the latest no worse than the lowest so far (by default its own
        # error at most the lowest's; with best_within_standard_errors, within that paired margin).
        if lowest_window_errors is None:  # the first epoch, or a resumed run without the lowest's windows
            selected = record["val_global_t"] <= lowest_val
        else:
            record["val_excess_over_lowest"], record["val_excess_standard_error"] = paired_excess(window_errors, lowest_window_errors)
            selected = record["val_excess_over_lowest"] <= cfg.best_within_standard_errors * record["val_excess_standard_error"]
        if record["val_global_t"] < lowest_val:
            lowest_val, lowest_window_errors = record["val_global_t"], window_errors
        record["selected"] = bool(selected)  # written to best.pt
        history.append(record)
        if rank == 0:
            log.info("epoch %d/%d: %s", epoch + 1, cfg.epochs, json.dumps(record))  # (history's "epoch" counts from 0)
            # A stop waits for the checkpoints: last.pt, best.pt, history.json and what train.log says of them agree.
            with stops_deferred():
                _save(ckpt_path, model, loss_fn, opt, epoch, history, cfg, lowest_window_errors)
                state.saved_epoch = epoch
                if selected:
                    _save(best_path, model, loss_fn, opt, epoch, history, cfg, lowest_window_errors)
                    log.info("epoch %d/%d taken as the best so far (validation global_t %.4g m^2, the lowest %.4g): %s", epoch + 1, cfg.epochs, record["val_global_t"], lowest_val, best_path)
    if world > 1:
        dist.barrier()
    return best_path if best_path.is_file() else ckpt_path


def _save(path: Path, model, loss_fn, opt, epoch, history, cfg, lowest_window_errors: list[float]) -> None:
    from frontend.checkpoint import save_checkpoint

    last = history[-1]
    save_checkpoint(path, model, last["covariance_scale"], factor_inflation=last["factor_inflation"], own_translation_scale=last["own_translation_scale"], extra={
        "epoch": epoch, "history": history, "optimizer": opt.state_dict(), "loss_state": loss_fn.state_dict(),
        "training_config": cfg.model_dump(mode="json"), "lowest_val_window_global_t": lowest_window_errors,
    })
    atomic_write_text(path.parent / HISTORY, json.dumps(history, indent=1) + "\n")


def calibrate(
    model_path: Path, cfg: TrainingConfig, refit_scale: bool = False, prior_sigma: bool = False, prior_kinds: tuple[str, ...] | None = None,
    sigma_features: str | None = None, without_gyro: bool = False, gyro_rotation_sigma: bool = False,
) -> tuple[list[float], list[float], list[float]]:
    """Fit a model's factor inflation on cfg's validation sequences (as training does after each
    epoch), relative to its covariance scale (or, with refit_scale, to a refitted one), and write
    both into the model file; returns the scale, the own-translation scale and the inflation. prior_sigma first fits the sigma of each prior the model takes as it
    is (the LiDAR's, the camera's; frontend.prior_sigma) on cfg's training sequences and gives it
    to the model; prior_kinds ("lidar", "visual") limits the fit to those (the others keep theirs);
    sigma_features names the LiDAR sigma's feature set (frontend.prior_sigma.SIGMA_FEATURE_SETS;
    the model's own when None). without_gyro: instead, the scale of steps without gyro samples
    (their rotation the scans') is fitted on the validation sequences with their IMU left out and
    written as the model's covariance_scale_without_gyro, the rest of its calibration as it is.
    gyro_rotation_sigma: instead, the sigma of a step's rotation where it is the gyro's
    (fit_gyro_rotation_sigma on the validation sequences), written as the model's
    gyro_rotation_sigma_rad; returned as the first of the three, the other two empty."""
    from frontend.checkpoint import load_checkpoint, set_calibration, set_gyro_rotation_sigma, set_prior_sigma, set_scale_without_gyro

    if without_gyro:
        return _calibrate_without_gyro(model_path, cfg, set_scale_without_gyro)
    if gyro_rotation_sigma:
        model, _ = load_checkpoint(model_path, "cpu")
        if not model.config.rotation_prior or model.config.rotation_correction:
            raise ConfigError(f"{model_path}: the model does not take the gyro's rotation as it is (rotation_prior true, rotation_correction false), so its rotation sigma is the network's")
        sigma = fit_gyro_rotation_sigma(cfg.val_sequences)
        set_gyro_rotation_sigma(model_path, sigma)
        return sigma, [], []

    device = torch_device(cfg.device, "training.device")
    if prior_sigma:
        model, _ = load_checkpoint(model_path, device)
        kinds = [k for k, used in (("lidar", model.config.uses_translation_prior), ("visual", model.config.uses_visual_prior)) if used]
        if not kinds:
            raise ConfigError(f"{model_path}: a {model.config.variant} model that takes no prior (LiDAR or camera) has no prior sigma to fit")
        if prior_kinds is not None:
            absent = sorted(set(prior_kinds) - set(kinds))
            if absent:
                raise ConfigError(f"{model_path}: the {model.config.variant} model takes no {' or '.join(absent)} prior to fit a sigma for (it takes: {', '.join(kinds)})")
            kinds = [k for k in kinds if k in prior_kinds]
        feature_set = sigma_features or model.config.prior_sigma_features
        if feature_set not in SIGMA_FEATURE_SETS:
            raise ConfigError(f"unknown LiDAR sigma feature set {feature_set!r}; known: {', '.join(SIGMA_FEATURE_SETS)}")
        if sigma_features is not None and "lidar" not in kinds:
            raise ConfigError(f"{model_path}: a sigma feature set is for the LiDAR prior's sigma, which this fit does not include")
        for kind in kinds:
            priors, true_t = _training_priors(cfg, model.config, kind)
            if kind == "lidar":
                weight, bias = fit_prior_sigma(priors, true_t, feature_set=feature_set)
                held = sigma_feature_range(priors, feature_set) if feature_set in RANGE_HELD_SETS else None
                set_prior_sigma(model_path, weight, bias, kind, feature_set, held)
            else:
                weight, bias = fit_visual_prior_sigma(priors, true_t)
                set_prior_sigma(model_path, weight, bias, kind)
            log.info("%s prior sigma fitted on %d steps of %d training sequences", kind, len(priors), len(cfg.train_sequences))
    model, blob = load_checkpoint(model_path, device)
    module = TrainModule(model, A2doLoss().to(device), cfg.drop_failed_visual_prior)
    given = None if refit_scale else blob.get("covariance_scale", 1.0)
    scale, own_scale, validation = validate(module, _validation_loader(cfg, model.config), device, given, cfg.covariance_fit, None if refit_scale else blob.get("own_translation_scale"))
    set_calibration(model_path, scale, validation["factor_inflation"], own_scale)
    log.info("validation coverage %.3f / %.3f at 1 / 2 sigma (per axis at 1 sigma %s)", validation["coverage_1sigma"], validation["coverage_2sigma"], validation["coverage_1sigma_axis"])
    return scale, own_scale, validation["factor_inflation"]


def gyro_rotation_errors(paths: list[str]) -> np.ndarray:
    """(steps, 3) the absolute error per axis (rad, the body's rotation vector) of the gyro's
    rotation on each step with gyro samples of the sequences, against their ground truth."""
    errors = []
    for p in paths:
        seq = open_sequence(p, DatasetConfig())
        rotations, has_gyro = sequence_rotation_priors_and_presence(seq)  # row i: step i - 1 -> i
        truth = true_relative_motions(seq)[:, :3]  # row i - 1: step i - 1 -> i
        for i in np.flatnonzero(has_gyro):
            R_error = geometry.so3_exp(truth[i - 1].astype(np.float64)).T @ geometry.so3_exp(rotations[i].astype(np.float64))
            errors.append(np.abs(geometry.so3_log(R_error)))
    if not errors:
        raise ConfigError(f"no step with gyro samples in {', '.join(paths)}: nothing to fit the gyro's rotation sigma on")
    return np.array(errors)


def fit_gyro_rotation_sigma(paths: list[str]) -> list[float]:
    """Per axis, the sigma inside which 68.27 % of the gyro's rotation errors fall (as
    fit_covariance_scale's coverage fit): the errors are the gyro's noise and bias, the same in fog
    as at clear noon."""
    errors = gyro_rotation_errors(paths)
    sigma = np.quantile(errors, COVERAGE_1SIGMA, axis=0)
    log.info("the gyro's rotation sigma over %d steps: %s deg per axis", len(errors), np.array2string(np.degrees(sigma), precision=5))
    return [float(x) for x in sigma]


def _calibrate_without_gyro(model_path: Path, cfg: TrainingConfig, write) -> tuple[list[float], list[float], list[float]]:
    """calibrate's without_gyro: the scale fitted on the validation sequences without their IMU."""
    device = torch_device(cfg.device, "training.device")
    model, _ = load_checkpoint(model_path, device)
    if not model.config.uses_translation_prior:
        raise ConfigError(f"{model_path}: a {model.config.variant} model without the LiDAR prior takes no rotation from the scans where the gyro is missing")
    module = TrainModule(model, A2doLoss().to(device), cfg.drop_failed_visual_prior)
    scale, own_scale, validation = validate(module, _validation_loader(cfg, model.config, without_imu=True), device, None, cfg.covariance_fit, None)
    write(model_path, scale)
    log.info("without gyro: validation coverage %.3f / %.3f at 1 / 2 sigma", validation["coverage_1sigma"], validation["coverage_2sigma"])
    return scale, own_scale, validation["factor_inflation"]
