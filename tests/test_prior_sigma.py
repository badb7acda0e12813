"""The priors' sigma (the LiDAR's, the camera's): the quantile fit gives each condition its own
1-sigma coverage where a single sigma cannot, and the model takes it only where it takes the prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend.checkpoint import load_checkpoint, save_checkpoint, set_prior_sigma
from frontend.lidar_prior import INLIER_SHARE, QUALITY_NAMES
from frontend.model import A2do, A2doConfig
from frontend.prior_sigma import (
    COVERAGE_1SIGMA, SIGMA_FEATURE_SETS, SIGMA_FEATURES, VISUAL_SIGMA_FEATURES, fit_prior_sigma, fit_visual_prior_sigma, sigma_feature_range, sigma_features,
    visual_sigma_features,
)
from frontend.visual_prior import VISUAL_INLIER_SHARE, VISUAL_PRIOR_FEATURES, VISUAL_QUALITY_COLUMN
from tests.conftest import TINY

# Typical alignment quality (validation drives): clear noon and a rainy night.
CLEAR = dict(inlier_share=0.87, residual_rms_m=0.017, log_info_x=7.7, log_info_y=9.4, log_info_z=10.6, valid_share=0.94, seen_share=1.0, reach_m=21.0, start_retained_x=0.0, start_age_steps=0.0)
RAIN = dict(inlier_share=0.09, residual_rms_m=0.022, log_info_x=5.0, log_info_y=6.3, log_info_z=7.9, valid_share=0.58, seen_share=1.0, reach_m=17.0, start_retained_x=0.0, start_age_steps=0.0)


def _steps(quality: dict, error_scale_m: float, n: int, g: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Priors (n, PRIOR_WIDTH) around a quality, 1.2 m forward, and true translations whose errors are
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


# The same surface share, lost two ways: a light fog that takes the far returns (the errors grow
# tenfold) and a cover over 90 degrees of the scan (they do not).
FOG_SAME_SHARE = dict(CLEAR, valid_share=0.70, reach_m=12.0)
COVER_SAME_SHARE = dict(CLEAR, valid_share=0.70, seen_share=0.75)


def test_the_extent_features_tell_a_fog_from_a_cover_where_the_alignment_cannot():
    """Fitted on clear, fog and cover steps whose alignment quality is the same but for the
    scan's extent: "alignment" gives the fog and the cover one sigma (too narrow in one, too wide
    in the other); "extent" gives each about 68 % inside 1 sigma."""
    g = np.random.default_rng(2)
    conditions = ((CLEAR, 0.002), (FOG_SAME_SHARE, 0.02), (COVER_SAME_SHARE, 0.002))
    fit_steps = [_steps(q, scale, 1500, g) for q, scale in conditions]
    fresh = [_steps(q, scale, 2000, g) for q, scale in conditions]
    inside = {}
    for feature_set in SIGMA_FEATURE_SETS:
        weight, bias = fit_prior_sigma(torch.cat([p for p, _ in fit_steps]), torch.cat([t for _, t in fit_steps]), feature_set=feature_set)
        assert weight.shape == (3, SIGMA_FEATURE_SETS[feature_set])
        sigma = lambda p: torch.exp(sigma_features(p, feature_set) @ weight.T + bias)  # noqa: E731
        inside[feature_set] = [((p[:, :3] - t).abs() <= sigma(p)).float().mean().item() for p, t in fresh]
    assert all(0.64 <= x <= 0.72 for x in inside["extent"]), inside
    fog, cover = inside["alignment"][1:]
    assert fog < 0.55 and cover > 0.85, inside


# Fog that leaves only the near road: the same scan's quality whether the prior's solve began at
# the right speed (the step is right, 2 cm) or at rest while the car drove on (off by the step);
# only the probe tells them apart (frontend.lidar_prior, probe_shift_m).
DENSE_FOG = dict(CLEAR, inlier_share=0.13, log_info_x=3.1, valid_share=0.09, reach_m=7.0)
SEEN = dict(DENSE_FOG, start_retained_x=0.02)
NOT_SEEN = dict(DENSE_FOG, start_retained_x=0.95)


def test_the_observability_features_tell_a_step_the_scan_saw_from_one_it_did_not():
    """Fitted on clear steps and dense-fog steps that differ only in what the probe found:
    "extent" gives both fogs one sigma (too wide where the scan saw the motion, too narrow where it
    did not); "observability" gives each about 68 % inside 1 sigma, and a prior without the probe's
    column is an error for it."""
    g = np.random.default_rng(4)
    conditions = ((CLEAR, 0.002), (SEEN, 0.02), (NOT_SEEN, 0.3))
    fit_steps = [_steps(q, scale, 1500, g) for q, scale in conditions]
    fresh = [_steps(q, scale, 2000, g) for q, scale in conditions]
    inside = {}
    for feature_set in ("extent", "observability"):
        weight, bias = fit_prior_sigma(torch.cat([p for p, _ in fit_steps]), torch.cat([t for _, t in fit_steps]), feature_set=feature_set)
        sigma = lambda p: torch.exp(sigma_features(p, feature_set) @ weight.T + bias)  # noqa: E731
        inside[feature_set] = [((p[:, :3] - t).abs() <= sigma(p)).float().mean().item() for p, t in fresh]
    assert all(0.64 <= x <= 0.72 for x in inside["observability"]), inside
    seen, not_seen = inside["extent"][1:]
    assert seen > 0.85 and not_seen < 0.55, inside
    with pytest.raises(ValueError, match="observability"):
        sigma_features(fresh[0][0][:, :-2], "observability")  # without the probe's column (and the age)


# Blind steps (the probe kept its shift), started from a translation one step old or carried over
# thirty blind steps (the speed has changed since).
BLIND_FRESH_START = dict(NOT_SEEN, start_age_steps=1.0)
BLIND_STALE_START = dict(NOT_SEEN, start_age_steps=30.0)


def test_the_start_age_tells_a_fresh_start_from_a_stale_one_and_the_fits_range_holds_the_features(tmp_path):
    """Fitted on clear steps and blind ones whose start is fresh (errors of a few cm) or stale
    (tenfold): "observability" gives both blind kinds one sigma, "observability_age" each about
    68 % inside 1 sigma. Held inside the fit's range (stored with the fit in the model file), a
    step far outside it (an alignment that matched a handful of points: 0.3 mm residual, 0.2 %
    inliers) has the features of the range's edge instead of the quadratic's extrapolation."""
    g = np.random.default_rng(5)
    conditions = ((CLEAR, 0.002), (BLIND_FRESH_START, 0.03), (BLIND_STALE_START, 0.3))
    fit_steps = [_steps(q, scale, 1500, g) for q, scale in conditions]
    fresh = [_steps(q, scale, 2000, g) for q, scale in conditions]
    priors, true_t = torch.cat([p for p, _ in fit_steps]), torch.cat([t for _, t in fit_steps])
    inside, fits = {}, {}
    for feature_set in ("observability", "observability_age"):
        weight, bias = fits[feature_set] = fit_prior_sigma(priors, true_t, feature_set=feature_set)
        sigma = lambda p: torch.exp(sigma_features(p, feature_set) @ weight.T + bias)  # noqa: E731
        inside[feature_set] = [((p[:, :3] - t).abs() <= sigma(p)).float().mean().item() for p, t in fresh]
    assert all(0.64 <= x <= 0.72 for x in inside["observability_age"]), inside
    fresh_start, stale_start = inside["observability"][1:]
    assert fresh_start > 0.85 and stale_start < 0.55, inside

    held = sigma_feature_range(priors, "observability_age")
    assert held.shape == (2, SIGMA_FEATURE_SETS["observability_age"] // 2) and torch.all(held[0] <= held[1])
    few = fresh[1][0][:4].clone()
    few[:, 3 + QUALITY_NAMES.index("residual_rms_m")], few[:, INLIER_SHARE] = 3e-4, 0.002
    free, kept_in = sigma_features(few, "observability_age")[:, :12], sigma_features(few, "observability_age", held)[:, :12]
    assert torch.all(free[:, :2] < held[0, :2] - 1.0)  # far below the fit's residual and inlier share
    torch.testing.assert_close(kept_in[:, :2], held[0, :2].expand(4, 2))
    assert torch.all((kept_in >= held[0]) & (kept_in <= held[1]))

    cfg = A2doConfig.compact(**TINY, ablation="base", variant="lio", translation_prior=True, translation_correction=False, prior_sigma=True, lidar_prior_probe_shift_m=0.3)
    path = tmp_path / "lio.pt"
    save_checkpoint(path, A2do(cfg))
    set_prior_sigma(path, *fits["observability_age"], "lidar", "observability_age", held)
    model, _ = load_checkpoint(path)
    assert model.config.prior_sigma_features == "observability_age"
    torch.testing.assert_close(model.prior_sigma_feature_range, held)
    set_prior_sigma(path, *fits["observability"], "lidar", "observability")  # another fit: no range of its own
    assert load_checkpoint(path)[0].config.prior_sigma_feature_range == ()


def test_a_feature_that_never_varies_gets_no_weight():
    """Drives without a blocked cover: the seen share is 1 on every step; its weight is 0 rather
    than whatever the solver leaves in a zero column (the sigma stays finite behind a cover)."""
    g = np.random.default_rng(3)
    p, t = (torch.cat(x) for x in zip(_steps(CLEAR, 0.002, 800, g), _steps(RAIN, 0.02, 800, g)))
    p[:, QUALITY_NAMES.index("seen_share") + 3] = 1.0
    weight, bias = fit_prior_sigma(p, t, feature_set="extent")
    seen = (7, 16)  # log seen share and its square
    assert torch.all(weight[:, seen] == 0)
    blocked = p.clone()  # a cover over three quarters of the columns takes their surfaces too
    blocked[:, QUALITY_NAMES.index("seen_share") + 3] = 0.25
    blocked[:, QUALITY_NAMES.index("valid_share") + 3] *= 0.25
    torch.testing.assert_close(sigma_features(blocked, "extent") @ weight.T, sigma_features(p, "extent") @ weight.T)


def test_an_unknown_feature_set_and_a_short_prior_are_errors():
    with pytest.raises(ValueError, match="prior_sigma_features"):
        A2doConfig.compact(**TINY, translation_prior=True, translation_correction=False, prior_sigma=True, prior_sigma_features="range")
    with pytest.raises(ValueError, match="lidar_prior_probe_shift_m"):
        A2doConfig.compact(**TINY, translation_prior=True, translation_correction=False, prior_sigma=True, prior_sigma_features="observability")
    with pytest.raises(ValueError, match="unknown LiDAR sigma feature set"):
        sigma_features(torch.zeros(2, 3 + len(QUALITY_NAMES)), "range")
    cfg = A2doConfig.compact(**TINY, ablation="base", translation_prior=True, translation_correction=False, prior_sigma=True, prior_sigma_features="extent")
    model = A2do(cfg).eval()
    feats = torch.zeros(1, 3, cfg.feature_dim)
    with pytest.raises(ValueError, match="scan's extent"):
        model.step(feats, torch.ones(1, 3), rot_prior=torch.zeros(1, 3), lidar_prior=torch.zeros(1, 9))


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


def _camera_steps(inlier_share: float, error_scale_m: float, n: int, g: np.random.Generator, failed: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera priors (n, 7) at one quality, 0.8 m forward (zero where the solve failed), and true
    translations whose errors are Laplace-distributed."""
    prior = np.zeros((n, VISUAL_PRIOR_FEATURES))
    true_t = np.zeros((n, 3))
    true_t[:, 0] = 0.8 + 0.1 * g.standard_normal(n)
    prior[:, VISUAL_QUALITY_COLUMN["tracked_share"]] = (0.05 if failed else 0.6) * np.exp(0.1 * g.standard_normal(n))
    if not failed:
        prior[:, VISUAL_INLIER_SHARE] = inlier_share * np.exp(0.05 * g.standard_normal(n))
        prior[:, VISUAL_QUALITY_COLUMN["log_inliers"]] = np.log1p(240 * prior[:, VISUAL_INLIER_SHARE])
        prior[:, VISUAL_QUALITY_COLUMN["residual_px"]] = 0.3 / inlier_share * np.exp(0.05 * g.standard_normal(n))
        prior[:, :3] = true_t + g.laplace(0.0, error_scale_m, (n, 3))
    return torch.tensor(prior, dtype=torch.float32), torch.tensor(true_t, dtype=torch.float32)


