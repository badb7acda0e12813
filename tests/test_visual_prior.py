"""The camera's road prior: the ground-plane solve on exact and corrupted correspondences, on real
KITTI images and on simulated drives by day and at night in the rain, and how the network takes
it (the translation where the camera is kept, a gradient that teaches the filter when not to)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from frontend.checkpoint import load_checkpoint, save_checkpoint
from frontend.data import prepare_sequence, true_relative_motions
from frontend.imu_prior import sequence_rotation_priors
from frontend.model import A2do, A2doConfig
from frontend.odometry import A2doOdometry
from frontend.train import init_weights
from frontend.visual_prior import (
    VISUAL_INLIER_SHARE, VISUAL_PRIOR_FEATURES, VISUAL_QUALITY_COLUMN, VisualPriorConfig, ground_translation, translation_shift_per_rotation_sigma,
    sequence_visual_priors, track_corners, with_failures,
)
from tests.conftest import TINY, shared_path

K = np.array([[360.0, 0.0, 310.0], [0.0, 360.0, 94.0], [0.0, 0.0, 1.0]])
DOWN_CAM = np.array([0.0, 1.0, 0.0])  # a level camera: x right, y down, z forward


def project(X_cam: np.ndarray) -> np.ndarray:
    uv = X_cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def test_the_ground_plane_solve_recovers_the_translation_and_leaves_out_points_off_the_road():
    """Road points 4-30 m ahead seen from 1.65 m, the camera turning 2 degrees and moving 1.2 m:
    the translation to a micrometre from exact pixels, with a third of the corners on a car
    (not on the road) or mistracked."""
    rng = np.random.default_rng(4)
    n = 120
    X_prev = np.c_[rng.uniform(-6, 6, n), np.full(n, 1.65), rng.uniform(4, 30, n)]  # on the road, camera frame
    R = geometry.so3_exp(np.array([0.0, np.radians(2.0), 0.0]))
    t = np.array([0.05, 0.0, 1.2])
    X_curr = (X_prev - t) @ R  # R^T (X - t) row-wise
    px_prev, px_curr = project(X_prev), project(X_curr)
    t_est, inliers, _ = ground_translation(px_prev, px_curr, R, K, DOWN_CAM, 1.65)
    np.testing.assert_allclose(t_est, t, atol=1e-6)
    assert inliers.all()
    bad = rng.choice(n, n // 3, replace=False)
    corrupted = px_curr.copy()
    corrupted[bad] += rng.uniform(3.0, 15.0, (len(bad), 2)) * rng.choice([-1, 1], (len(bad), 2))
    t_est, inliers, _ = ground_translation(px_prev, corrupted, R, K, DOWN_CAM, 1.65)
    np.testing.assert_allclose(t_est, t, atol=1e-6)
    assert not inliers[bad].any() and inliers.sum() == n - len(bad)
    # Too few corners on the road: no answer rather than a guess.
    t_none, _, _ = ground_translation(px_prev[:5], px_curr[:5], R, K, DOWN_CAM, 1.65)
    assert t_none is None


def test_a_rotation_known_to_its_sigma_brings_its_error_into_the_road_translation():
    """The same road scene: a yaw error of sigma (1 mrad here) moves the translation by about
    the road points' depth times sigma sideways (translation_shift_per_rotation_sigma's row for the
    camera's y axis, 4-30 m ahead: 19 mm), the change the solve itself shows when given the
    turned rotation (to 1 mm: that solve picks its inliers again); the rows grow in proportion
    to the sigma."""
    rng = np.random.default_rng(4)
    n = 120
    X_prev = np.c_[rng.uniform(-6, 6, n), np.full(n, 1.65), rng.uniform(4, 30, n)]
    R = geometry.so3_exp(np.array([0.0, np.radians(2.0), 0.0]))
    t = np.array([0.05, 0.0, 1.2])
    px_prev, px_curr = project(X_prev), project((X_prev - t) @ R)
    _, inliers, _ = ground_translation(px_prev, px_curr, R, K, DOWN_CAM, 1.65)
    sigma = np.full(3, 1e-3)
    rows = translation_shift_per_rotation_sigma(px_prev, px_curr, R, K, DOWN_CAM, 1.65, inliers, sigma)
    turned = ground_translation(px_prev, px_curr, R @ geometry.so3_exp(np.array([0.0, 1e-3, 0.0])), K, DOWN_CAM, 1.65)[0]
    np.testing.assert_allclose(rows[1], turned - t, atol=1e-3)
    assert 0.01 < abs(rows[1][0]) < 0.03  # sideways, metres
    np.testing.assert_allclose(translation_shift_per_rotation_sigma(px_prev, px_curr, R, K, DOWN_CAM, 1.65, inliers, 2 * sigma), 2 * rows, rtol=1e-3, atol=1e-9)


def test_the_stream_says_what_a_camera_rotation_brings_into_its_translation(kitti07):
    """KITTI 07's first two images, the road prior given the camera's rotation sigma: a positive
    definite covariance of about a centimetre (the road 5-40 m ahead, a sigma of 0.03-0.07 deg);
    given none (a gyro's rotation), zeros, and the same row."""
    from frontend.visual_prior import VisualTranslationPrior
    from frontend.visual_rotation import camera_rotation_sigma_rad

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), max_frames=2))
    rows = []
    for sigma in (None, camera_rotation_sigma_rad(seq.calibration.camera)):
        prior = VisualTranslationPrior(seq.calibration.camera, seq.calibration.T_body_cam)
        prior.step(seq[0].image, np.zeros(3))
        rows.append(prior.step(seq[1].image, np.zeros(3), sigma))
        covariance = prior.last_rotation_covariance
        if sigma is None:
            assert not covariance.any()
        else:
            assert np.linalg.eigvalsh(covariance).min() > 0
            assert 0.005 < np.sqrt(np.trace(covariance)) < 0.1
    np.testing.assert_array_equal(rows[0], rows[1])


