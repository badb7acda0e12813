"""An LVIO with both priors (`fuse_priors`): the LiDAR's and the camera's translations weighed by
their sigmas, the surer one alone where they disagree, the LiDAR's alone where the camera has
nothing; the export that gives an LVIO the camera's prior; the shipped fused LVIO."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from frontend.checkpoint import SHIPPED_MODEL, export_checkpoint, load_checkpoint, save_checkpoint
from frontend.lidar_prior import INLIER_SHARE, PRIOR_FEATURES
from frontend.model import A2do, A2doConfig
from frontend.odometry import A2doOdometry
from frontend.prior_sigma import SIGMA_FEATURES, VISUAL_SIGMA_FEATURES
from frontend.visual_prior import VISUAL_INLIER_SHARE, VISUAL_PRIOR_FEATURES
from tests.conftest import TINY, batch

BOTH_PRIORS = dict(variant="lvio", translation_prior=True, translation_correction=False, prior_sigma=True, visual_prior=True, visual_prior_sigma=True)


def _fusing_model(lidar_sigma_m: float, camera_sigma_m: float) -> A2do:
    """A tiny LVIO that fuses, its priors' sigmas constant (zero weights, log sigma as the bias)."""
    torch.manual_seed(0)
    model = A2do(A2doConfig.compact(**TINY, **BOTH_PRIORS, fuse_priors=True)).eval()
    for head, sigma in ((model.prior_sigma_head, lidar_sigma_m), (model.visual_prior_sigma_head, camera_sigma_m)):
        torch.nn.init.zeros_(head.weight)
        torch.nn.init.constant_(head.bias, math.log(sigma))
    return model


def _step(model: A2do, lidar_t, camera_t, camera_solved=True, keep_camera=True) -> dict:
    """One decoder step with both modalities kept (the camera as asked) and the given priors."""
    D = model.config.feature_dim
    feats = torch.randn(1, 3, D)
    lidar_prior = torch.zeros(1, PRIOR_FEATURES)
    lidar_prior[0, :3] = torch.tensor(lidar_t)
    lidar_prior[0, INLIER_SHARE] = 0.8
    visual_prior = torch.zeros(1, VISUAL_PRIOR_FEATURES)
    if camera_solved:
        visual_prior[0, :3] = torch.tensor(camera_t)
        visual_prior[0, VISUAL_INLIER_SHARE] = 0.7
    keep = torch.tensor([[1.0, float(keep_camera), 1.0]])
    with torch.no_grad():
        return model.step(feats, torch.ones(1, 3), None, keep, torch.zeros(1, 3), lidar_prior, visual_prior)


def test_the_two_priors_are_weighed_by_their_sigmas_and_the_surer_one_is_taken_where_they_disagree():
    model = _fusing_model(lidar_sigma_m=0.01, camera_sigma_m=0.02)
    # Consistent (0.01 m apart, chi-square 0.2): the LiDAR weighs 0.02^2 / (0.01^2 + 0.02^2) = 0.8.
    out = _step(model, [1.0, 0.0, 0.0], [1.01, 0.0, 0.0])
    torch.testing.assert_close(out["pose"][0, 3:], torch.tensor([1.002, 0.0, 0.0]))
    torch.testing.assert_close(out["logvar"][0, 3:].exp(), torch.full((3,), 1.0 / (1.0 / 0.01**2 + 1.0 / 0.02**2)))
    torch.testing.assert_close(out["lidar_weight"][0], torch.full((3,), 0.8))
    assert out["prior_taken"][0] == 1.0
    # 0.2 m apart (chi-square 80, beyond the gate): the LiDAR alone, with its own variance.
    out = _step(model, [1.0, 0.0, 0.0], [1.2, 0.0, 0.0])
    torch.testing.assert_close(out["pose"][0, 3:], torch.tensor([1.0, 0.0, 0.0]))
    torch.testing.assert_close(out["logvar"][0, 3:].exp(), torch.full((3,), 0.01**2))
    torch.testing.assert_close(out["lidar_weight"][0], torch.ones(3))
    # The camera the surer one and the two far apart: the camera alone.
    model = _fusing_model(lidar_sigma_m=0.05, camera_sigma_m=0.02)
    out = _step(model, [1.0, 0.0, 0.0], [1.5, 0.1, 0.0])
    torch.testing.assert_close(out["pose"][0, 3:], torch.tensor([1.5, 0.1, 0.0]))
    torch.testing.assert_close(out["logvar"][0, 3:].exp(), torch.full((3,), 0.02**2))
    torch.testing.assert_close(out["lidar_weight"][0], torch.zeros(3))


