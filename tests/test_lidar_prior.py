"""The LiDAR translation prior: the projective point-to-plane solve on real KITTI scans and on a
foggy simulated drive, the clutter filter, and how the network uses the prior (a correction on
top, dropped with the LiDAR, added to a checkpoint without it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.geometry import so3_exp, so3_log
from a2do_slam.simulation.conditions import Conditions
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.types import LidarModel
from frontend.checkpoint import save_checkpoint
from frontend.data import prepare_sequence, true_relative_motions
from frontend.imu_prior import sequence_rotation_priors
from frontend import lidar_prior as lidar_prior_module
from frontend.lidar_prior import (
    INLIER_SHARE, PRIOR_WIDTH, QUALITY_COLUMN, QUALITY_NAMES, LidarPriorConfig, LidarTranslationPrior, alignment_inputs, beyond_min_range,
    prior_projection, rotation_from_scans, scan_images, sequence_lidar_priors, start_ages, surface_mask, translation_prior,
)
from frontend.model import A2do, A2doConfig
from frontend.odometry import A2doOdometry
from frontend.projection import ProjectionConfig, normals_from_vertex, spherical_projection
from tests.conftest import TINY



@pytest.fixture(scope="module")
def foggy_drive(tmp_path_factory):
    path = simulate(SCENARIOS["Town02_static_foggy_noon"], 12, 3, tmp_path_factory.mktemp("fog") / "drive", workers=2)
    return open_sequence(path)


def test_the_prior_recovers_the_translation_of_real_kitti_scans(kitti07, oxts07, kitti_gt_poses):
    """KITTI 07's first ten scans with the OXTS gyro: every step's translation (0.09-0.17 m)
    within 2 cm of the ground truth."""
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(oxts07), gt_file=str(kitti_gt_poses / "07.txt")))
    priors = sequence_lidar_priors(seq, sequence_rotation_priors(seq))
    truth = true_relative_motions(seq)[:, 3:]
    assert priors.shape == (len(seq), 3 + len(QUALITY_NAMES))
    assert not priors[0].any()  # no motion into the first frame
    errors_m = np.linalg.norm(priors[1:, :3] - truth, axis=1)
    assert errors_m.max() < 0.02, errors_m
    assert np.linalg.norm(truth, axis=1).min() > 0.08  # the motion is not trivially small
    inlier_share = priors[1:, INLIER_SHARE]
    assert (inlier_share > 0.3).all(), inlier_share


def test_without_a_gyro_the_scans_give_the_rotation_of_real_kitti_steps(kitti07, kitti_gt_poses):
    """KITTI 07's first ten scans without the OXTS (a curve, 0.37-1.15 deg a step): each step's
    rotation from the scans alone (six degrees of freedom, from the previous step's motion)
    within 0.05 deg of the ground truth (0.005-0.023 measured; the OXTS gyro's 0.002-0.020), and
    the translation solved with it within 2 cm as with the gyro (4-7 mm)."""
    from a2do_slam import geometry

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), gt_file=str(kitti_gt_poses / "07.txt")))
    assert seq.imu is None
    truth = true_relative_motions(seq)  # (N - 1, 6) rotation vector, translation of each step
    prior = LidarTranslationPrior(seq.calibration.lidar)
    row, rotvec = prior.step_without_gyro(seq[0].points)
    assert rotvec is None and not row[:3].any()  # nothing to align the first scan with
    rotation_errors_deg, translation_errors_m = [], []
    for i in range(1, len(seq)):
        row, rotvec = prior.step_without_gyro(seq[i].points)
        R_error = geometry.so3_exp(truth[i - 1, :3]).T @ geometry.so3_exp(rotvec)
        rotation_errors_deg.append(np.degrees(np.linalg.norm(geometry.so3_log(R_error))))
        translation_errors_m.append(np.linalg.norm(row[:3] - truth[i - 1, 3:]))
    assert np.degrees(np.linalg.norm(truth[:, :3], axis=1)).min() > 0.3  # the steps turn
    assert max(rotation_errors_deg) < 0.05, rotation_errors_deg
    assert max(translation_errors_m) < 0.02, translation_errors_m


def test_a_step_without_a_gyro_builds_the_alignments_inputs_once_for_both_solves(kitti07, monkeypatch):
    """The rotation's and the translation's solves of a step without gyro samples read one
    alignment_inputs, and give the bits they give each building its own."""
    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt")))
    prior = LidarTranslationPrior(seq.calibration.lidar)
    prior.step_without_gyro(seq[0].points)
    previous, current = prior._prev, scan_images(seq[1].points, prior.proj, prior.cfg)
    built = []
    monkeypatch.setattr(lidar_prior_module, "alignment_inputs", lambda *args: built.append(1) or alignment_inputs(*args))
    row, rotvec = prior.step_without_gyro(seq[1].points)
    assert len(built) == 1
    # Each solve on its own, as before the inputs were shared.
    R = rotation_from_scans(previous[0][None], previous[1][None], current[0][None], torch.eye(3)[None], torch.zeros(1, 3), prior.proj, prior.cfg)
    np.testing.assert_array_equal(rotvec, so3_log(R[0].double().numpy()))
    R_step = torch.from_numpy(so3_exp(rotvec))[None].float()  # the rotation as the step hands it on
    t, quality = translation_prior(previous[0][None], previous[1][None], current[0][None], R_step, torch.zeros(1, 3), prior.proj, prior.cfg)
    assert len(built) == 3
    np.testing.assert_array_equal(row[: 3 + quality.shape[1]], torch.cat([t[0], quality[0]]).numpy())


def test_without_a_gyro_a_sweep_with_point_times_is_deskewed_by_the_previous_steps_motion(foggy_drive):
    """The scan a step without gyro samples aligns is its sweep moved to the stamp by the previous
    step's motion (a2do_slam.deskew); without point times, or before there is a motion, as measured."""
    from a2do_slam import geometry
    from a2do_slam.deskew import motion_compensate

    frames = [foggy_drive[i] for i in range(4)]
    assert frames[2].point_times_s is not None and np.ptp(frames[2].point_times_s) > 0.09  # a 0.1 s sweep
    dt_s = [0.0] + [(b.stamp_ns - a.stamp_ns) * 1e-9 for a, b in zip(frames, frames[1:])]
    timed, plain, by_hand = (LidarTranslationPrior(foggy_drive.calibration.lidar) for _ in range(3))
    for i, frame in enumerate(frames[:3]):
        row, rotvec = timed.step_without_gyro(frame.points, frame.point_times_s, dt_s[i])
        row_plain, rotvec_plain = plain.step_without_gyro(frame.points)
        if i < 2:  # no motion to deskew by yet: the sweep as measured
            np.testing.assert_array_equal(row, row_plain)
            by_hand.step_without_gyro(frame.points)
            T_prev_curr = geometry.make_pose(geometry.so3_exp(rotvec if rotvec is not None else np.zeros(3)), row[:3].astype(np.float64))
    deskewed = np.concatenate([motion_compensate(frames[2].points[:, :3], frames[2].point_times_s, T_prev_curr, dt_s[2]), frames[2].points[:, 3:]], axis=1)
    row_by_hand, rotvec_by_hand = by_hand.step_without_gyro(deskewed.astype(frames[2].points.dtype))
    np.testing.assert_allclose(row, row_by_hand, atol=1e-6)
    np.testing.assert_allclose(rotvec, rotvec_by_hand, atol=1e-9)
    assert not np.allclose(row[:3], row_plain[:3], atol=1e-6)  # the shear moves the solution


def test_in_fog_the_full_resolution_prior_holds_where_the_coarse_image_fails(foggy_drive):
    """Fog backscatter returns at a few metres. In the network's 32x256 image, where the nearest of
    several returns wins, it hides most surfaces; in one pixel per return it stays isolated
    and the clutter filter removes it."""
    seq = foggy_drive
    rot = sequence_rotation_priors(seq)
    truth = true_relative_motions(seq)[:, 3:]
    fine = sequence_lidar_priors(seq, rot)[1:, :3]
    fine_err = np.linalg.norm(fine - truth, axis=1)
    coarse_proj = ProjectionConfig(height=32, width=256)
    coarse_err = []
    from a2do_slam import geometry

    images = []
    for frame in seq.frames:
        v, m = spherical_projection(frame.points, coarse_proj)
        images.append((torch.from_numpy(v.transpose(2, 0, 1).copy()), torch.from_numpy(normals_from_vertex(v, m).transpose(2, 0, 1).copy())))
    for i in range(1, len(seq)):
        R = torch.from_numpy(geometry.so3_exp(rot[i].astype(np.float64)))[None].float()
        t, _ = translation_prior(images[i - 1][0][None], images[i - 1][1][None], images[i][0][None], R, proj=coarse_proj)
        coarse_err.append(float(np.linalg.norm(t[0].numpy() - truth[i - 1])))
    assert np.median(fine_err) < 0.03, fine_err
    assert np.median(coarse_err) > 3 * np.median(fine_err), (coarse_err, fine_err)


@pytest.fixture(scope="module")
def scans_by_condition(tmp_path_factory):
    """The LiDAR priors of three frames of the held-out town's static drive: clear, behind a
    cover blocking 90 degrees (blockage 0.75) and in fog of beta 0.15 (visibility about 20 m)."""
    out = {}
    for name in ("Town05_static_clear_noon", "Town05_static_lidar_blockage_s3", "Town05_static_dense_fog_s2"):
        seq = open_sequence(simulate(SCENARIOS[name], 3, 5, tmp_path_factory.mktemp(name) / "drive", workers=2, camera=False))
        out[name.split("_", 2)[2]] = torch.from_numpy(sequence_lidar_priors(seq, sequence_rotation_priors(seq))[1:])
    return out


def test_the_scans_extent_tells_a_blocked_cover_from_fog(scans_by_condition):
    """Both leave fewer surface points; the cover takes whole columns (the seen share falls by
    its 90 of 360 degrees) and fog the far returns (the surfaces' reach falls). The "extent" sigma
    features' surface share per column seen is the clear drive's behind the cover."""
    from frontend.prior_sigma import sigma_features

    column = {name: 3 + i for i, name in enumerate(QUALITY_NAMES)}
    clear, blocked, fog = (scans_by_condition[k] for k in ("clear_noon", "lidar_blockage_s3", "dense_fog_s2"))
    mean = lambda p, name: float(p[:, column[name]].mean())  # noqa: E731
    assert mean(clear, "seen_share") > 0.99 and mean(fog, "seen_share") > 0.99
    assert mean(blocked, "seen_share") == pytest.approx(0.75, abs=0.02)
    assert mean(blocked, "valid_share") < 0.85 * mean(clear, "valid_share") and mean(fog, "valid_share") < 0.4 * mean(clear, "valid_share")
    assert mean(fog, "reach_m") < 0.6 * mean(clear, "reach_m") and mean(blocked, "reach_m") > 0.85 * mean(clear, "reach_m")
    valid_per_seen = lambda p: float(sigma_features(p.double(), "extent")[:, 5].exp().mean())  # noqa: E731
    assert valid_per_seen(blocked) == pytest.approx(valid_per_seen(clear), rel=0.05)
    assert float(sigma_features(blocked.double())[:, 5].exp().mean()) < 0.85 * valid_per_seen(clear)  # "alignment": the share of all


def test_the_reach_quantile_is_torchs():
    from frontend.lidar_prior import _quantile

    g = torch.Generator().manual_seed(0)
    for n in (1, 2, 10, 1001, 54321):
        x = torch.rand(n, generator=g) * 30.0
        assert torch.equal(_quantile(x, 0.9), torch.quantile(x, 0.9)), n


def test_the_clutter_filter_keeps_surfaces_and_drops_isolated_returns():
    """A wall at 10 m seen on every pixel of a row, with every fifth pixel replaced by a return at
    2 m: the wall pixels beside no clutter stay, the clutter goes."""
    W = 40
    y = np.linspace(-5, 5, W)
    vertex = np.zeros((1, 3, 1, W), np.float32)
    vertex[0, 0, 0], vertex[0, 1, 0] = 10.0, y
    clutter = np.arange(W) % 5 == 2
    vertex[0, :2, 0, clutter] *= 0.2
    mask = surface_mask(torch.from_numpy(vertex), LidarPriorConfig())[0, 0].numpy()
    assert not mask[clutter].any()
    beside = np.roll(clutter, 1) | np.roll(clutter, -1)
    assert mask[~clutter & ~beside].all()


def test_the_prior_projection_has_a_row_per_beam():
    from a2do_slam.types import LidarModel

    proj = prior_projection(LidarModel(beams=64, fov_up_deg=2.0, fov_down_deg=-24.8))
    elevations = np.linspace(2.0, -24.8, 64)
    rows = np.floor((proj.fov_up_deg - elevations) / (proj.fov_up_deg - proj.fov_down_deg) * proj.height).astype(int)
    assert proj.height == 64 and (rows == np.arange(64)).all()


def _inputs(cfg: A2doConfig, B=2, T=3):
    g = torch.Generator().manual_seed(0)
    H, W = cfg.lidar_hw
    h, w = cfg.rgb_hw
    lidar_prior = torch.zeros(B, T, 3 + len(QUALITY_NAMES))
    lidar_prior[..., 0] = 1.25  # metres forward
    lidar_prior[..., INLIER_SHARE] = 0.8
    return dict(
        vertex=torch.randn(B, T, 6, H, W, generator=g), normal=torch.randn(B, T, 6, H, W, generator=g),
        rgb=torch.randn(B, T, 6, h, w, generator=g), imu=torch.randn(B, T, 2, cfg.imu_samples, 6, generator=g),
        present=torch.ones(B, T, 3), rot_prior=torch.zeros(B, T, 3), lidar_prior=lidar_prior,
    )


def test_the_translation_is_a_correction_to_the_prior_and_goes_with_the_lidar():
    cfg = A2doConfig.compact(**TINY, translation_prior=True, ablation="base")
    model = A2do(cfg).eval()
    x = _inputs(cfg)
    out = model(**x)
    # Untrained (zero head): the translation is the prior's.
    torch.testing.assert_close(out["pose"][..., 3:], x["lidar_prior"][..., :3])
    with pytest.raises(ValueError, match="lidar_prior"):
        model(**{**x, "lidar_prior": None})
    # Without the LiDAR (missing in the frame) the prior does not count: the (zero) head's translation.
    x["present"][:, 1, 0] = 0.0
    out = model(**x)
    assert torch.all(out["pose"][:, 1, 3:] == 0) and torch.all(out["pose"][:, 0, 3] == 1.25)
    # A failed alignment (no point matched: zero inlier share) counts as no prior.
    x["present"][:, 1, 0] = 1.0
    x["lidar_prior"][:, 2, INLIER_SHARE] = 0.0
    out = model(**x)
    assert torch.all(out["pose"][:, 2, 3:] == 0) and torch.all(out["pose"][:, 1, 3] == 1.25)
    # A VIO model has no prior to use.
    assert not A2doConfig.compact(**TINY, translation_prior=True, variant="vio").uses_translation_prior


def test_fine_tuning_adds_the_prior_to_a_model_without_it():
    """From a trained-looking model without the prior: every weight carried over; the new model
    starts from the prior's translation where the LiDAR is kept and gives the old model's where
    it is dropped; a model without the prior ignores the prior's weights of its init."""
    from frontend.train import init_weights

    torch.manual_seed(1)
    old = A2do(A2doConfig.compact(**TINY, ablation="base")).eval()
    torch.nn.init.normal_(old.pose_head.weight, std=0.1)
    new = A2do(A2doConfig.compact(**TINY, ablation="base", translation_prior=True)).eval()
    init_weights(new, old)
    torch.testing.assert_close(new.lidar_encoder.stem[0].weight, old.lidar_encoder.stem[0].weight)
    torch.testing.assert_close(new.pose_head.weight, old.pose_head.weight)
    x = _inputs(new.config)
    torch.testing.assert_close(new(**x)["pose"][..., 3:], x["lidar_prior"][..., :3])
    x["present"][:, :, 0] = 0.0  # no LiDAR: the old model's translation
    torch.testing.assert_close(new(**x)["pose"], old(**{k: v for k, v in x.items() if k != "lidar_prior"})["pose"])
    vio = A2do(A2doConfig.compact(**TINY, ablation="base", variant="vio"))
    init_weights(vio, new)  # no error: the prior projection is not part of a VIO model


def test_the_streaming_odometry_uses_the_prior_training_saw(foggy_drive):
    """An untrained model with the prior (its translation is the prior's): the streamed motions'
    translations are the priors the training data gets for the same drive."""
    from frontend.odometry import A2doOdometry

    seq = foggy_drive
    odometry = A2doOdometry(A2do(A2doConfig.compact(**TINY, ablation="base", translation_prior=True)), context_steps=3, lidar=seq.calibration.lidar)
    odometry.T_body_imu = seq.calibration.T_body_imu
    streamed = [m.T_prev_curr[:3, 3] for m in (odometry.step(f) for f in seq.frames) if m is not None]
    expected = sequence_lidar_priors(seq, sequence_rotation_priors(seq))[1:, :3]
    np.testing.assert_allclose(np.array(streamed), expected, atol=1e-5)


def test_without_the_translation_correction_the_translation_is_the_priors_where_the_lidar_is_kept(tmp_path):
    """A trained-looking model (random correction and translation heads) exported with
    translation_correction off: the prior's translation exactly where the LiDAR is kept, the
    same sigmas and, where the LiDAR is missing, the same translation as with it on."""
    from frontend.checkpoint import export_checkpoint, load_checkpoint, save_checkpoint

    torch.manual_seed(2)
    model = A2do(A2doConfig.compact(**TINY, ablation="base", translation_prior=True)).eval()
    for layer in (model.prior_correction_head, model.pose_head):
        torch.nn.init.normal_(layer.weight, std=0.1)
    save_checkpoint(tmp_path / "trained.pt", model, 1.0)
    export_checkpoint(tmp_path / "trained.pt", tmp_path / "prior.pt", {"translation_correction": False})
    plain, _ = load_checkpoint(tmp_path / "prior.pt")
    x = _inputs(model.config)
    x["present"][:, 2, 0] = 0.0  # the last step has no LiDAR
    with torch.no_grad():
        corrected, as_is = model(**x), plain(**x)
    assert not torch.allclose(corrected["pose"][:, :2, 3:], x["lidar_prior"][:, :2, :3])
    torch.testing.assert_close(as_is["pose"][:, :2, 3:], x["lidar_prior"][:, :2, :3])
    torch.testing.assert_close(as_is["pose"][:, 2], corrected["pose"][:, 2])
    torch.testing.assert_close(as_is["logvar"], corrected["logvar"])


def test_one_sided_normals_fill_the_pixels_next_to_a_missing_return():
    """A tilted plane with a hole: the strict normals are zero around it, the one-sided ones are
    the plane's normal there (and the same as the strict ones elsewhere)."""
    H, W = 8, 16
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    vertex = np.stack([np.full_like(u, 10.0) + 0.2 * u, u - W / 2, 2.0 - v * 0.5], axis=-1).astype(np.float32)  # a plane
    mask = np.ones((H, W), bool)
    mask[4, 8] = False
    vertex[4, 8] = 0.0
    strict = normals_from_vertex(vertex, mask)
    one_sided = normals_from_vertex(vertex, mask, one_sided=True)
    plane = np.cross([0.2, 1.0, 0.0], [0.0, 0.0, -0.5])
    plane = plane / np.linalg.norm(plane)
    for r, c in [(4, 7), (4, 9), (3, 8), (5, 8)]:  # the hole's four neighbours
        assert not strict[r, c].any()
        assert abs(abs(float(one_sided[r, c] @ plane)) - 1.0) < 1e-5
    inner = np.zeros((H, W), bool)
    inner[1:-1, 1:-1] = True
    same = inner & np.abs(strict).sum(-1).astype(bool)
    assert np.allclose(one_sided[same], strict[same], atol=1e-6)
    assert not one_sided[4, 8].any()  # no return, no normal


@pytest.fixture(scope="module")
def heavy_rain(tmp_path_factory):
    return open_sequence(simulate(SCENARIOS["Town05_static_rain_s3"], 12, 5, tmp_path_factory.mktemp("rain") / "drive", workers=2, camera=False))


def test_in_heavy_rain_the_one_neighbour_rule_keeps_the_points_the_strict_one_loses(heavy_rain):
    """Rain 1.0 drops a quarter of the returns: the strict rule (a 3x3 block of surfaces) keeps
    under 2 % of the surface points as pairs and its steps are off by centimetres; with one
    neighbour each way many times more count and the steps are more accurate."""
    with pytest.raises(ValueError, match="neighbours"):
        LidarPriorConfig(neighbours="some")
    seq = heavy_rain
    rot = sequence_rotation_priors(seq)
    truth = true_relative_motions(seq)[1:, 3:]  # the first step starts from zero
    result = {}
    for rule in ("all", "one"):
        prior = LidarTranslationPrior(seq.calibration.lidar, cfg=LidarPriorConfig(neighbours=rule))
        steps = np.stack([prior.step(frame.points, rot[i]) for i, frame in enumerate(seq.frames)])[2:]
        result[rule] = (float(np.median(steps[:, INLIER_SHARE])), float(np.median(np.linalg.norm(steps[:, :3] - truth, axis=1))))
    (share_all, error_all), (share_one, error_one) = result["all"], result["one"]
    assert share_all < 0.02 and share_one > 5 * share_all, result
    assert error_one < 0.6 * error_all, result


def test_the_neighbour_rule_is_the_models_in_training_and_inference_and_older_models_load_the_strict_one(heavy_rain, tmp_path):
    """The rule is a model setting: training's cached priors and streaming inference both take the
    model's, and a checkpoint saved before the setting existed loads the strict rule its priors
    were computed with."""
    one = A2doConfig.compact(**TINY, variant="lio", translation_prior=True, lidar_prior_neighbours="one", lidar_prior_min_range_m=6.0)
    strict = dataclasses.replace(one, lidar_prior_neighbours="all", lidar_prior_min_range_m=0.0)
    rot = sequence_rotation_priors(heavy_rain)
    shares = {}
    for cfg in (one, strict):
        data = prepare_sequence(heavy_rain, "rain", cfg, tmp_path / "cache")
        expected = sequence_lidar_priors(heavy_rain, rot, cfg=LidarPriorConfig(neighbours=cfg.lidar_prior_neighbours, min_range_m=cfg.lidar_prior_min_range_m))
        # Without the probe the cache leaves out its column (the caches written before it still
        # hit); the priors read from it are the stream's, that column 0 and the start's age counted.
        assert data["lidar_prior"].shape[1] == 3 + len(QUALITY_NAMES)
        assert torch.allclose(data["lidar_prior"], torch.from_numpy(expected))
        cached = torch.load(next((tmp_path / "cache").glob("*-prior-*.pt")), weights_only=False)["lidar_prior"]
        assert cached.shape[1] == 3 + len(QUALITY_NAMES) - 2
        shares[cfg.lidar_prior_neighbours] = float(data["lidar_prior"][2:, INLIER_SHARE].median())
    assert shares["one"] > 5 * shares["all"], shares
    assert len(list((tmp_path / "cache").glob("*-prior-*.pt"))) == 2  # cached apart
    path = tmp_path / "lio.pt"
    save_checkpoint(path, A2do(one))
    odometry = A2doOdometry.from_checkpoint(path, lidar=heavy_rain.calibration.lidar)
    assert odometry.lidar_prior.cfg == LidarPriorConfig(neighbours="one", min_range_m=6.0)
    odometry.use_calibration(heavy_rain.calibration)
    assert odometry.lidar_prior.cfg == LidarPriorConfig(neighbours="one", min_range_m=6.0)
    blob = torch.load(path, weights_only=False)
    del blob["config"]["lidar_prior_neighbours"], blob["config"]["lidar_prior_min_range_m"]
    torch.save(blob, path)
    assert A2doOdometry.from_checkpoint(path).lidar_prior.cfg == LidarPriorConfig()
    with pytest.raises(ValueError, match="lidar_prior_neighbours"):
        dataclasses.replace(one, lidar_prior_neighbours="some")
    with pytest.raises(ValueError, match="lidar_prior_min_range_m"):
        dataclasses.replace(one, lidar_prior_min_range_m="8")  # a YAML string, not a number


def test_returns_nearer_than_the_min_range_are_left_out_of_the_priors_scans(heavy_rain):
    """Both scans of a step lose their returns inside min_range_m (the image keeps the rest as they
    were), and a negative range is an error."""
    proj = prior_projection(heavy_rain.calibration.lidar)
    points = heavy_rain[3].points
    ranges_m = np.linalg.norm(points[:, :3], axis=1)
    assert (ranges_m < 8.0).mean() > 0.1  # the near road and the rain's clutter
    every, beyond = (scan_images(points, proj, LidarPriorConfig(min_range_m=r))[0] for r in (0.0, 8.0))
    r_every, r_beyond = every.norm(dim=0), beyond.norm(dim=0)
    assert r_beyond[r_beyond > 0].min() >= 8.0 - 1e-4
    far = r_every >= 8.0
    assert torch.equal(beyond[:, far], every[:, far])
    assert not beyond[:, (r_every > 0) & ~far].any()
    with pytest.raises(ValueError, match="min_range_m"):
        LidarPriorConfig(min_range_m=-1.0)


def test_the_cut_comes_nearer_where_too_few_returns_lie_beyond_it():
    """min_range_keep: a scan with fewer returns beyond min_range_m than that keeps its farthest
    min_range_keep instead (every return where it has fewer), one with enough keeps the fixed cut;
    the model's setting reaches the prior, and a fractional count is an error."""
    rng = np.random.default_rng(3)
    near = rng.uniform(2.0, 7.9, size=300)  # fog backscatter and the near road
    far = rng.uniform(8.1, 12.0, size=40)  # what the fog leaves of the surfaces
    ranges_m = np.concatenate([near, far])
    directions = rng.normal(size=(len(ranges_m), 3))
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * ranges_m[:, None]
    fixed = beyond_min_range(points, LidarPriorConfig(min_range_m=8.0))
    assert fixed.sum() == 40 and (ranges_m[fixed] > 8.0).all()
    assert np.array_equal(beyond_min_range(points, LidarPriorConfig(min_range_m=8.0, min_range_keep=40)), fixed)
    kept = beyond_min_range(points, LidarPriorConfig(min_range_m=8.0, min_range_keep=100))
    assert kept.sum() == 100 and ranges_m[kept].min() > ranges_m[~kept].max()
    assert beyond_min_range(points, LidarPriorConfig(min_range_m=8.0, min_range_keep=1000)).all()
    cfg = A2doConfig.compact(**TINY, variant="lio", translation_prior=True, lidar_prior_min_range_m=8.0, lidar_prior_min_range_keep=100)
    assert cfg.lidar_prior_config == LidarPriorConfig(min_range_m=8.0, min_range_keep=100)
    with pytest.raises(ValueError, match="lidar_prior_min_range_keep"):
        dataclasses.replace(cfg, lidar_prior_min_range_keep=100.5)


def _ray_cast(lidar: LidarModel, x_m: float, wall_x_m: float | None, height_m: float = 1.7, columns: int = 1024) -> np.ndarray:
    """A scan (N, 3) from x_m along a flat road, one ray per beam and column of the prior's image:
    the road height_m below and, where given, a wall across it at wall_x_m (walls make the forward
    motion observable, a road alone does not)."""
    half = 0.5 * (lidar.fov_up_deg - lidar.fov_down_deg) / (lidar.beams - 1)
    elevation = np.radians(np.linspace(lidar.fov_up_deg, lidar.fov_down_deg, lidar.beams)) + 0.01 * np.radians(half)
    azimuth = np.linspace(-np.pi, np.pi, columns, endpoint=False) + np.pi / columns
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    rays = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    range_m = np.full(len(rays), np.inf)
    down = rays[:, 2] < -1e-6
    range_m[down] = height_m / -rays[down, 2]
    if wall_x_m is not None:
        ahead = rays[:, 0] > 1e-6
        range_m[ahead] = np.minimum(range_m[ahead], (wall_x_m - x_m) / rays[ahead, 0])
    hit = range_m < 40.0
    return rays[hit] * range_m[hit, None]


@pytest.mark.parametrize("wall_x_m, retained_range", [(None, (0.8, 1.2)), (20.0, (-0.1, 0.1))])
def test_the_probe_says_whether_the_scan_saw_the_forward_motion(wall_x_m, retained_range):
    """A road alone (what dense fog leaves) does not pin the forward motion: the solve started
    0.3 m further ends about 0.3 m further, and from a start at rest the step of 0.6 m is missed.
    A wall across the road pins it: the probe's shift is gone and the step is found. Without the
    probe the column is 0."""
    lidar = LidarModel()
    prior = LidarTranslationPrior(lidar, cfg=LidarPriorConfig(probe_shift_m=0.3))
    prior.step(_ray_cast(lidar, 0.0, wall_x_m), np.zeros(3))
    step = prior.step(_ray_cast(lidar, 0.6, wall_x_m), np.zeros(3))
    retained = step[3 + QUALITY_NAMES.index("start_retained_x")]
    assert retained_range[0] < retained < retained_range[1], retained
    if wall_x_m is None:
        assert abs(step[0]) < 0.1, step[:3]  # the start (at rest), not the motion
    else:
        assert abs(step[0] - 0.6) < 0.02, step[:3]
    plain = LidarTranslationPrior(lidar)
    plain.step(_ray_cast(lidar, 0.0, wall_x_m), np.zeros(3))
    without = plain.step(_ray_cast(lidar, 0.6, wall_x_m), np.zeros(3))
    assert without[3 + QUALITY_NAMES.index("start_retained_x")] == 0.0
    np.testing.assert_allclose(without[:3], step[:3], atol=1e-6)  # the probe leaves the solution as it was
    with pytest.raises(ValueError, match="probe_shift_m"):
        LidarPriorConfig(probe_shift_m=-0.3)


@pytest.fixture(scope="module")
def downpour(tmp_path_factory):
    """Rain far past the simulator's heavy rain (3.5: seven eighths of the returns lost), where the
    LiDAR alignment finds no inliers."""
    scenario = dataclasses.replace(SCENARIOS["Town05_static_rain_s3"], name="Town05_static_rain_x3.5", constant=Conditions(rain=3.5))
    return open_sequence(simulate(scenario, 8, 5, tmp_path_factory.mktemp("downpour") / "drive", workers=2, camera=False))


def test_a_failed_lidar_alignment_counts_as_a_missing_lidar_where_asked(heavy_rain, downpour):
    """drop_failed_lidar_prior: with a filter that keeps the LiDAR on every step, a step whose
    alignment failed has no LiDAR (not present, not kept, no prior taken), and its motion is the
    one the same model gives with the LiDAR treated as missing; in heavy rain, where every
    alignment holds, nothing changes."""
    with pytest.raises(ValueError, match="translation_prior=true"):
        A2doConfig.compact(**TINY, variant="vio", drop_failed_lidar_prior=True)
    torch.manual_seed(3)
    model = A2do(A2doConfig.compact(**TINY, ablation="base", translation_prior=True, drop_failed_lidar_prior=True)).eval()
    with torch.no_grad():
        model.temporal.head[-1].bias[1] = 50.0  # the filter keeps everything
        torch.nn.init.normal_(model.pose_head.weight, std=0.1)  # a translation of the network's own that reads the features
    plain = A2do(dataclasses.replace(model.config, drop_failed_lidar_prior=False)).eval()
    plain.load_state_dict(model.state_dict())

    def motions(m: A2do, seq, **kw):
        odometry = A2doOdometry(m, context_steps=3, **kw)
        odometry.use_calibration(seq.calibration)
        return [odometry.step(frame) for frame in seq.frames][1:]

    failed = sequence_lidar_priors(downpour, sequence_rotation_priors(downpour), cfg=model.config.lidar_prior_config)[1:, INLIER_SHARE] == 0
    assert failed.all()
    for g, k, without in zip(motions(model, downpour), motions(plain, downpour), motions(plain, downpour, drop_modalities=("lidar",))):
        assert not g.diagnostics["present"]["lidar"] and not g.diagnostics["keep"]["lidar"] and not g.diagnostics["prior_taken"]
        assert k.diagnostics["keep"]["lidar"]  # the plain model reads the broken scan
        np.testing.assert_allclose(g.T_prev_curr, without.T_prev_curr, atol=1e-6)
        assert np.abs(g.T_prev_curr[:3, 3] - k.T_prev_curr[:3, 3]).max() > 1e-6
    for g, p in zip(motions(model, heavy_rain), motions(plain, heavy_rain)):
        assert g.diagnostics["present"]["lidar"] and g.diagnostics["prior_taken"]
        np.testing.assert_allclose(g.T_prev_curr, p.T_prev_curr, atol=1e-9)


def test_the_start_age_counts_the_steps_since_an_alignment_saw_the_forward_motion():
    """A solve starts from the previous step's translation: fresh after a step that saw the
    forward motion (matched points, the probe kept little of its shift), one step older after one
    that did not (the probe kept the shift, nothing matched, or there was no scan)."""
    rows = np.zeros((7, PRIOR_WIDTH), np.float32)
    seen, blind = {INLIER_SHARE: 0.5}, {INLIER_SHARE: 0.5, QUALITY_COLUMN["start_retained_x"]: 0.9}
    for i, kind in enumerate([{}, seen, blind, blind, {}, seen, blind]):  # the first: no motion yet
        for column, value in kind.items():
            rows[i, column] = value
    np.testing.assert_array_equal(start_ages(rows), [0, 1, 0, 1, 2, 3, 0])


@pytest.fixture(scope="module")
def moving_drive(tmp_path_factory):
    """16 frames of a drive under way through the held-out town by day, curving (0.06-0.36 deg a step)."""
    path = simulate(SCENARIOS["Town05_static_clear_noon"], 16, 1, tmp_path_factory.mktemp("moving") / "drive", workers=2, camera=False)
    return open_sequence(path)


def test_with_the_gyro_a_model_may_take_the_scans_rotation_or_their_yaw(moving_drive):
    """lidar_prior rotation "gyro" is step() as before; "scans" solves the rotation from the scans
    (started from the gyro's, the sweep deskewed), "scans_yaw" keeps the gyro's roll and pitch and
    takes their yaw. Once the sweeps are deskewed (from the third step) the scans' rotation errs
    a quarter of the simulated gyro's (0.007 against 0.028 deg a step measured), the yaw so taken
    a third of its yaw (0.004 against 0.014)."""
    from a2do_slam import geometry
    from frontend.data import true_relative_motions
    from frontend.lidar_prior import gyro_with_scans_yaw

    seq = moving_drive
    truth = true_relative_motions(seq)  # (N - 1, 6)
    rot = sequence_rotation_priors(seq)
    dt_s = np.diff(seq.stamps_ns, prepend=seq.stamps_ns[0]) * 1e-9
    priors = {r: LidarTranslationPrior(seq.calibration.lidar, cfg=LidarPriorConfig(rotation=r)) for r in ("gyro", "scans", "scans_yaw")}
    plain = LidarTranslationPrior(seq.calibration.lidar)
    errors = {r: [] for r in priors}
    for i, frame in enumerate(seq.frames):
        out = {r: p.step_with_gyro(frame.points, rot[i], frame.point_times_s, float(dt_s[i])) for r, p in priors.items()}
        np.testing.assert_array_equal(out["gyro"][0], plain.step(frame.points, rot[i]))  # the gyro's: the prior as before
        assert out["gyro"][2] == "gyro" and np.array_equal(out["gyro"][1], rot[i].astype(np.float64))
        if i == 0:
            assert {o[2] for o in out.values()} == {"gyro"}  # no scan before the first: the gyro's
            continue
        assert (out["scans"][2], out["scans_yaw"][2]) == ("lidar", "gyro_lidar_yaw")
        # The yaw taken alone: the gyro's rotation turned about z only.
        tilt = geometry.so3_log(geometry.so3_exp(rot[i].astype(np.float64)).T @ geometry.so3_exp(out["scans_yaw"][1]))
        np.testing.assert_allclose(tilt[:2], 0.0, atol=1e-12)
        R_true = geometry.so3_exp(truth[i - 1, :3])
        for r, o in out.items():
            errors[r].append(np.degrees(geometry.so3_log(R_true.T @ geometry.so3_exp(o[1]))))
    after_deskew = {r: np.array(e[2:]) for r, e in errors.items()}  # (13, 3) per step, deg
    angle = {r: np.linalg.norm(e, axis=1).mean() for r, e in after_deskew.items()}
    yaw = {r: np.abs(e[:, 2]).mean() for r, e in after_deskew.items()}
    assert angle["scans"] < 0.5 * angle["gyro"], angle
    assert yaw["scans_yaw"] < 0.5 * yaw["gyro"], yaw
    # gyro_with_scans_yaw alone: the yaw of the scans against the gyro, nothing of their tilt.
    turned = gyro_with_scans_yaw(np.array([0.01, -0.02, 0.3]), geometry.so3_log(geometry.so3_exp(np.array([0.01, -0.02, 0.3])) @ geometry.so3_exp(np.array([0.003, 0.004, 0.005]))))
    np.testing.assert_allclose(geometry.so3_log(geometry.so3_exp(np.array([0.01, -0.02, 0.3])).T @ geometry.so3_exp(turned)), [0.0, 0.0, 0.005], atol=1e-12)


def test_a_scans_rotation_far_from_the_gyros_is_not_taken(moving_drive, monkeypatch):
    """Where the scans' rotation is more than SCANS_ROTATION_GATE_DEG from the gyro's (the scans
    at rest in fog: 0.42 deg), the step keeps the gyro's and says so."""
    import frontend.lidar_prior as lidar_prior

    seq = moving_drive
    rot = sequence_rotation_priors(seq)
    prior = LidarTranslationPrior(seq.calibration.lidar, cfg=LidarPriorConfig(rotation="scans"))
    prior.step_with_gyro(seq[0].points, rot[0])
    monkeypatch.setattr(lidar_prior, "SCANS_ROTATION_GATE_DEG", 0.0)  # every disagreement too large
    row, rotvec, source = prior.step_with_gyro(seq[1].points, rot[1])
    assert source == "gyro" and np.array_equal(rotvec, rot[1].astype(np.float64))
    assert row[INLIER_SHARE] > 0.5  # the translation solved with the gyro's rotation


def test_training_takes_the_rotations_and_priors_the_stream_takes_from_the_scans(moving_drive, tmp_path):
    """A model with lidar_prior_rotation "scans": prepare_sequence's rotations and priors (cached
    under their own key; the gyro's cache file is another) are the streaming odometry's, whose
    diagnostics say where each step's rotation came from, without the no-gyro warning."""
    import logging

    seq = moving_drive
    cfg = A2doConfig.compact(**TINY, ablation="base", variant="lio", translation_prior=True, lidar_prior_rotation="scans")
    data = prepare_sequence(seq, "moving", cfg, tmp_path / "cache")
    again = prepare_sequence(seq, "moving", cfg, tmp_path / "cache")  # from the cache
    assert torch.equal(data["rot_prior"], again["rot_prior"]) and torch.equal(data["lidar_prior"], again["lidar_prior"])
    gyro = prepare_sequence(seq, "moving", dataclasses.replace(cfg, lidar_prior_rotation="gyro"), tmp_path / "cache")
    assert len(list((tmp_path / "cache").glob("*-prior-*.pt"))) == 2
    np.testing.assert_array_equal(gyro["rot_prior"].numpy(), sequence_rotation_priors(seq))
    assert not torch.allclose(data["rot_prior"][2:], gyro["rot_prior"][2:], atol=1e-6)
    odometry = A2doOdometry(A2do(cfg).eval(), context_steps=3, lidar=seq.calibration.lidar)
    odometry.T_body_imu = seq.calibration.T_body_imu
    logger = logging.getLogger("frontend.odometry")
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger.addHandler(handler)
    try:
        motions = [m for m in (odometry.step(f) for f in seq.frames) if m is not None]
    finally:
        logger.removeHandler(handler)
    assert not [r for r in records if r.levelno >= logging.WARNING]
    assert {m.diagnostics["rotation_from"] for m in motions} == {"lidar"}
    from a2do_slam import geometry

    streamed_rotations = np.array([geometry.so3_log(m.T_prev_curr[:3, :3]) for m in motions])
    np.testing.assert_allclose(streamed_rotations, data["rot_prior"][1:].numpy(), atol=1e-5)  # an untrained model's rotation is its prior
    np.testing.assert_allclose(np.array([m.T_prev_curr[:3, 3] for m in motions]), data["lidar_prior"][1:, :3].numpy(), atol=1e-5)


def test_the_rotation_setting_is_checked_and_older_models_load_the_gyros():
    with pytest.raises(ValueError, match="lidar_prior_rotation is one of gyro, scans, scans_yaw"):
        A2doConfig.compact(**TINY, variant="lio", translation_prior=True, lidar_prior_rotation="imu")
    with pytest.raises(ValueError, match="lidar_prior_rotation='scans' takes the rotation from the LiDAR prior's solve"):
        A2doConfig.compact(**TINY, variant="vio", translation_prior=True, lidar_prior_rotation="scans")
    assert A2doConfig.from_dict({}).lidar_prior_rotation == "gyro"


def test_training_takes_the_scans_rotation_where_the_stream_does_without_a_gyro(kitti07, kitti_gt_poses, tmp_path):
    """KITTI 07 without its OXTS: prepare_sequence gives the steps the rotation and the priors the
    streaming odometry solves from the scans (before: no rotation, and priors solved without one,
    where the stream had the scans'), and the camera's road prior is solved with those rotations."""
    from a2do_slam import geometry
    from frontend.data import rotations_cache_key

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), gt_file=str(kitti_gt_poses / "07.txt")))
    assert seq.imu is None
    cfg = A2doConfig.compact(**TINY, ablation="base", translation_prior=True, visual_prior=True)
    data = prepare_sequence(seq, "kitti07", cfg, tmp_path / "cache")
    odometry = A2doOdometry(A2do(cfg).eval(), context_steps=3, lidar=seq.calibration.lidar, camera=seq.calibration.camera, T_body_cam=seq.calibration.T_body_cam)
    motions = [m for m in (odometry.step(f) for f in seq.frames) if m is not None]
    assert {m.diagnostics["rotation_from"] for m in motions} == {"lidar"}
    streamed = np.array([geometry.so3_log(m.T_prev_curr[:3, :3]) for m in motions])
    np.testing.assert_allclose(data["rot_prior"][1:].numpy(), streamed, atol=1e-5)
    assert np.degrees(np.linalg.norm(streamed, axis=1)).min() > 0.3  # the curve's steps: a rotation, not none
    np.testing.assert_allclose(data["lidar_prior"][1:, :3].numpy(), np.array([m.T_prev_curr[:3, 3] for m in motions]), atol=1e-5)
    streamed_road = np.array([m.diagnostics["visual_prior"]["t_m"] for m in motions])
    np.testing.assert_allclose(data["visual_prior"][1:, :3].numpy(), streamed_road, atol=1e-5)
    assert np.abs(streamed_road).max() > 0.05  # the road solve found the motion
    assert rotations_cache_key(sequence_rotation_priors(seq), data["rot_prior"].numpy())  # the camera's cache names these rotations


