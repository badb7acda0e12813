"""Checkpoints carry the model config (and the fitted covariance scale), so they rebuild their model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from a2do_slam.errors import ConfigError
from frontend.model import A2do, A2doConfig
from frontend.prior_sigma import SIGMA_FEATURE_SETS, VISUAL_SIGMA_FEATURES

# The shipped model (`make model` trains it): the compact LVIO, loaded when no checkpoint is named.
SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "a2do_compact_lvio.pt"
# The shipped VIO (`make variants`, then its road prior), loaded instead for a sequence without a
# LiDAR: the LVIO has no translation of its own to fall back on there.
SHIPPED_VIO_MODEL = SHIPPED_MODEL.with_name("a2do_compact_vio.pt")


def save_checkpoint(
    path: Path | str, model: A2do, covariance_scale: float | list[float] = 1.0, extra: dict | None = None, factor_inflation: list[float] | None = None,
    own_translation_scale: list[float] | None = None,
) -> None:
    """covariance_scale: one for every DoF or 6 (rotation first), what the predicted variances are
    multiplied by (frontend.train.fit_covariance_scale). factor_inflation: per DoF, how much the
    smoother's factor covariance exceeds the per-step one (frontend.train.validate); None is none.
    own_translation_scale: 3 values that replace covariance_scale's translation part on the steps
    where the translation is the network's own, not a prior's (None: the same scale for both)."""
    blob = {"config": model.config.as_dict(), "state_dict": model.state_dict(), "covariance_scale": _scale(covariance_scale), "extra": extra or {}}
    if factor_inflation is not None:
        blob["factor_inflation"] = [float(x) for x in factor_inflation]
    if own_translation_scale is not None:
        blob["own_translation_scale"] = _three_positive(own_translation_scale, "own_translation_scale")
    _atomic_save(blob, Path(path))


def _atomic_save(blob: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)


def _scale(covariance_scale) -> float | list[float]:
    values = [float(x) for x in np.atleast_1d(np.asarray(covariance_scale, dtype=np.float64))]
    if len(values) not in (1, 6) or min(values) <= 0:
        raise ValueError(f"covariance_scale must be one or 6 positive values, got {covariance_scale}")
    return values[0] if len(values) == 1 else values


def _three_positive(given, name: str) -> list[float]:
    """A model file's entry of 3 positive values (per axis), from whatever array-like was given."""
    values = [float(x) for x in np.atleast_1d(np.asarray(given, dtype=np.float64))]
    if len(values) != 3 or min(values) <= 0:
        raise ValueError(f"{name} must be 3 positive values, got {given}")
    return values


def _set_entries(path: Path | str, **entries) -> None:
    """Write these entries into a model file, its weights and other entries untouched."""
    blob = torch.load(Path(path), map_location="cpu", weights_only=False)
    blob.update(entries)
    _atomic_save(blob, Path(path))


def set_calibration(path: Path | str, covariance_scale: float | list[float], factor_inflation: list[float], own_translation_scale: list[float] | None = None) -> None:
    """Replace a model file's covariance scale, factor inflation and (given) own-translation scale
    (weights untouched)."""
    if len(factor_inflation) != 6 or min(factor_inflation) < 1.0:
        raise ValueError(f"factor_inflation must be 6 values >= 1, got {factor_inflation}")
    entries = {"covariance_scale": _scale(covariance_scale), "factor_inflation": [float(x) for x in factor_inflation]}
    if own_translation_scale is not None:
        entries["own_translation_scale"] = _three_positive(own_translation_scale, "own_translation_scale")
    _set_entries(path, **entries)


def set_scale_without_gyro(path: Path | str, covariance_scale: list[float]) -> None:
    """Give a model file the covariance scale (6, rotation first) of the steps without gyro
    samples, whose rotation (and deskewed translation) the LiDAR's scans give (frontend.train.
    calibrate with without_gyro); weights and the other calibration untouched."""
    _set_entries(path, covariance_scale_without_gyro=_scale(covariance_scale))


def set_gyro_rotation_sigma(path: Path | str, sigma_rad: list[float]) -> None:
    """Give a model file the sigma (3, rad per axis of the body's rotation vector) of a step's
    rotation where it is the gyro's (frontend.train.calibrate with gyro_rotation_sigma), in place
    of the network's rotation sigma; weights and the other calibration untouched."""
    _set_entries(path, gyro_rotation_sigma_rad=_three_positive(sigma_rad, "gyro_rotation_sigma_rad"))