def test_without_a_camera_solve_or_with_the_camera_dropped_the_lidar_is_taken_alone():
    model = _fusing_model(lidar_sigma_m=0.05, camera_sigma_m=0.01)
    for out in (_step(model, [0.9, 0.1, 0.0], [1.0, 0.0, 0.0], camera_solved=False), _step(model, [0.9, 0.1, 0.0], [1.0, 0.0, 0.0], keep_camera=False)):
        torch.testing.assert_close(out["pose"][0, 3:], torch.tensor([0.9, 0.1, 0.0]))
        torch.testing.assert_close(out["logvar"][0, 3:].exp(), torch.full((3,), 0.05**2))
        torch.testing.assert_close(out["lidar_weight"][0], torch.ones(3))


def test_fusion_needs_an_lvio_with_both_priors_and_their_sigmas_and_a_positive_gate():
    with pytest.raises(ValueError, match="fuse_priors"):
        A2doConfig.compact(**TINY, **{**BOTH_PRIORS, "visual_prior_sigma": False}, fuse_priors=True)
    with pytest.raises(ValueError, match="fuse_priors"):
        A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_sigma=True, fuse_priors=True)
    for gate in (0.0, -1.0, "11.34", True):
        with pytest.raises(ValueError, match="fuse_priors_gate"):
            A2doConfig.compact(**TINY, **BOTH_PRIORS, fuse_priors=True, fuse_priors_gate=gate)


def test_an_lvio_exported_with_the_cameras_prior_starts_from_its_weights_and_gives_the_same_motions(tmp_path):
    """The camera prior's projection starts at zero, so an LVIO given it at export (before its
    sigma is fitted and fusion switched on) decodes exactly as before; a switch that needs
    weights only fitting can give (the camera prior's sigma head) is refused by name."""
    torch.manual_seed(3)
    cfg = A2doConfig.compact(**TINY, variant="lvio", translation_prior=True, translation_correction=False, prior_sigma=True)
    model = A2do(cfg).eval()
    torch.nn.init.normal_(model.pose_head.weight, std=0.1)
    torch.nn.init.normal_(model.prior_sigma_head.weight, std=0.1)
    save_checkpoint(tmp_path / "lvio.pt", model, 2.0)
    export_checkpoint(tmp_path / "lvio.pt", tmp_path / "with_camera.pt", {"visual_prior": True})
    exported, _ = load_checkpoint(tmp_path / "with_camera.pt")
    assert exported.config.uses_visual_prior and not exported.config.fuse_priors
    x = batch(cfg, B=2, T=3)
    lidar_prior = torch.rand(2, 3, PRIOR_FEATURES)
    visual_prior = torch.rand(2, 3, VISUAL_PRIOR_FEATURES)
    with torch.no_grad():
        before = model(**x, lidar_prior=lidar_prior)
        after = exported(**x, lidar_prior=lidar_prior, visual_prior=visual_prior)
    for key in ("pose", "logvar", "keep"):
        torch.testing.assert_close(after[key], before[key])
    with pytest.raises(ValueError, match="visual_prior_sigma_head"):
        export_checkpoint(tmp_path / "lvio.pt", tmp_path / "no.pt", {"visual_prior": True, "visual_prior_sigma": True})