def test_on_real_kitti_images_the_prior_finds_every_step_with_a_scale_error_from_the_road_pitch(kitti07, kitti_gt_poses):
    """KITTI 07's first ten images with the OXTS gyro, the road taken as level with the
    Velodyne frame 1.73 m above it: every step found, the forward motion (0.09-0.17 m) within
    25 % and the sideways and vertical within 2 cm. The bias (the prior 10-20 % long here) is
    the road plane's pitch against the body frame, which the prior does not estimate."""
    root = shared_path("kitti_raw_oxts", "2011_09_30_drive_0027_oxts")
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(root), gt_file=str(kitti_gt_poses / "07.txt")))
    priors = sequence_visual_priors(seq, sequence_rotation_priors(seq))
    truth = true_relative_motions(seq)[:, 3:]
    assert priors.shape == (len(seq), VISUAL_PRIOR_FEATURES)
    assert not priors[0].any()
    assert (priors[1:, VISUAL_INLIER_SHARE] > 0.3).all(), priors[1:, VISUAL_INLIER_SHARE]
    ratio = priors[1:, 0] / truth[:, 0]
    assert ((ratio > 0.9) & (ratio < 1.25)).all(), ratio
    assert np.abs(priors[1:, 1:3] - truth[:, 1:3]).max() < 0.02


@pytest.fixture(scope="module")
def day_and_night(tmp_path_factory):
    root = tmp_path_factory.mktemp("vprior")
    drives = {}
    for name in ("Town02_dynamic_clear_noon", "Town02_dynamic_rainy_night"):
        drives[name] = open_sequence(simulate(SCENARIOS[name], 10, 5, root / name, workers=2, camera_scale=0.5))
    return drives


def test_the_road_prior_holds_by_day_and_fails_at_night_in_the_rain(day_and_night):
    """By day every step is found and within 10 % of the simulator's true translation; at night
    in the rain (headlights only, blurred by rain) too few corners agree on any step, and the
    prior says so (zero translation, zero inliers) rather than guessing."""
    day = day_and_night["Town02_dynamic_clear_noon"]
    priors = sequence_visual_priors(day, sequence_rotation_priors(day))[1:]
    truth = true_relative_motions(day)[:, 3:]
    errors = np.linalg.norm(priors[:, :3] - truth, axis=1)
    assert (priors[:, VISUAL_INLIER_SHARE] > 0).all()
    assert (errors < 0.1 * np.linalg.norm(truth, axis=1)).all(), (errors, truth)
    night = day_and_night["Town02_dynamic_rainy_night"]
    priors = sequence_visual_priors(night, sequence_rotation_priors(night))[1:]
    assert (priors[:, VISUAL_INLIER_SHARE] == 0).mean() > 0.8
    assert not priors[priors[:, VISUAL_INLIER_SHARE] == 0, :3].any()
    assert priors[:, VISUAL_QUALITY_COLUMN["tracked_share"]].mean() < 0.2


