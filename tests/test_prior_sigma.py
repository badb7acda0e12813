"""The LiDAR prior's sigma: the quantile fit gives each condition its own 1-sigma coverage where a
single sigma cannot, and the model takes it only where it takes the prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend.lidar_prior import INLIER_SHARE, QUALITY_NAMES
from frontend.model import A2do, A2doConfig
from frontend.prior_sigma import COVERAGE_1SIGMA, SIGMA_FEATURES, fit_prior_sigma, sigma_features
from tests.conftest import TINY

# Typical alignment quality (validation drives): clear noon and a rainy night.
CLEAR = dict(inlier_share=0.87, residual_rms_m=0.017, log_info_x=7.7, log_info_y=9.4, log_info_z=10.6, valid_share=0.94)
RAIN = dict(inlier_share=0.09, residual_rms_m=0.022, log_info_x=5.0, log_info_y=6.3, log_info_z=7.9, valid_share=0.58)


def _steps(quality: dict, error_scale_m: float, n: int, g: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Priors (n, 9) around a quality, 1.2 m forward, and true translations whose errors are
    Laplace-distributed (heavy-tailed, as the alignment's are)."""
    prior = np.zeros((n, 3 + len(QUALITY_NAMES)))
    prior[:, 0] = 1.2 + 0.1 * g.standard_normal(n)
    for i, name in enumerate(QUALITY_NAMES):
        prior[:, 3 + i] = quality[name] * np.exp(0.05 * g.standard_normal(n))
    true_t = prior[:, :3] - g.laplace(0.0, error_scale_m, (n, 3))
    return torch.tensor(prior, dtype=torch.float32), torch.tensor(true_t, dtype=torch.float32)


def test_the_quantile_fit_gives_each_condition_its_own_one_sigma_coverage():
    g = np.random.default_rng(0)
    (pc, tc), (pr, tr) = _steps(CLEAR, 0.002, 1500, g), _steps(RAIN, 0.02, 1500, g)
    weight, bias = fit_prior_sigma(torch.cat([pc, pr]), torch.cat([tc, tr]))
    assert weight.shape == (3, SIGMA_FEATURES) and bias.shape == (3,)
    sigma = lambda p: torch.exp(sigma_features(p) @ weight.T + bias)  # noqa: E731
    # Fresh steps of each condition: about 68 % inside 1 sigma in both.
    for quality, scale in ((CLEAR, 0.002), (RAIN, 0.02)):
        p, t = _steps(quality, scale, 2000, g)
        inside = ((p[:, :3] - t).abs() <= sigma(p)).float().mean().item()
        assert 0.64 <= inside <= 0.72, (quality, inside)
    ratio = (sigma(pr).median(0).values / sigma(pc).median(0).values).numpy()
    assert np.all((ratio > 7) & (ratio < 14)), ratio  # the errors' scale differs tenfold
    # One sigma for both (the pooled 68th percentile) is far off in each.
    err_c, err_r = (pc[:, :3] - tc).abs(), (pr[:, :3] - tr).abs()
    pooled = torch.quantile(torch.cat([err_c, err_r]), COVERAGE_1SIGMA, dim=0)
    assert (err_c <= pooled).float().mean() > 0.95 and (err_r <= pooled).float().mean() < 0.45


def test_too_few_steps_with_a_prior_is_an_error():
    p, t = _steps(CLEAR, 0.002, 400, np.random.default_rng(1))
    p[20:, INLIER_SHARE] = 0.0  # the alignment failed: those steps do not count
    with pytest.raises(ValueError, match="only 20 steps"):
        fit_prior_sigma(p, t)


def test_the_model_takes_the_priors_sigma_only_where_it_takes_the_prior():
    with pytest.raises(ValueError, match="translation_correction=false"):
        A2doConfig.compact(**TINY, translation_prior=True, prior_sigma=True)
    cfg = A2doConfig.compact(**TINY, ablation="base", translation_prior=True, translation_correction=False, prior_sigma=True)
    model = A2do(cfg).eval()
    with torch.no_grad():
        model.prior_sigma_head.weight.zero_()
        model.prior_sigma_head.bias.copy_(torch.log(torch.tensor([0.01, 0.002, 0.001])))
    B, T = 2, 3
    g = torch.Generator().manual_seed(0)
    prior = torch.zeros(B, T, 3 + len(QUALITY_NAMES))
    prior[..., 0], prior[..., INLIER_SHARE] = 1.25, 0.8
    prior[:, 2, INLIER_SHARE] = 0.0  # the last step's alignment matched nothing
    present = torch.ones(B, T, 3)
    present[:, 1, 0] = 0.0  # the middle step has no LiDAR
    x = dict(
        vertex=torch.randn(B, T, 6, *cfg.lidar_hw, generator=g), normal=torch.randn(B, T, 6, *cfg.lidar_hw, generator=g),
        rgb=torch.randn(B, T, 6, *cfg.rgb_hw, generator=g), imu=torch.randn(B, T, 2, cfg.imu_samples, 6, generator=g),
        present=present, rot_prior=torch.zeros(B, T, 3), lidar_prior=prior,
    )
    with torch.no_grad():
        out = model(**x)
        plain = A2do(A2doConfig.compact(**TINY, ablation="base", translation_prior=True, translation_correction=False))
        plain.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith("prior_sigma_head.")})
        network = plain.eval()(**x)["logvar"]
    expected = 2 * torch.log(torch.tensor([0.01, 0.002, 0.001]))
    torch.testing.assert_close(out["logvar"][:, 0, 3:], expected.expand(B, 3))
    torch.testing.assert_close(out["logvar"][:, 1:, 3:], network[:, 1:, 3:])  # no LiDAR / no match: the network's
    torch.testing.assert_close(out["logvar"][..., :3], network[..., :3])  # the rotation's is the network's