def test_a_half_precision_export_keeps_the_priors_sigma_heads_in_float32(tmp_path):
    cfg = A2doConfig.compact(**TINY, **BOTH_PRIORS)
    save_checkpoint(tmp_path / "m.pt", A2do(cfg), 1.0)
    export_checkpoint(tmp_path / "m.pt", tmp_path / "half.pt", half=True)
    state = torch.load(tmp_path / "half.pt", weights_only=False)["state_dict"]
    assert state["pose_head.weight"].dtype == torch.float16
    assert state["prior_sigma_head.weight"].dtype == torch.float32 and state["visual_prior_sigma_head.weight"].dtype == torch.float32
    assert state["prior_sigma_head.weight"].shape[1] == SIGMA_FEATURES and state["visual_prior_sigma_head.weight"].shape[1] == VISUAL_SIGMA_FEATURES


@pytest.fixture(scope="module")
def clear_day(tmp_path_factory):
    root = tmp_path_factory.mktemp("fusion")
    return open_sequence(simulate(SCENARIOS["Town02_dynamic_clear_noon"], 8, 7, root / "day", workers=2, camera_scale=0.5))


def test_the_shipped_fused_lvio_lies_between_its_two_priors_and_is_the_lidars_without_a_camera(clear_day):
    """The shipped fused LVIO on a drive it was not trained on: each step's translation is, per
    axis, between the LiDAR's and the camera's (or the surer one's where they disagree), with the
    LiDAR's share as its diagnostics say; with every image missing it is the LiDAR's alone."""
    path = SHIPPED_MODEL.parent / "a2do_compact_lvio_fused.pt"
    cal = clear_day.calibration
    odometry = A2doOdometry.from_checkpoint(path, lidar=cal.lidar, camera=cal.camera, T_body_cam=cal.T_body_cam, T_body_imu=cal.T_body_imu)
    assert odometry.model.config.fuse_priors and odometry.model.config.visual_prior_min_corner_eigenvalue == pytest.approx(3e-4)
    motions = [m for m in (odometry.step(frame) for frame in clear_day.frames) if m is not None]
    weights = np.array([m.diagnostics["lidar_weight"] for m in motions])
    assert ((weights > 0.0) & (weights < 1.0)).any(), weights  # the camera counts somewhere by day
    for m, w in zip(motions, weights):
        t_lidar, t_camera = np.array(m.diagnostics["lidar_prior"]["t_m"]), np.array(m.diagnostics["visual_prior"]["t_m"])
        np.testing.assert_allclose(m.T_prev_curr[:3, 3], w * t_lidar + (1.0 - w) * t_camera, atol=1e-5)
    blind = A2doOdometry.from_checkpoint(path, lidar=cal.lidar, camera=cal.camera, T_body_cam=cal.T_body_cam, T_body_imu=cal.T_body_imu, drop_modalities=("visual",))
    for m in (m for m in (blind.step(frame) for frame in clear_day.frames) if m is not None):
        np.testing.assert_allclose(m.T_prev_curr[:3, 3], m.diagnostics["lidar_prior"]["t_m"], atol=1e-6)
        assert m.diagnostics["lidar_weight"] == [1.0, 1.0, 1.0]


@pytest.fixture(scope="module")
def rainy_night(tmp_path_factory):
    root = tmp_path_factory.mktemp("fusion_night")
    return open_sequence(simulate(SCENARIOS["Town02_static_rainy_night"], 16, 8, root / "night", workers=2, camera_scale=0.5))


def _camera_keep_rate(path, seq) -> float:
    cal = seq.calibration
    odometry = A2doOdometry.from_checkpoint(path, lidar=cal.lidar, camera=cal.camera, T_body_cam=cal.T_body_cam, T_body_imu=cal.T_body_imu)
    motions = [m for m in (odometry.step(frame) for frame in seq.frames) if m is not None]
    return float(np.mean([m.diagnostics["keep"]["visual"] for m in motions]))