def _plain_projection(points: np.ndarray, cfg: ProjectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """spherical_projection written plainly: a row scatter of the points sorted far first."""
    H, W = cfg.height, cfg.width
    vertex, mask = np.zeros((H, W, 3), np.float32), np.zeros((H, W), bool)
    xyz = points[:, :3].astype(np.float32)
    r = np.linalg.norm(xyz, axis=1)
    keep = (r > 1e-3) & (r < cfg.max_range_m)
    xyz, r = xyz[keep], r[keep]
    yaw, pitch = np.arctan2(xyz[:, 1], xyz[:, 0]), np.arcsin(np.clip(xyz[:, 2] / r, -1.0, 1.0))
    fov_up, fov_down = np.radians(cfg.fov_up_deg), np.radians(cfg.fov_down_deg)
    u = np.floor(0.5 * (1.0 - yaw / np.pi) * W).astype(np.int64) % W
    v = np.floor((fov_up - pitch) / (fov_up - fov_down) * H).astype(np.int64)
    inside = (v >= 0) & (v < H)
    u, v, xyz, r = u[inside], v[inside], xyz[inside], r[inside]
    order = np.argsort(-r)
    vertex[v[order], u[order]] = xyz[order]
    mask[v[order], u[order]] = True
    return vertex, mask


def _plain_normals(vertex: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """normals_from_vertex (both neighbours each way) written plainly."""
    right, left = np.roll(vertex, -1, axis=1), np.roll(vertex, 1, axis=1)
    down, up = np.pad(vertex[1:], ((0, 1), (0, 0), (0, 0))), np.pad(vertex[:-1], ((1, 0), (0, 0), (0, 0)))
    around = mask & np.roll(mask, -1, axis=1) & np.roll(mask, 1, axis=1) & np.pad(mask[1:], ((0, 1), (0, 0))) & np.pad(mask[:-1], ((1, 0), (0, 0)))
    n = np.cross(right - left, down - up)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where((around & (norm[..., 0] > 1e-9))[..., None], n / np.maximum(norm, 1e-9), 0.0)
    n[np.sum(n * vertex, axis=-1) > 0] *= -1
    return n.astype(np.float32)


def _plain_association(table, q, has_curr, gate, proj, cfg):
    """_associate written plainly: a gather of the table's rows and sums over the last axis."""
    r = (q * q).sum(-1).sqrt().clamp(min=1e-6)
    yaw, pitch = torch.atan2(q[..., 1], q[..., 0]), torch.asin((q[..., 2] / r).clamp(-1.0, 1.0))
    fov_up, fov_down = np.radians(proj.fov_up_deg), np.radians(proj.fov_down_deg)
    u = torch.floor(0.5 * (1.0 - yaw / np.pi) * proj.width).long() % proj.width
    v = torch.floor((fov_up - pitch) / (fov_up - fov_down) * proj.height).long()
    inside = (v >= 0) & (v < proj.height) & (r > 1e-3)
    g = torch.gather(table, 1, (v.clamp(0, proj.height - 1) * proj.width + u)[..., None].expand(-1, -1, 7))
    d = q - g[..., :3]
    ok = has_curr & inside & (g[..., 6] > 0) & ((d * d).sum(-1) < cfg.max_point_distance_m**2)
    residual = (g[..., 3:6] * d).sum(-1)
    return (ok & (residual.abs() < gate)).float(), residual, g[..., 3:6]


def test_the_projections_and_the_association_give_the_bits_of_their_plain_formulation(kitti07):
    """The projection, the normals and the prior's association are written for speed (a scatter
    per axis, sums of components, a gather into the flattened table); on two real KITTI scans
    (120 000 points) at the network's and the prior's resolutions they give exactly what the
    plain formulation gives, and so do two scans batched (each its own table)."""
    from frontend.lidar_prior import _associate, _previous_table, _surface_points

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt")))
    scans = [seq[0].points, seq[1].points]
    for proj in (ProjectionConfig(), prior_projection(seq.calibration.lidar)):
        for points in scans:
            vertex, mask = spherical_projection(points, proj)
            plain_vertex, plain_mask = _plain_projection(points, proj)
            np.testing.assert_array_equal(vertex, plain_vertex)
            np.testing.assert_array_equal(mask, plain_mask)
            normal = normals_from_vertex(vertex, mask)
            np.testing.assert_array_equal(normal, _plain_normals(vertex, mask))
            assert np.array_equal(np.signbit(normal), np.signbit(_plain_normals(vertex, mask)))
            assert mask.sum() > 0.3 * mask.size and np.abs(normal).sum(-1).astype(bool).sum() > 0.2 * mask.size
    proj, cfg = prior_projection(seq.calibration.lidar), LidarPriorConfig()
    images = [scan_images(points, proj, cfg) for points in scans]
    vertex_prev = torch.stack([images[0][0], images[1][0]])  # (2, 3, H, W): each scan the other's previous
    normal_prev = torch.stack([images[0][1], images[1][1]])
    table = _previous_table(vertex_prev, normal_prev, cfg)
    p, has_curr = _surface_points(vertex_prev.flip(0), surface_mask(vertex_prev.flip(0), cfg).flatten(1))
    for shift_m in (0.0, 0.5):
        q = p + torch.tensor([shift_m, 0.0, 0.0])
        for fast, plain in zip(_associate(table, q, has_curr, 0.5, proj, cfg), _plain_association(table, q, has_curr, 0.5, proj, cfg)):
            assert torch.equal(fast, plain)
        assert _associate(table, q, has_curr, 0.5, proj, cfg)[0].sum(-1).min() > 1000  # pairs inside the gate in both


def test_a_step_with_a_gap_in_the_imu_stream_takes_the_scans_rotation(moving_drive):
    """The 100 Hz samples missing from 30 ms after frame 5 to 20 ms before frame 9: the steps to
    frames 6-9 take their rotation from the scans, in the stream as in training's priors
    (sequence_rotation_priors_and_presence); the other steps the gyro's as before. A stream that
    stops is the same (the last three frames). Before, the steps to 6 and 9 took the gyro's from
    the samples they had, each held across the rest of the gap: on this gentle curve 0.077 and
    0.078 deg off, the four steps 0.079 deg on average against 0.049 now."""
    import copy

    from a2do_slam import geometry
    from frontend.imu_prior import StepCoverage, sequence_rotation_priors_and_presence

    seq = moving_drive
    stamps_ns, imu = seq.stamps_ns, seq.imu
    keep = ((imu.stamps_ns <= stamps_ns[5] + 30_000_000) | (imu.stamps_ns > stamps_ns[9] - 20_000_000)) & (imu.stamps_ns <= stamps_ns[12] + 5_000_000)
    holed = copy.copy(seq)
    holed.imu = imu.select(keep)
    _, present = sequence_rotation_priors_and_presence(holed)
    expected = np.ones(len(seq), bool)
    expected[[0, 6, 7, 8, 9, 13, 14, 15]] = False
    np.testing.assert_array_equal(present, expected)
    before, _ = sequence_rotation_priors_and_presence(seq)
    priors, _ = sequence_rotation_priors_and_presence(holed)
    np.testing.assert_array_equal(priors[expected], before[expected])  # the steps the gap leaves alone: the same bits
    cfg = A2doConfig.compact(**TINY, ablation="base", variant="lio", translation_prior=True)
    odometry = A2doOdometry(A2do(cfg).eval(), context_steps=3, lidar=seq.calibration.lidar)
    odometry.T_body_imu = seq.calibration.T_body_imu
    motions = [m for m in (odometry.step(f) for f in holed.frames) if m is not None]
    rotation_from = [m.diagnostics["rotation_from"] for m in motions]
    assert rotation_from == ["lidar" if not p else "gyro" for p in expected[1:]]
    truth = true_relative_motions(seq)
    errors_deg = [np.degrees(geometry.rotation_angle_rad(geometry.so3_exp(truth[i - 1, :3]).T @ motions[i - 1].T_prev_curr[:3, :3])) for i in (6, 7, 8, 9)]
    assert max(errors_deg) < 0.15 and np.mean(errors_deg) < 0.06, errors_deg  # 0.121 / 0.035 / 0.028 / 0.014 measured
    # StepCoverage alone: a stream of 10 ms samples with 60 ms missing.
    coverage = StepCoverage()
    assert [coverage.covers(np.arange(t, t + 100, 10) * 1_000_000, (t + 100) * 1_000_000) for t in (0, 100)] == [True, True]
    assert coverage.covers(np.array([200, 210, 220, 290]) * 1_000_000, 300 * 1_000_000) is False
    assert coverage.covers(np.arange(300, 400, 10) * 1_000_000, 400 * 1_000_000) is True