def test_corners_of_the_cameras_noise_are_not_tracked_but_the_roads_are():
    """A textureless veil with the simulator's kind of noise (Gaussian, 2 grey levels) has
    corners only as strong as the noise's: none is taken. The same noise over a textured road
    still gives corners, moving with it (4 px to the right)."""
    rng = np.random.default_rng(0)
    cfg = VisualPriorConfig()
    veil = lambda: np.clip(215 + rng.normal(0, 2.0, (188, 620)), 0, 255).astype(np.uint8)  # noqa: E731
    prev, curr = track_corners(veil(), veil(), 100, cfg)
    assert len(prev) == 0
    # Without the floor, corners of the noise are found and "track" to nearly where they were.
    prev, curr = track_corners(veil(), veil(), 100, dataclasses.replace(cfg, min_corner_eigenvalue=0.0))
    assert len(prev) > 20
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (188, 624)), (0, 0), 2.0)
    noisy = lambda x: np.clip(x + rng.normal(0, 2.0, x.shape), 0, 255).astype(np.uint8)  # noqa: E731
    image_prev, image_curr = noisy(texture[:, 4:]), noisy(texture[:, :620])  # the texture 4 px further right
    prev, curr = track_corners(image_prev, image_curr, 100, cfg)
    assert len(prev) > 50
    np.testing.assert_allclose(np.median(curr - prev, axis=0), [4.0, 0.0], atol=0.2)


@pytest.fixture(scope="module")
def dense_fog(tmp_path_factory):
    name = "Town05_static_dense_fog_s2"  # the held-out town's static drive in fog of beta 0.15 per m
    return open_sequence(simulate(SCENARIOS[name], 8, 5, tmp_path_factory.mktemp("fog") / name, workers=2, camera_scale=0.5))


def test_in_dense_fog_the_road_prior_fails_instead_of_reading_the_veil_as_standing_still(dense_fog):
    """Fog of about 20 m visibility: the road's texture is gone, and with corners of any strength
    the solve agrees on a near-zero translation (the car drives 0.5 m a step); with the floor on
    corner strength it fails on every step and says so (zero inliers), which the shipped VIO
    reads as a missing camera."""
    rot = sequence_rotation_priors(dense_fog)
    truth = true_relative_motions(dense_fog)[:, 3:]
    floorless = sequence_visual_priors(dense_fog, rot, VisualPriorConfig(min_corner_eigenvalue=0.0))[1:]
    found = floorless[:, VISUAL_INLIER_SHARE] > 0
    assert found.mean() > 0.8
    assert np.median(floorless[found, 0] / truth[found, 0]) < 0.6, (floorless[:, 0], truth[:, 0])
    priors = sequence_visual_priors(dense_fog, rot)[1:]
    assert (priors[:, VISUAL_INLIER_SHARE] == 0).all()
    assert not priors[:, :3].any()


def test_the_corner_floor_is_the_models_in_training_and_inference_and_older_models_load_without_it(dense_fog, tmp_path):
    """The floor is a model setting: training's cached priors and streaming inference both take
    the model's, and a checkpoint saved before the setting existed loads with no floor (0.0), as
    its priors were computed."""
    floored = A2doConfig.compact(**TINY, variant="vio", visual_prior=True, ablation="base")
    floorless = dataclasses.replace(floored, visual_prior_min_corner_eigenvalue=0.0)
    inliers = {}
    for cfg in (floored, floorless):
        data = prepare_sequence(dense_fog, "fog", cfg, tmp_path / "cache")
        inliers[cfg.visual_prior_min_corner_eigenvalue] = data["visual_prior"][1:, VISUAL_INLIER_SHARE]
    assert (inliers[3e-4] == 0).all() and (inliers[0.0] > 0).float().mean() > 0.8
    assert len(list((tmp_path / "cache").glob("*-vprior-*.pt"))) == 2  # cached apart
    path = tmp_path / "vio.pt"
    save_checkpoint(path, A2do(floored))
    odometry = A2doOdometry.from_checkpoint(path, camera=dense_fog.calibration.camera, T_body_cam=dense_fog.calibration.T_body_cam)
    assert odometry.visual_prior.cfg.min_corner_eigenvalue == 3e-4
    blob = torch.load(path, weights_only=False)
    del blob["config"]["visual_prior_min_corner_eigenvalue"]
    torch.save(blob, path)
    model, _ = load_checkpoint(path)
    assert model.config.visual_prior_min_corner_eigenvalue == 0.0
    with pytest.raises(ValueError, match="0.0003"):
        dataclasses.replace(floored, visual_prior_min_corner_eigenvalue="3e-4")  # YAML 1.1 reads 3e-4 as a string


def _window(cfg: A2doConfig, B: int = 2, T: int = 3) -> dict:
    torch.manual_seed(0)
    return dict(
        vertex=torch.zeros(B, T, 6, *cfg.lidar_hw), normal=torch.zeros(B, T, 6, *cfg.lidar_hw), rgb=torch.rand(B, T, 6, *cfg.rgb_hw),
        imu=torch.randn(B, T, 2, cfg.imu_samples, 6), present=torch.ones(B, T, 3), rot_prior=torch.zeros(B, T, 3),
    )


