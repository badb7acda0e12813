"""A2DO's loss: homoscedastic (Kendall) weighting of local and global translation and rotation
errors with learnable s1, s2, the usage penalty on the temporal decisions, and a Gaussian NLL
that calibrates the per-frame log-variance."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


def so3_exp(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) rotation vectors -> (..., 3, 3) rotation matrices."""
    theta2 = (rotvec**2).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-12)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)[..., None]
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp(min=1e-12))[..., None]
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(K)
    return eye + a * K + b * (K @ K)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) rotation vectors (angles below pi)."""
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1 + 1e-7, 1 - 1e-7)
    theta = torch.acos(cos)
    w = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], dim=-1)
    scale = torch.where(theta < 1e-4, 0.5 + theta**2 / 12.0, theta / (2.0 * torch.sin(theta)))
    return w * scale[..., None]


def accumulate(poses6: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Compose relative motions (B, T, 6) [rotvec, t] from the window start: (R (B,T,3,3), t (B,T,3))."""
    B, T, _ = poses6.shape
    R_rel = so3_exp(poses6[..., :3])
    R = torch.eye(3, dtype=poses6.dtype, device=poses6.device).expand(B, 3, 3)
    t = poses6.new_zeros(B, 3)
    Rs, ts = [], []
    for k in range(T):
        t = t + (R @ poses6[:, k, 3:, None])[..., 0]
        R = R @ R_rel[:, k]
        Rs.append(R)
        ts.append(t)
    return torch.stack(Rs, 1), torch.stack(ts, 1)


@dataclass
class LossWeights:
    usage_lidar: float = 0.0
    usage_visual: float = 0.0
    usage_imu: float = 0.0
    nll: float = 0.1
    # The translation head's own error also where a prior's translation is taken (which the pose
    # loss then does not see): keeps the head's estimate, and so the filter's choice between it
    # and the prior, meaningful on the steps that keep a prior.
    own_translation: float = 0.0
    # The decisions' gradient taken at the midpoint between keeping and dropping (decision_term).
    decision_midpoint: bool = False


def decision_term(keep: torch.Tensor, translation_gap2: torch.Tensor, translation_weight: torch.Tensor) -> torch.Tensor:
    """A term of value zero whose gradient turns the straight-through gradient of each keep
    decision, as far as it chooses the step's translation, into the exact change of the pose
    loss's translation errors between keeping and dropping.

    Straight through, a decision that picks between translations a (kept) and b (dropped) gets
    the loss's slope at the one it took: keeping a translation that is right gets nothing from
    its own error, however much worse b would be, and the usage penalty alone pulls. For a squared
    error with Hessian H the slope at the midpoint (a + b) / 2 gives the loss's difference
    exactly, and it is the slope at the decision taken plus (1/2 - keep) |a - b|^2 H. Per step t
    of T (0-based), of B windows, H = 2 w (1 + T - t) / (B T): local_t counts the step once,
    global_t in each of the T - t composed translations from t on; w is the weight the loss
    gives both (exp(-s1)). keep (B, T, M) carries the straight-through gradient;
    translation_gap2 (B, T, M) is |a - b|^2 (the model's, in training)."""
    B, T, _ = keep.shape
    steps_on = T - torch.arange(T, device=keep.device, dtype=keep.dtype)  # (T,) composed translations each step enters
    hessian = 2.0 * translation_weight.detach() * (1.0 + steps_on) / (B * T)  # (T,)
    slope_change = (0.5 - keep.detach()) * translation_gap2.detach() * hessian[None, :, None]  # (B, T, M)
    return ((keep - keep.detach()) * slope_change).sum()


def window_global_t(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) each window's global_t: the mean over its steps of the squared error of the translation
    composed from the window's start, for relative motions pred and target (B, T, 6)."""
    _, t_pred = accumulate(pred)
    _, t_true = accumulate(target)
    return ((t_pred - t_true) ** 2).sum(-1).mean(-1)


class A2doLoss(nn.Module):
    def __init__(self, weights: LossWeights | None = None):
        super().__init__()
        self.weights = weights or LossWeights()
        # Learnable homoscedastic log-variances: s1 for translation, s2 for rotation.
        self.s1 = nn.Parameter(torch.tensor(0.0))
        self.s2 = nn.Parameter(torch.tensor(-3.0))

    def forward(self, out: dict, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """out: the model's window output; target: (B, T, 6) true relative motions."""
        pred = out["pose"]
        local_t = ((pred[..., 3:] - target[..., 3:]) ** 2).sum(-1).mean()
        local_r = ((pred[..., :3] - target[..., :3]) ** 2).sum(-1).mean()
        R_p, t_p = accumulate(pred)
        R_g, t_g = accumulate(target)
        global_t = ((t_p - t_g) ** 2).sum(-1).mean()
        global_r = (so3_log(R_g.transpose(-1, -2) @ R_p) ** 2).sum(-1).mean()
        pose = (local_t + global_t) * torch.exp(-self.s1) + self.s1 + (local_r + global_r) * torch.exp(-self.s2) + self.s2
        w = self.weights
        usage_rates = out["keep"].mean(dim=(0, 1))  # (M,) share of frames each modality is kept
        usage = w.usage_lidar * usage_rates[0] + w.usage_visual * usage_rates[1] + w.usage_imu * usage_rates[2]
        err2 = (pred - target) ** 2
        nll = 0.5 * (err2.detach() * torch.exp(-out["logvar"]) + out["logvar"]).sum(-1).mean()
        taken = out["prior_taken"].detach()  # (B, T)
        own_t = (((out["own_translation"] - target[..., 3:]) ** 2).sum(-1) * taken).sum() / taken.sum().clamp(min=1.0)
        total = pose + usage + w.nll * nll + w.own_translation * own_t * torch.exp(-self.s1)
        if w.decision_midpoint and "translation_gap2" in out:
            total = total + decision_term(out["keep"], out["translation_gap2"], torch.exp(-self.s1))
        return {
            "total": total, "pose": pose, "local_t": local_t, "local_r": local_r, "global_t": global_t, "global_r": global_r, "usage": usage, "nll": nll,
            "own_t": own_t,
        }