def test_the_camera_priors_sigma_follows_its_quality_and_says_when_the_solve_failed():
    """By day (most corners agree) the errors are centimetres, in fog (a third agree) ten times
    that, and a failed solve (zero translation) is off by the whole motion: after the fit each
    has about 68 % of its errors inside 1 sigma, and the failed steps' sigma is as large as the
    motion."""
    g = np.random.default_rng(2)
    kinds = {"day": (0.9, 0.01, False), "fog": (0.3, 0.1, False), "failed": (0.0, 0.0, True)}
    fit_on = [_camera_steps(*kind[:2], 800, g, failed=kind[2]) for kind in kinds.values()]
    weight, bias = fit_visual_prior_sigma(torch.cat([p for p, _ in fit_on]), torch.cat([t for _, t in fit_on]))
    assert weight.shape == (3, VISUAL_SIGMA_FEATURES) and bias.shape == (3,)
    sigma = lambda p: torch.exp(visual_sigma_features(p) @ weight.T + bias)  # noqa: E731
    forward_sigma = {}
    for name, (share, scale, failed) in kinds.items():
        p, t = _camera_steps(share, scale, 2000, g, failed=failed)
        inside = ((p[:, 0] - t[:, 0]).abs() <= sigma(p)[:, 0]).float().mean().item()
        assert 0.62 <= inside <= 0.74, (name, inside)
        forward_sigma[name] = sigma(p)[:, 0].median().item()
    assert 5 < forward_sigma["fog"] / forward_sigma["day"] < 20, forward_sigma
    assert 0.5 < forward_sigma["failed"] < 1.5, forward_sigma