def test_the_vio_takes_the_road_translation_where_it_keeps_the_camera_and_its_own_where_not():
    cfg = A2doConfig.compact(**TINY, variant="vio", visual_prior=True)
    model = A2do(cfg).eval()
    x = _window(cfg)
    prior = torch.zeros(2, 3, VISUAL_PRIOR_FEATURES)
    prior[..., 0] = 1.1
    prior[..., VISUAL_INLIER_SHARE] = 0.7
    out = model(**x, visual_prior=prior)
    assert (out["keep"][..., 1] == 1).all()
    torch.testing.assert_close(out["pose"][..., 3:], prior[..., :3])
    x["present"][:, 1, 1] = 0.0  # the second step has no image
    out = model(**x, visual_prior=prior)
    assert not torch.allclose(out["pose"][:, 1, 3:], prior[:, 1, :3])
    torch.testing.assert_close(out["pose"][:, 0, 3:], prior[:, 0, :3])
    with pytest.raises(ValueError, match="visual_prior"):
        model(**x)


def test_the_loss_teaches_the_filter_to_drop_the_camera_where_its_prior_failed():
    """Straight through the hard decision: a kept camera whose prior is far off (0 m where the car
    moved 1 m and the network's own says 1 m) gets its keep logit lowered by gradient descent; a
    dropped camera whose prior would have been right gets it raised."""
    cfg = A2doConfig.compact(**TINY, variant="vio", visual_prior=True)
    model = A2do(cfg).train()
    x = _window(cfg, B=1, T=1)
    truth = torch.tensor([1.0, 0.0, 0.0])
    captured = {}
    model.temporal.head.register_forward_hook(lambda module, args, out: captured.__setitem__("logits", out) or out.retain_grad())
    grads = {}
    for case, t_prior, t_network, keep_bias in (("kept, failed", 0.0, 1.0, 6.0), ("dropped, right", 1.0, 0.0, -6.0)):
        with torch.no_grad():
            model.pose_head.bias[3] = t_network  # the translation head's own (its weights are zero)
            model.temporal.head[-1].bias[1] = keep_bias
        prior = torch.zeros(1, 1, VISUAL_PRIOR_FEATURES)
        prior[..., 0] = t_prior
        torch.manual_seed(1)
        out = model(**x, visual_prior=prior)
        assert out["keep"][0, 0, 1] == (1.0 if keep_bias > 0 else 0.0)
        ((out["pose"][0, 0, 3:] - truth) ** 2).sum().backward()
        grads[case] = captured["logits"].grad[0, 1]  # (2,) [drop, keep] of the camera
        model.zero_grad()
    assert grads["kept, failed"][1] > 0 > grads["kept, failed"][0]  # descent lowers keep
    assert grads["dropped, right"][1] < 0 < grads["dropped, right"][0]  # descent raises keep


def test_training_turns_a_share_of_the_road_priors_into_failed_ones_that_look_like_real_failures():
    torch.manual_seed(0)
    prior = torch.rand(4, 500, VISUAL_PRIOR_FEATURES) + 0.1
    out = with_failures(prior, 0.3)
    failed = (out[..., VISUAL_INLIER_SHARE] == 0)
    assert 0.25 < failed.float().mean() < 0.35
    tracked = VISUAL_QUALITY_COLUMN["tracked_share"]
    others = [c for c in range(VISUAL_PRIOR_FEATURES) if c != tracked]
    assert not out[failed][:, others].any()  # as the solve returns a failure: no translation, no inliers
    torch.testing.assert_close(out[failed][:, tracked], prior[failed][:, tracked])
    torch.testing.assert_close(out[~failed], prior[~failed])
    assert torch.equal(with_failures(prior, 0.0), prior)


def test_a_vio_fine_tuned_with_the_road_prior_starts_from_a_model_without_it():
    old = A2do(A2doConfig.compact(**TINY, variant="lvio", translation_prior=True))
    new = A2do(A2doConfig.compact(**TINY, variant="vio", visual_prior=True))
    init_weights(new, old)
    torch.testing.assert_close(new.rgb_encoder.stem[0].weight, old.rgb_encoder.stem[0].weight)
    assert not new.visual_prior_proj.weight.any()
    # From a calibrated VIO (its camera prior's sigma head, refitted at calibration): the rest carries over.
    calibrated = A2do(A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_sigma=True))
    init_weights(new, calibrated)
    torch.testing.assert_close(new.visual_prior_proj.weight, calibrated.visual_prior_proj.weight)