def test_the_shipped_fused_lvios_filter_drops_the_camera_at_night_in_the_rain_and_keeps_it_by_day(clear_day, rainy_night):
    """Its temporal filter, trained with the camera's usage penalty, keeps the camera where the
    road prior counts (by day) and drops it where it adds nothing (at night in the rain, where
    the road solve fails)."""
    path = SHIPPED_MODEL.parent / "a2do_compact_lvio_fused.pt"
    assert _camera_keep_rate(path, clear_day) == 1.0
    assert _camera_keep_rate(path, rainy_night) < 0.5


def test_a_fused_lvio_on_a_sequence_without_camera_geometry_warns_and_takes_the_lidar_alone(clear_day, caplog):
    import dataclasses

    path = SHIPPED_MODEL.parent / "a2do_compact_lvio_fused.pt"
    odometry = A2doOdometry.from_checkpoint(path)
    with caplog.at_level("WARNING", logger="frontend.odometry"):
        odometry.use_calibration(dataclasses.replace(clear_day.calibration, camera=None))
    assert "without the camera's to fuse it with" in caplog.text
    motions = [m for m in (odometry.step(clear_day[i]) for i in range(4)) if m is not None]
    assert len(motions) == 3
    for m in motions:
        np.testing.assert_allclose(m.T_prev_curr[:3, 3], m.diagnostics["lidar_prior"]["t_m"], atol=1e-6)
        assert m.diagnostics["lidar_weight"] == [1.0, 1.0, 1.0] and "visual_prior" not in m.diagnostics


def test_in_training_each_decision_reports_how_far_turning_it_round_moves_the_translation():
    """translation_gap2: the squared distance to the translation with the LiDAR's or the
    camera's decision turned round (the IMU's chooses none); nothing of it at inference."""
    model = _fusing_model(lidar_sigma_m=0.01, camera_sigma_m=0.02).train()
    model.reports_translation_gaps = True  # as a training with the midpoint gradient sets it
    D = model.config.feature_dim
    lidar_prior = torch.zeros(1, PRIOR_FEATURES)
    lidar_prior[0, :3] = torch.tensor([1.0, 0.0, 0.0])
    lidar_prior[0, INLIER_SHARE] = 0.8
    visual_prior = torch.zeros(1, VISUAL_PRIOR_FEATURES)
    visual_prior[0, :3] = torch.tensor([1.01, 0.0, 0.0])
    visual_prior[0, VISUAL_INLIER_SHARE] = 0.7
    feats = torch.randn(1, 3, D)

    def step(keep):
        return model.step(feats, torch.ones(1, 3), None, torch.tensor([keep]), torch.zeros(1, 3), lidar_prior, visual_prior)

    both, lidar_alone, camera_alone = step([1.0, 1.0, 1.0]), step([1.0, 0.0, 1.0]), step([0.0, 1.0, 1.0])
    torch.testing.assert_close(both["pose"][0, 3:], torch.tensor([1.002, 0.0, 0.0]))  # weighed 0.8 / 0.2
    gap2 = lambda a, b: float(((a["pose"][0, 3:] - b["pose"][0, 3:]).detach() ** 2).sum())  # noqa: E731
    expected = torch.tensor([gap2(both, camera_alone), gap2(both, lidar_alone), 0.0])
    torch.testing.assert_close(both["translation_gap2"][0], expected)
    torch.testing.assert_close(lidar_alone["translation_gap2"][0, 1], expected[1])  # turned round from the other side
    absent = model.step(feats, torch.tensor([[1.0, 0.0, 1.0]]), None, torch.tensor([[1.0, 1.0, 1.0]]), torch.zeros(1, 3), lidar_prior, visual_prior)
    assert float(absent["translation_gap2"][0, 1]) == 0.0  # a missing camera cannot be kept
    model.reports_translation_gaps = False
    assert "translation_gap2" not in step([1.0, 1.0, 1.0])  # nor where no loss reads it
    with torch.no_grad():
        assert "translation_gap2" not in model.eval().step(feats, torch.ones(1, 3), None, torch.ones(1, 3), torch.zeros(1, 3), lidar_prior, visual_prior)