def set_prior_sigma(
    path: Path | str, weight: torch.Tensor, bias: torch.Tensor, kind: str = "lidar", feature_set: str | None = None, feature_range: torch.Tensor | None = None,
) -> None:
    """Give a model file a prior's sigma (frontend.prior_sigma), the LiDAR's or the camera's by
    `kind`: weight (3, features) and bias (3,) of log sigma per axis, kept in float32 in a float16
    file too (they multiply squared log features of up to about 100). feature_set: the LiDAR
    sigma's features (SIGMA_FEATURE_SETS) the weight was fitted on, and feature_range (2,
    features / 2) the range they are held inside (frontend.prior_sigma.sigma_feature_range; none:
    not held), both stored in the config."""
    switch, head, uses, what = {
        "lidar": ("prior_sigma", "prior_sigma_head", "uses_translation_prior", "LiDAR translation prior"),
        "visual": ("visual_prior_sigma", "visual_prior_sigma_head", "uses_visual_prior", "camera translation prior"),
    }[kind]
    blob = torch.load(Path(path), map_location="cpu", weights_only=False)
    config = dict(blob["config"], **{switch: True})
    if feature_set is not None:
        if kind != "lidar":
            raise ValueError("sigma feature sets are the LiDAR prior's; the camera's sigma has a single set")
        config["prior_sigma_features"] = feature_set
    if kind == "lidar":
        config["prior_sigma_feature_range"] = [] if feature_range is None else feature_range.detach().double().cpu().tolist()
    elif feature_range is not None:
        raise ValueError("a feature range is the LiDAR sigma's; the camera's sigma has none")
    model_config = A2doConfig.from_dict(config)
    if not getattr(model_config, uses):
        raise ValueError(f"{path}: the model has no {what} to give a sigma")
    expected = (3, SIGMA_FEATURE_SETS[model_config.prior_sigma_features] if kind == "lidar" else VISUAL_SIGMA_FEATURES)
    if tuple(weight.shape) != expected:
        raise ValueError(f"{path}: a {what} sigma needs a weight of shape {expected}, got {tuple(weight.shape)}")
    blob["config"] = config
    blob["state_dict"][f"{head}.weight"] = weight.detach().float().cpu().clone()
    blob["state_dict"][f"{head}.bias"] = bias.detach().float().cpu().clone()
    _atomic_save(blob, Path(path))


def torch_device(name: str | torch.device, key: str = "run.device") -> torch.device:
    """`name` as a torch device; a ConfigError naming the setting `key` where torch cannot read
    it or this machine has no such device."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ConfigError(f"{key}: {name!r} is not a torch device (cpu, cuda, cuda:1, mps)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{key}: {name}, but this torch {torch.__version__} sees no CUDA device (use cpu)")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ConfigError(f"{key}: {name}, but torch sees {torch.cuda.device_count()} CUDA device(s)")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"{key}: {name}, but this machine has no MPS device (use cpu)")
    return device


def load_checkpoint(path: Path | str, device: str | torch.device = "cpu") -> tuple[A2do, dict]:
    blob = torch.load(Path(path), map_location=device, weights_only=False)
    model = A2do(A2doConfig.from_dict(blob["config"])).to(device)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, blob


# The priors' sigma heads stay in float32 in a float16 file (set_prior_sigma says why).
SIGMA_HEADS = ("prior_sigma_head.", "visual_prior_sigma_head.")
# Layers a prior switched on at export adds: each starts at zero, so the exported model behaves
# as the one it came from wherever that prior is not taken.
ZERO_START_LAYERS = ("prior_proj.", "prior_correction_head.", "visual_prior_proj.")


def _with_added_priors(state_dict: dict, config: A2doConfig, src) -> dict:
    """state_dict with the zero-start layers of a prior the config adds (an LVIO given the
    camera's prior); any other weight the config needs and the checkpoint lacks is an error."""
    fresh = A2do(config).state_dict()
    missing = [k for k in fresh if k not in state_dict]
    wrong = [k for k in missing if not k.startswith(ZERO_START_LAYERS)]
    if wrong:
        raise ValueError(f"{src}: the overrides need weights the checkpoint does not have: {', '.join(wrong)}")
    reshaped = [k for k in fresh if k in state_dict and fresh[k].shape != state_dict[k].shape]
    if reshaped:
        raise ValueError(
            f"{src}: the overrides change the shape of {', '.join(reshaped)}; a prior's sigma on other features is fitted, not exported "
            "(a2do-slam calibrate --fit-prior-sigma --sigma-features ...)"
        )
    return {**state_dict, **{k: fresh[k] for k in missing}}


def export_checkpoint(src: Path | str, dst: Path | str, model_overrides: dict | None = None, half: bool = False) -> Path:
    """A training checkpoint without its optimizer state: the model, its config, the covariance
    scale, the training config and history (what inference and provenance need). model_overrides
    change inference switches of the config (e.g. rotation_correction); they are kept in the
    checkpoint as `export_overrides`; a prior they switch on starts with its zero-start layers
    (ZERO_START_LAYERS) and its sigma unfitted (`a2do-slam calibrate --fit-prior-sigma`). half
    stores the floating-point weights in float16 (half the file), the priors' sigma heads apart;
    loading copies them back into the float32 model."""
    blob = torch.load(Path(src), map_location="cpu", weights_only=False)
    extra = {k: v for k, v in blob.get("extra", {}).items() if k in ("epoch", "history", "training_config", "export_overrides")}
    config = dict(blob["config"])
    if model_overrides:
        unknown = set(model_overrides) - set(A2doConfig().as_dict())
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(sorted(unknown))}")
        config.update(model_overrides)
        extra["export_overrides"] = {**extra.get("export_overrides", {}), **model_overrides}  # an exported model exported again keeps the first's
    state_dict = _with_added_priors(blob["state_dict"], A2doConfig.from_dict(config), src)  # the overrides must still describe a model
    state_dict = {k: v.half() if half and v.is_floating_point() and not k.startswith(SIGMA_HEADS) else v for k, v in state_dict.items()}
    out = {"config": config, "state_dict": state_dict, "covariance_scale": blob["covariance_scale"], "extra": extra}
    for key in ("factor_inflation", "own_translation_scale", "covariance_scale_without_gyro", "gyro_rotation_sigma_rad"):
        if key in blob:
            out[key] = blob[key]
    _atomic_save(out, Path(dst))
    return Path(dst)