def test_odometry_of_a_road_prior_model_needs_the_camera_calibration(day_and_night):
    seq = day_and_night["Town02_dynamic_clear_noon"]
    model = A2do(A2doConfig.compact(**TINY, variant="vio", visual_prior=True, ablation="base"))
    odometry = A2doOdometry(model, context_steps=3)
    with pytest.raises(ValueError, match="T_body_cam"):
        odometry.step(seq[0])
    odometry.use_calibration(seq.calibration)
    odometry.step(seq[0])
    motion = odometry.step(seq[1])
    expected = sequence_visual_priors(seq, sequence_rotation_priors(seq))[1, :3]
    np.testing.assert_allclose(motion.T_prev_curr[:3, 3], expected, atol=1e-5)
    assert motion.diagnostics["visual_prior"]["inlier_share"] > 0


def _with_and_without(switch: str) -> tuple[A2do, A2do]:
    """A tiny VIO with the camera prior's sigma and an inference `switch` on, and the same weights with it off."""
    model = A2do(A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_sigma=True, **{switch: True}))
    plain = A2do(dataclasses.replace(model.config, **{switch: False}))
    plain.load_state_dict(model.state_dict())
    return model, plain


def _third_motion(m: A2do, seq, keep_bias: float, prior_sigma_m: float, own_sigma_m: float | None = None, context_steps: int = 3):
    """The third motion of `seq` with the filter's keep bias and the sigmas (the prior's, the network's own) set."""
    with torch.no_grad():
        m.temporal.head[-1].bias[1] = keep_bias
        m.visual_prior_sigma_head.weight.zero_()
        m.visual_prior_sigma_head.bias.fill_(np.log(prior_sigma_m))
        if own_sigma_m is not None:
            m.logvar_head.bias.fill_(np.log(own_sigma_m**2))
    odometry = A2doOdometry(m, covariance_scale=[1, 1, 1, 2, 2, 2], own_translation_scale=[3, 3, 3], context_steps=context_steps)
    odometry.use_calibration(seq.calibration)
    return [odometry.step(seq[i]) for i in range(3)][2]


def test_the_rescue_takes_a_dropped_cameras_translation_where_its_sigma_is_the_smaller_and_never_overrides_a_kept_one(day_and_night):
    """visual_prior_rescue: the temporal filter drops the camera (its keep logit far below drop),
    yet the road's translation is taken, with its sigma, while its calibrated sigma is below the
    network's; with the prior's sigma above the network's, the network's own translation stays,
    with the own-translation scale. Where the filter keeps the camera, its translation is taken
    however large its sigma."""
    with pytest.raises(ValueError, match="visual_prior_sigma=true"):
        A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_rescue=True)
    seq = day_and_night["Town02_dynamic_clear_noon"]
    model, plain = _with_and_without("visual_prior_rescue")
    expected = sequence_visual_priors(seq, sequence_rotation_priors(seq))[2, :3]
    third_motion = lambda m, keep_bias, prior_sigma_m: _third_motion(m, seq, keep_bias, prior_sigma_m)  # noqa: E731

    rescued, own, filtered = third_motion(model, -50.0, 0.01), third_motion(model, -50.0, 10.0), third_motion(plain, -50.0, 0.01)
    assert not rescued.diagnostics["keep"]["visual"] and rescued.diagnostics["prior_taken"] and rescued.diagnostics["camera_rescued"]
    np.testing.assert_allclose(rescued.T_prev_curr[:3, 3], expected, atol=1e-5)
    np.testing.assert_allclose(np.diag(rescued.covariance)[3:], 2 * 0.01**2, rtol=1e-4)
    assert not own.diagnostics["prior_taken"] and not filtered.diagnostics["prior_taken"]
    np.testing.assert_allclose(own.T_prev_curr, filtered.T_prev_curr, atol=1e-6)  # what the filter chose: the network's own
    assert np.abs(own.T_prev_curr[:3, 3] - expected).max() > 1e-3
    np.testing.assert_allclose(np.diag(own.covariance), np.diag(filtered.covariance), rtol=1e-6)
    kept = third_motion(model, 50.0, 10.0)
    assert kept.diagnostics["keep"]["visual"] and kept.diagnostics["prior_taken"] and not kept.diagnostics["camera_rescued"]
    np.testing.assert_allclose(kept.T_prev_curr[:3, 3], expected, atol=1e-5)


