"""Noise models. GTSAM's Pose3 tangent order is rotation first, then translation; this module is
the only place that order is written out."""

from __future__ import annotations

import gtsam
import numpy as np

ROT = slice(0, 3)
TRANS = slice(3, 6)


def pose_covariance(rot_sigma_rad, trans_sigma_m) -> np.ndarray:
    """6x6 diagonal covariance from rotation (rad) and translation (m) sigmas (scalars or 3-vectors)."""
    rot = np.broadcast_to(np.asarray(rot_sigma_rad, dtype=np.float64), (3,))
    trans = np.broadcast_to(np.asarray(trans_sigma_m, dtype=np.float64), (3,))
    return np.diag(np.concatenate([rot, trans]) ** 2)


def pose_sigmas(covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rot_sigma_rad (3,), trans_sigma_m (3,)) from a 6x6 covariance's diagonal."""
    d = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    return d[ROT], d[TRANS]


def pose_noise(rot_sigma_rad, trans_sigma_m) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Gaussian.Covariance(pose_covariance(rot_sigma_rad, trans_sigma_m))


def noise_from_covariance(covariance: np.ndarray, robust: str | None = None, robust_k: float = 1.345) -> gtsam.noiseModel.Base:
    """A Gaussian noise model from a full covariance, optionally wrapped in a robust kernel
    ('huber' or 'cauchy'; k in units of sigma)."""
    cov = 0.5 * (np.asarray(covariance, dtype=np.float64) + np.asarray(covariance, dtype=np.float64).T)
    base = gtsam.noiseModel.Gaussian.Covariance(cov)
    if robust is None:
        return base
    if robust == "huber":
        kernel = gtsam.noiseModel.mEstimator.Huber.Create(robust_k)
    elif robust == "cauchy":
        kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(robust_k)
    else:
        raise ValueError(f"unknown robust kernel {robust!r}; expected 'huber' or 'cauchy'")
    return gtsam.noiseModel.Robust.Create(kernel, base)


def regularize_covariance(covariance: np.ndarray, min_rot_sigma_rad: float = 1e-5, min_trans_sigma_m: float = 1e-4) -> np.ndarray:
    """Symmetric, positive definite, with a floor on every sigma (no factor claims more certainty
    than the floor)."""
    cov = 0.5 * (covariance + covariance.T)
    w, V = np.linalg.eigh(cov)
    floor = min(min_rot_sigma_rad, min_trans_sigma_m) ** 2
    cov = (V * np.maximum(w, floor)) @ V.T
    floors = np.concatenate([np.full(3, min_rot_sigma_rad**2), np.full(3, min_trans_sigma_m**2)])
    return cov + np.diag(np.maximum(floors - np.diag(cov), 0.0))