def test_the_vio_takes_the_camera_priors_sigma_only_where_it_keeps_the_camera():
    with pytest.raises(ValueError, match="visual_prior=true"):
        A2doConfig.compact(**TINY, variant="vio", visual_prior_sigma=True)
    cfg = A2doConfig.compact(**TINY, variant="vio", ablation="base", visual_prior=True, visual_prior_sigma=True)
    model = A2do(cfg).eval()
    sigma_m = torch.tensor([0.03, 0.01, 0.005])
    with torch.no_grad():
        model.visual_prior_sigma_head.weight.zero_()
        model.visual_prior_sigma_head.bias.copy_(torch.log(sigma_m))
    B, T = 2, 3
    g = torch.Generator().manual_seed(0)
    prior = torch.zeros(B, T, VISUAL_PRIOR_FEATURES)
    prior[..., 0], prior[..., VISUAL_INLIER_SHARE] = 0.8, 0.7
    present = torch.ones(B, T, 3)
    present[:, 1, 1] = 0.0  # the middle step has no image
    x = dict(
        vertex=torch.zeros(B, T, 6, *cfg.lidar_hw), normal=torch.zeros(B, T, 6, *cfg.lidar_hw), rgb=torch.rand(B, T, 6, *cfg.rgb_hw, generator=g),
        imu=torch.randn(B, T, 2, cfg.imu_samples, 6, generator=g), present=present, rot_prior=torch.zeros(B, T, 3), visual_prior=prior,
    )
    with torch.no_grad():
        out = model(**x)
        plain = A2do(A2doConfig.compact(**TINY, variant="vio", ablation="base", visual_prior=True))
        plain.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith("visual_prior_sigma_head.")})
        network = plain.eval()(**x)["logvar"]
    taken = torch.tensor([1.0, 0.0, 1.0]).expand(B, T)
    torch.testing.assert_close(out["prior_taken"], taken)
    torch.testing.assert_close(out["logvar"][:, [0, 2], 3:], (2 * torch.log(sigma_m)).expand(B, 2, 3))
    torch.testing.assert_close(out["logvar"][:, 1, 3:], network[:, 1, 3:])  # no image: the network's own
    torch.testing.assert_close(out["logvar"][..., :3], network[..., :3])