def test_the_veto_drops_a_kept_camera_where_the_step_without_it_has_the_smaller_sigma(day_and_night):
    """visual_prior_veto: the temporal filter keeps the camera, but where the road prior's
    calibrated sigma is above that of the same step decoded without the camera, that step is
    taken: the same motion and covariance (with the own-translation scale) as where the filter
    itself drops the camera. With a small prior sigma the road's translation stays."""
    with pytest.raises(ValueError, match="visual_prior_sigma=true"):
        A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_veto=True)
    seq = day_and_night["Town02_dynamic_clear_noon"]
    model, plain = _with_and_without("visual_prior_veto")
    expected = sequence_visual_priors(seq, sequence_rotation_priors(seq))[2, :3]
    # The network's own sigma about 5 cm; one step of context, so that the veto's step and the
    # filter's drop start from the same state.
    third_motion = lambda m, keep_bias, prior_sigma_m: _third_motion(m, seq, keep_bias, prior_sigma_m, own_sigma_m=0.05, context_steps=1)  # noqa: E731

    vetoed, dropped = third_motion(model, 50.0, 10.0), third_motion(plain, -50.0, 10.0)
    assert vetoed.diagnostics["keep_prob"]["visual"] > 0.99  # the filter kept it
    assert vetoed.diagnostics["camera_vetoed"] and not vetoed.diagnostics["keep"]["visual"] and not vetoed.diagnostics["prior_taken"]
    np.testing.assert_allclose(vetoed.T_prev_curr, dropped.T_prev_curr, atol=1e-6)
    np.testing.assert_allclose(np.diag(vetoed.covariance), np.diag(dropped.covariance), rtol=1e-6)
    assert np.abs(vetoed.T_prev_curr[:3, 3] - expected).max() > 1e-3
    trusted = third_motion(model, 50.0, 0.01)
    assert not trusted.diagnostics["camera_vetoed"] and trusted.diagnostics["keep"]["visual"] and trusted.diagnostics["prior_taken"]
    np.testing.assert_allclose(trusted.T_prev_curr[:3, 3], expected, atol=1e-5)
    np.testing.assert_allclose(np.diag(trusted.covariance)[3:], 2 * 0.01**2, rtol=1e-4)


def test_a_failed_road_solve_counts_as_a_missing_camera_where_asked(day_and_night):
    """drop_failed_visual_prior: with a filter that keeps the camera on every step, a step of the
    rainy night whose road solve failed has no camera (not present, not kept, the network's own
    translation, not the failed solve's zero); by day, where every solve holds, nothing changes."""
    with pytest.raises(ValueError, match="visual_prior=true"):
        A2doConfig.compact(**TINY, variant="vio", drop_failed_visual_prior=True)
    model = A2do(A2doConfig.compact(**TINY, variant="vio", visual_prior=True, drop_failed_visual_prior=True))
    plain = A2do(dataclasses.replace(model.config, drop_failed_visual_prior=False))
    with torch.no_grad():
        model.temporal.head[-1].bias[1] = 50.0
        model.pose_head.bias[3:] = torch.tensor([0.5, 0.0, 0.0])  # the network's own translation: 0.5 m forward
    plain.load_state_dict(model.state_dict())

    def motions(m: A2do, seq):
        odometry = A2doOdometry(m, context_steps=3)
        odometry.use_calibration(seq.calibration)
        return [odometry.step(frame) for frame in seq.frames][1:]

    night = day_and_night["Town02_dynamic_rainy_night"]
    failed = sequence_visual_priors(night, sequence_rotation_priors(night))[1:, VISUAL_INLIER_SHARE] == 0
    gated, kept = motions(model, night), motions(plain, night)
    assert failed.any()
    for k in np.flatnonzero(failed):
        g = gated[k].diagnostics
        assert not g["present"]["visual"] and not g["keep"]["visual"] and not g["prior_taken"]
        assert kept[k].diagnostics["prior_taken"] and not kept[k].T_prev_curr[:3, 3].any()  # the failed solve's zero
        np.testing.assert_allclose(gated[k].T_prev_curr[:3, 3], [0.5, 0.0, 0.0], atol=1e-6)
    day = day_and_night["Town02_dynamic_clear_noon"]
    for g, p in zip(motions(model, day), motions(plain, day)):
        assert g.diagnostics["prior_taken"] and g.diagnostics["present"]["visual"]
        np.testing.assert_allclose(g.T_prev_curr, p.T_prev_curr, atol=1e-9)


def test_the_shipped_vio_keeps_its_camera_by_day_and_drops_it_at_night_in_the_rain_and_in_dense_fog(day_and_night, dense_fog):
    """The shipped VIO on drives it was not trained on (another seed): by day the camera is kept
    on every step and its translation is the road prior's; at night in the rain, where the prior
    fails, the temporal filter drops the camera on most steps; in dense fog its road prior (with
    the corner floor) fails and the camera counts as missing on every step, the translation
    being the network's own. It has its rescue and counts a failed road solve as a missing camera."""
    from frontend.checkpoint import SHIPPED_MODEL

    path = SHIPPED_MODEL.parent / "a2do_compact_vio.pt"
    config = A2doOdometry.from_checkpoint(path).model.config
    assert config.uses_visual_prior and config.visual_prior_rescue and config.drop_failed_visual_prior
    assert config.visual_prior_min_corner_eigenvalue == pytest.approx(3e-4) and config.bridge_failed_visual_prior_steps == 20
    kept = {}
    for name, seq in {**day_and_night, "dense_fog": dense_fog}.items():
        odometry = A2doOdometry.from_checkpoint(path, camera=seq.calibration.camera, T_body_cam=seq.calibration.T_body_cam, T_body_imu=seq.calibration.T_body_imu)
        motions = [m for m in (odometry.step(frame) for frame in seq.frames) if m is not None]
        kept[name] = np.array([m.diagnostics["keep"]["visual"] for m in motions])
        if name.endswith("clear_noon"):
            for m in motions:
                np.testing.assert_allclose(m.T_prev_curr[:3, 3], m.diagnostics["visual_prior"]["t_m"], atol=1e-6)
    assert kept["Town02_dynamic_clear_noon"].all()
    assert kept["Town02_dynamic_rainy_night"].mean() < 0.2, kept
    assert not kept["dense_fog"].any(), kept
    assert min(np.linalg.norm(m.T_prev_curr[:3, 3]) for m in motions) > 0.1  # dense fog (the last drive): not the failed solve's zero


def test_the_training_night_suite_is_dark_without_rain_and_keeps_out_of_the_held_out_town():
    from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, SUITES

    names = SUITES["training-night"]
    assert len(names) == 24 and all(n.endswith("clear_night") for n in names[:12])  # rendered first: their seeds stay put
    for name in names:
        scenario = SCENARIOS[name]
        assert scenario.town != HELD_OUT_TOWN
        start, midway = scenario.timeline(15.0).at(0.5), scenario.timeline(15.0).at(8.0)
        assert start.night == (1.0 if name.endswith("clear_night") else 0.6)
        assert start.rain == start.fog_beta_per_m == 0.0 and midway.glare > 0  # oncoming headlights midway


def test_the_dense_fog_suites_train_outside_the_held_out_town_and_test_inside_it():
    """Training: visibility about 60 m, then midway a bank of about 20 m (beta 0.15 per m), where
    the road prior fails (docs/frontend.md, "The VIO in dense fog"). Held out: the held-out town's static
    drive in constant fog of beta 0.1, 0.15 and 0.25."""
    from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, SUITES

    names = SUITES["training-dense-fog"]
    assert len(names) == 12 and len({SCENARIOS[n].town for n in names}) == 6
    for name in names:
        timeline = SCENARIOS[name].timeline(15.0)
        assert SCENARIOS[name].town != HELD_OUT_TOWN
        assert timeline.at(0.5).fog_beta_per_m == pytest.approx(0.05) and timeline.at(8.0).fog_beta_per_m == pytest.approx(0.15)
        assert timeline.at(8.0).night == timeline.at(8.0).rain == 0.0
    held_out = SUITES["dense-fog"]
    assert [SCENARIOS[n].timeline(15.0).at(t).fog_beta_per_m for n in held_out for t in (0.5, 8.0)] == [0.1, 0.1, 0.15, 0.15, 0.25, 0.25]
    assert all(SCENARIOS[n].town == HELD_OUT_TOWN for n in held_out)


def test_failed_road_solves_between_good_ones_are_bridged_by_the_last_camera_step(day_and_night, monkeypatch):
    """With the bridge on (2 steps): a road solve that fails after a good one takes the good
    step's translation again, with its variance grown by (n * a * dt^2)^2 for the n-th bridged
    step; past the limit, and on the first step after a failure without a camera step to hold,
    the network's own translation is taken."""
    seq = day_and_night["Town02_dynamic_clear_noon"]
    with pytest.raises(ValueError, match="drop_failed_visual_prior"):
        A2doConfig.compact(**TINY, variant="vio", visual_prior=True, visual_prior_sigma=True, bridge_failed_visual_prior_steps=2)
    cfg = A2doConfig.compact(
        **TINY, variant="vio", ablation="base", visual_prior=True, visual_prior_sigma=True, drop_failed_visual_prior=True, bridge_failed_visual_prior_steps=2,
    )
    model = A2do(cfg)
    with torch.no_grad():
        model.visual_prior_sigma_head.weight.zero_()
        model.visual_prior_sigma_head.bias.fill_(float(np.log(0.05)))
    odometry = A2doOdometry(model, context_steps=3)
    odometry.use_calibration(seq.calibration)
    solve = odometry.visual_prior.step
    failing = {3, 4, 5}
    frame_index = {"i": 0}

    def step(image, rotvec, rotation_sigma_rad_cam=None):
        out = solve(image, rotvec, rotation_sigma_rad_cam)
        return np.zeros_like(out) if frame_index["i"] in failing else out

    monkeypatch.setattr(odometry.visual_prior, "step", step)
    motions = []
    for i in range(7):
        frame_index["i"] = i
        motions.append(odometry.step(seq[i]))
    good = motions[2]
    assert not good.diagnostics["camera_bridged"] and good.diagnostics["keep"]["visual"]
    dt_s = 0.1
    for n, m in ((1, motions[3]), (2, motions[4])):
        assert m.diagnostics["camera_bridged"] and m.diagnostics["prior_taken"]
        np.testing.assert_allclose(m.T_prev_curr[:3, 3], good.T_prev_curr[:3, 3], atol=1e-9)
        grown = np.diag(good.covariance)[3:] + (n * cfg.bridge_accel_m_s2 * dt_s**2) ** 2 * odometry.factor_inflation[3:]
        np.testing.assert_allclose(np.diag(m.covariance)[3:], grown, rtol=1e-6)
    assert not motions[5].diagnostics["camera_bridged"] and not motions[5].diagnostics["prior_taken"]  # past the limit
    assert not np.allclose(motions[5].T_prev_curr[:3, 3], good.T_prev_curr[:3, 3])
    assert motions[6].diagnostics["keep"]["visual"] and not motions[6].diagnostics["camera_bridged"]  # the camera back


def test_where_the_body_is_the_camera_the_shipped_vio_runs_in_a_cars_frame_and_gives_the_same_motion(day_and_night):
    """The drive by day without its LiDAR, once with the LiDAR's frame as the body and once with
    the camera's (x right, y down, z forward; the IMU's extrinsic into it). The simulator's camera
    is mounted level, so the camera body's motions, turned into the LiDAR's frame, are the LiDAR
    body's (to 1 mm); levelled by gravity instead they are within 4 cm of the truth on every step,
    as the LiDAR body's are, and as close on the whole (0.6-2.6 cm against 0.7-3.1 cm on one
    machine; 0.6-3.5 cm, mean 1.73, against 1.1-2.9 cm, mean 1.74, on another, whose renders
    differ). Run in the camera's own axes, the network read forward as sideways and was 1.0 m off
    on every 0.7 m step."""
    from frontend.checkpoint import SHIPPED_VIO_MODEL

    seq = day_and_night["Town02_dynamic_clear_noon"]
    cal = seq.calibration
    T_cam_body = geometry.inverse(cal.T_body_cam)
    lidar_body = A2doOdometry.from_checkpoint(SHIPPED_VIO_MODEL, camera=cal.camera, T_body_cam=cal.T_body_cam, T_body_imu=cal.T_body_imu)
    camera = dict(camera=cal.camera, T_body_cam=np.eye(4), T_body_imu=T_cam_body @ cal.T_body_imu)
    level, levelled = (A2doOdometry.from_checkpoint(SHIPPED_VIO_MODEL, level_camera_by_gravity=g, **camera) for g in (False, True))
    assert level.camera_body and levelled.camera_body and not lidar_body.camera_body
    gt = seq.ground_truth.poses_T_world_body
    errors_levelled_m, errors_lidar_body_m = [], []
    for i, frame in enumerate(seq.frames):
        frame = dataclasses.replace(frame, points=None)
        m_lidar, m_level, m_levelled = lidar_body.step(frame), level.step(frame), levelled.step(frame)
        if i == 0:
            assert m_lidar is None and m_level is None and m_levelled is None
            continue
        true = geometry.inverse(gt[i - 1]) @ gt[i]
        turned, turned_levelled = (cal.T_body_cam @ m.T_prev_curr @ T_cam_body for m in (m_level, m_levelled))  # into the LiDAR's frame
        np.testing.assert_allclose(turned, m_lidar.T_prev_curr, atol=1e-3)
        errors_levelled_m.append(np.linalg.norm(turned_levelled[:3, 3] - true[:3, 3]))
        errors_lidar_body_m.append(np.linalg.norm(m_lidar.T_prev_curr[:3, 3] - true[:3, 3]))
        assert m_level.diagnostics["prior_taken"] and m_levelled.diagnostics["prior_taken"]
        # The covariance turned with it: forward is the camera's z, left its -x, up its -y.
        np.testing.assert_allclose(np.diag(m_level.covariance)[[2, 0, 1, 5, 3, 4]], np.diag(m_lidar.covariance), rtol=1e-3)
    assert len(errors_levelled_m) == len(seq) - 1
    assert max(errors_levelled_m) < 0.04 and max(errors_lidar_body_m) < 0.04
    assert np.mean(errors_levelled_m) < 1.25 * np.mean(errors_lidar_body_m)
