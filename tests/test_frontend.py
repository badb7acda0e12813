"""The A2DO network: shapes, parameter counts, gradients, Gumbel decisions, filters, losses,
checkpoints, projection, and the streaming odometry source."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a2do_slam import geometry
from a2do_slam.types import Frame, ImuSamples
from frontend.checkpoint import load_checkpoint, save_checkpoint
from frontend.losses import A2doLoss, LossWeights, accumulate, so3_exp, so3_log, window_global_t
from frontend.imu_prior import gyro_rotation_prior
from frontend.model import A2do, A2doConfig, gumbel_decision
from frontend.odometry import A2doOdometry
from frontend.projection import ProjectionConfig, normals_from_vertex, spherical_projection
from tests.conftest import TINY, batch


# ResNet feature extractors (no fc): torchvision's counts, plus the stem's 3 extra input channels.
RESNET18_FEATURES = 11_176_512
RESNET34_FEATURES = 21_284_672
EXTRA_STEM = 64 * 3 * 7 * 7


@pytest.mark.parametrize("variant", ["lvio", "vio", "lio"])
@pytest.mark.parametrize("ablation", ["base", "tf", "sf", "full"])
def test_output_shapes_for_every_variant(variant, ablation):
    cfg = A2doConfig.compact(variant=variant, ablation=ablation, **TINY)
    model = A2do(cfg).eval()
    out = model(**batch(cfg))
    assert out["pose"].shape == (2, 3, 6) and out["logvar"].shape == (2, 3, 6)
    assert out["keep"].shape == (2, 3, 3)
    # Unused modalities are never kept.
    assert (out["keep"][..., 0] == 0).all() if variant == "vio" else True
    assert (out["keep"][..., 1] == 0).all() if variant == "lio" else True


def test_both_sizes_run():
    for cfg in (A2doConfig.compact(), A2doConfig.paper(lidar_hw=(64, 256), rgb_hw=(96, 320))):
        out = A2do(cfg).eval()(**batch(cfg, B=1, T=1))
        assert out["pose"].shape == (1, 1, 6)


def test_paper_encoders_have_resnet_parameter_counts():
    model = A2do(A2doConfig.paper())
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(model.lidar_encoder) == RESNET18_FEATURES + EXTRA_STEM
    assert count(model.rgb_encoder) == RESNET34_FEATURES + EXTRA_STEM


def test_gradients_reach_every_parameter():
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).train()
    loss_fn = A2doLoss(LossWeights(usage_lidar=0.1, usage_visual=0.1, usage_imu=0.1))
    out = model(**batch(cfg))
    target = torch.randn(2, 3, 6) * 0.1
    loss_fn(out, target)["total"].backward()
    missing = [n for n, p in list(model.named_parameters()) + list(loss_fn.named_parameters()) if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing


def test_each_windows_global_error_averages_to_the_losss_global_t():
    """window_global_t (what validation pairs epochs on) is the loss's global_t window by window:
    a window whose motions are the truth has none, and their mean is the loss's."""
    cfg = A2doConfig.compact(**TINY)
    out = A2do(cfg).eval()(**batch(cfg))
    target = torch.randn(2, 3, 6) * 0.1
    per_window = window_global_t(out["pose"], target)
    assert per_window.shape == (2,) and per_window.min() > 0
    assert torch.isclose(per_window.mean(), A2doLoss()(out, target)["global_t"])
    assert window_global_t(target, target).abs().max() == 0


def test_gumbel_decisions_are_hard_straight_through_and_deterministic_in_eval():
    logits = torch.tensor([[0.3, 0.1], [-1.0, 2.0], [0.5, 0.4]], requires_grad=True)
    hard, prob = gumbel_decision(logits, 1.0, training=True)
    assert set(hard.tolist()) <= {0.0, 1.0}
    hard.sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0  # the soft path carries gradient
    e1, _ = gumbel_decision(logits.detach(), 1.0, training=False)
    e2, _ = gumbel_decision(logits.detach(), 1.0, training=False)
    assert torch.equal(e1, e2) and e1.tolist() == [0.0, 1.0, 0.0]
    # Eval of the whole model is deterministic too.
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).eval()
    b = batch(cfg)
    assert torch.equal(model(**b)["pose"], model(**b)["pose"])


def train(model, loss_fn, batches, steps, lr=3e-3):
    opt = torch.optim.Adam(list(model.parameters()) + list(loss_fn.parameters()), lr=lr)
    model.train()
    history = []
    for k in range(steps):
        inputs, target = batches[k % len(batches)]
        losses = loss_fn(model(**inputs), target)
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        history.append(float(losses["pose"].detach()))
    return history


def toy_batches(cfg, n=4, B=4, T=3, seed=0, noisy_visual=True):
    """Motion encoded in the IMU input (clean) while the camera input is pure noise."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        b = batch(cfg, B, T, seed=int(torch.randint(0, 10_000, (1,), generator=g)))
        target = torch.randn(B, T, 6, generator=g) * 0.3
        b["imu"] = target[:, :, None, None, :].expand(B, T, 2, cfg.imu_samples, 6).clone()
        b["vertex"] = b["vertex"] * 0.0
        b["normal"] = b["normal"] * 0.0
        out.append((b, target))
    return out


def test_one_batch_can_be_overfitted():
    torch.manual_seed(0)
    cfg = A2doConfig.compact(ablation="base", **TINY)
    model = A2do(cfg)
    batches = toy_batches(cfg, n=1)
    history = train(model, A2doLoss(), batches, 150)
    assert history[-1] < 0.05 * history[0]


def trained_keep_rates(usage: float, lr: float, steps: int) -> torch.Tensor:
    """Keep rate per modality (lidar, visual, imu) after a short training on the toy task, on
    fresh data (fresh noise every step, so the camera cannot be memorised)."""
    torch.manual_seed(1)
    cfg = A2doConfig.compact(ablation="tf", **TINY)
    model = A2do(cfg)
    loss_fn = A2doLoss(LossWeights(usage_lidar=usage, usage_visual=usage, usage_imu=usage))
    train(model, loss_fn, toy_batches(cfg, n=steps), steps, lr=lr)
    model.eval()
    with torch.no_grad():
        return torch.cat([model(**b)["keep"].reshape(-1, 3) for b, _ in toy_batches(cfg, n=8, seed=99)]).mean(0)


def test_usage_penalty_lowers_keep_rate():
    assert trained_keep_rates(0.1, 3e-3, 120).sum() < trained_keep_rates(0.0, 3e-3, 120).sum()


def test_noise_modality_is_dropped_more_often_than_a_clean_one():
    # lr 5e-3 over 200 steps: at 1e-2 the outcome depended on the thread count (float order).
    keep = trained_keep_rates(0.02, 5e-3, 200)
    assert keep[1] < 0.5 < keep[2]  # camera (pure noise) mostly dropped, IMU (the motion) kept


def test_checkpoint_rebuilds_an_identical_model(tmp_path):
    cfg = A2doConfig.compact(variant="lio", **TINY)
    model = A2do(cfg).eval()
    save_checkpoint(tmp_path / "m.pt", model, covariance_scale=2.5)
    rebuilt, blob = load_checkpoint(tmp_path / "m.pt")
    assert rebuilt.config == cfg and blob["covariance_scale"] == 2.5
    b = batch(cfg)
    assert torch.equal(model(**b)["pose"], rebuilt(**b)["pose"])


def test_projection_puts_known_points_in_known_pixels():
    cfg = ProjectionConfig(height=64, width=1024, fov_up_deg=3.0, fov_down_deg=-25.0)
    # Straight ahead at the top of the field of view -> row 0, the middle column.
    p_ahead = np.array([[10.0, 0.0, 10.0 * np.tan(np.radians(2.9)), 0.5]], np.float32)
    vertex, mask = spherical_projection(p_ahead, cfg)
    assert mask.sum() == 1 and mask[0, 512]
    # To the left (azimuth +90 deg) -> a quarter of the way round.
    _, mask = spherical_projection(np.array([[0.0, 10.0, 0.0, 0.1]], np.float32), cfg)
    row = int((3.0 - 0.0) / 28.0 * 64)
    assert mask[row, 256]
    # Behind, just left of the seam is column 0; just right of it, the last column.
    _, mask = spherical_projection(np.array([[-10.0, 1e-4, 0.0, 0.1]], np.float32), cfg)
    assert mask[row, 0]
    _, mask = spherical_projection(np.array([[-10.0, -1e-4, 0.0, 0.1]], np.float32), cfg)
    assert mask[row, 1023]
    # Two points in one pixel: the nearer wins.
    vertex, mask = spherical_projection(np.array([[20.0, 0.0, 0.0, 0], [10.0, 0.0, 0.0, 0]], np.float32), cfg)
    assert vertex[mask][0, 0] == pytest.approx(10.0)


def test_normals_of_a_plane_are_its_normal():
    cfg = ProjectionConfig(height=64, width=1024)
    # A dense wall x = 8 m in front of the sensor.
    y, z = np.meshgrid(np.linspace(-6, 6, 800), np.linspace(-3, 0.3, 300))
    pts = np.stack([np.full(y.size, 8.0), y.ravel(), z.ravel(), np.zeros(y.size)], 1).astype(np.float32)
    vertex, mask = spherical_projection(pts, cfg)
    n = normals_from_vertex(vertex, mask)
    valid = np.linalg.norm(n, axis=-1) > 0
    assert valid.sum() > 500
    np.testing.assert_allclose(np.median(n[valid], axis=0), [-1.0, 0.0, 0.0], atol=1e-3)
    assert np.mean(np.abs(n[valid][:, 0] + 1.0) < 1e-3) > 0.95


def test_so3_helpers_and_accumulation():
    v = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
    np.testing.assert_allclose(so3_exp(v)[0].numpy(), geometry.so3_exp(v[0].numpy()), atol=1e-12)
    np.testing.assert_allclose(so3_log(so3_exp(v)).numpy(), v.numpy(), atol=1e-9)
    steps = torch.tensor([[[0.0, 0.0, np.pi / 2, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]]], dtype=torch.float64)
    R, t = accumulate(steps)
    np.testing.assert_allclose(t[0, -1].numpy(), [1.0, 1.0, 0.0], atol=1e-12)


def test_streaming_odometry_handles_missing_modalities():
    cfg = A2doConfig.compact(**TINY)
    odo = A2doOdometry(A2do(cfg), covariance_scale=3.0)
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-30, 30, (5000, 3)), rng.uniform(0, 1, 5000)].astype(np.float32)
    image = rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)
    imu = ImuSamples(np.arange(1, 11) * 10_000_000, np.zeros((10, 3)), np.tile([0, 0, 9.81], (10, 1)))
    assert odo.step(Frame(0, 0, points=points, image=image)) is None
    m = odo.step(Frame(1, 100_000_000, points=points, image=image, imu=imu))
    assert m.source == "learned" and m.T_prev_curr.shape == (4, 4) and m.covariance.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(m.covariance) > 0)
    assert set(m.diagnostics["keep_prob"]) == {"lidar", "visual", "imu"}
    # No image and an empty scan: both dropped, no crash.
    m = odo.step(Frame(2, 200_000_000, points=np.zeros((0, 4), np.float32), image=None, imu=imu))
    assert m.diagnostics["keep"]["visual"] is False and m.diagnostics["keep"]["lidar"] is False
    assert m.diagnostics["present"] == {"lidar": False, "visual": False, "imu": True}
    assert np.all(np.isfinite(m.T_prev_curr))


def test_a_dropped_modality_counts_as_missing_in_every_frame():
    """drop_modalities (what bench.frontend_accuracy --drop measures): the camera treated as
    missing gives the motion of frames without images; the IMU (the gyro prior) cannot be dropped."""
    torch.manual_seed(0)
    model = A2do(A2doConfig.compact(**TINY)).eval()
    torch.nn.init.normal_(model.pose_head.weight, std=0.1)
    rng = np.random.default_rng(2)
    points = np.c_[rng.uniform(-30, 30, (3000, 3)), rng.uniform(0, 1, 3000)].astype(np.float32)
    image = rng.integers(0, 255, (60, 100, 3), dtype=np.uint8)
    imu = ImuSamples(np.arange(1, 11) * 10_000_000, rng.normal(size=(10, 3)), rng.normal(size=(10, 3)) + [0, 0, 9.81])
    frames = [Frame(i, i * 100_000_000, points=points, image=image, imu=imu) for i in range(3)]
    blind = [Frame(i, i * 100_000_000, points=points, image=None, imu=imu) for i in range(3)]
    with_camera, without, no_images = (A2doOdometry(model), A2doOdometry(model, drop_modalities=("visual",)), A2doOdometry(model))
    a, b, c = ([o.step(f) for f in fs][-1] for o, fs in ((with_camera, frames), (without, frames), (no_images, blind)))
    np.testing.assert_allclose(b.T_prev_curr, c.T_prev_curr, atol=1e-6)
    assert not np.allclose(a.T_prev_curr, b.T_prev_curr, atol=1e-6)
    assert b.diagnostics["keep"]["visual"] is False and b.diagnostics["present"]["visual"] is False
    with pytest.raises(ValueError, match="unknown modalities to drop: imu"):
        A2doOdometry(model, drop_modalities=("imu",))


def test_streaming_step_equals_the_last_step_of_a_training_window():
    """Inference runs the decoder over the last S - 1 steps from a zero state, as training does."""
    from frontend.projection import frame_inputs

    torch.manual_seed(0)
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).eval()
    odo = A2doOdometry(model, context_steps=3)
    rng = np.random.default_rng(1)
    frames = []
    for i in range(6):
        points = np.c_[rng.uniform(-30, 30, (3000, 3)), rng.uniform(0, 1, 3000)].astype(np.float32)
        imu = ImuSamples(i * 100_000_000 - np.arange(9, -1, -1) * 10_000_000, rng.normal(size=(10, 3)) * 0.5, rng.normal(size=(10, 3)) + [0, 0, 9.81])
        frames.append(Frame(i, i * 100_000_000, points=points, image=rng.integers(0, 255, (60, 100, 3), dtype=np.uint8), imu=imu))
    streamed = [odo.step(f) for f in frames][1:]
    proj = ProjectionConfig(height=cfg.lidar_hw[0], width=cfg.lidar_hw[1])
    inputs, prev = [], None
    for f in frames:
        inputs.append(frame_inputs(f, prev, proj, cfg.rgb_hw, cfg.imu_samples))
        prev = f.stamp_ns
    # The window of the last 3 steps (frames 2..5), stacked as training stacks it.
    w = inputs[2:]

    def pairs(key):
        return torch.stack([torch.cat([a[key], b[key]], 0) for a, b in zip(w[:-1], w[1:])])[None]

    imu = torch.stack([torch.stack([a["imu"], b["imu"]]) for a, b in zip(w[:-1], w[1:])])[None]
    present = torch.stack([a["present"] * b["present"] for a, b in zip(w[:-1], w[1:])])[None]
    rot_prior = torch.tensor(np.array([gyro_rotation_prior(f.imu, p.stamp_ns, f.stamp_ns, None)[0] for p, f in zip(frames[2:-1], frames[3:])]), dtype=torch.float32)[None]
    assert rot_prior.abs().max() > 0.01  # the frames turn, so the prior matters here
    with torch.no_grad():
        out = model(pairs("vertex"), pairs("normal"), pairs("rgb"), imu, present, rot_prior=rot_prior)
    pose = out["pose"][0, -1].double().numpy()
    T = streamed[-1].T_prev_curr
    np.testing.assert_allclose(T[:3, 3], pose[3:], atol=1e-5)
    np.testing.assert_allclose(geometry.so3_log(T[:3, :3]), pose[:3], atol=1e-5)


def test_a_state_only_step_gives_the_full_steps_state_and_nothing_else():
    # A streaming window's earlier steps skip the heads and priors: the same state.
    torch.manual_seed(0)
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).eval()
    x = {k: v[:, 0] for k, v in batch(cfg).items()}  # one step: (B, ...)
    with torch.no_grad():
        feats = model.encode(x["vertex"], x["normal"], x["rgb"], x["imu"])
        present = torch.ones(feats.shape[0], feats.shape[1])
        rot_prior = torch.full((feats.shape[0], 3), 0.01)
        full = model.step(feats, present, rot_prior=rot_prior)
        short = model.step(feats, present, rot_prior=rot_prior, state_only=True)
    assert set(short) == {"state"}
    for a, b in zip(full["state"], short["state"]):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("variant,unused", [("vio", ("vertex", "normal")), ("lio", ("rgb",))])
def test_a_variant_ignores_its_unused_sensor(variant, unused):
    """No information of the unused sensor reaches the features, not even through the token fusion."""
    torch.manual_seed(0)
    cfg = A2doConfig.compact(**TINY, variant=variant)
    model = A2do(cfg).eval()
    x = {k: v[:, 0] for k, v in batch(cfg).items()}  # one step: (B, ...)
    y = dict(x)
    for key in unused:
        y[key] = torch.randn_like(x[key]) * 5
    used = "rgb" if variant == "vio" else "vertex"
    z = dict(x, **{used: x[used] * 3})
    with torch.no_grad():
        a, b, c = (model.encode(d["vertex"], d["normal"], d["rgb"], d["imu"]) for d in (x, y, z))
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)  # the sensor it uses does change them


def test_rotation_is_predicted_as_a_correction_to_the_gyro():
    """The pose head starts at zero, so an untrained model's rotation is the gyro's; a model saved
    before the prior existed rebuilds without it; a prior model without a prior is an error."""
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).eval()
    b = batch(cfg)
    b["rot_prior"] = torch.randn(2, 3, 3) * 0.05
    out = model(**b)
    torch.testing.assert_close(out["pose"][..., :3], b["rot_prior"])
    with pytest.raises(ValueError, match="rot_prior"):
        model(**(b | {"rot_prior": None}))
    old = {k: v for k, v in cfg.as_dict().items() if k != "rotation_prior"}
    assert A2doConfig.from_dict(old).rotation_prior is False


def test_gyro_prior_is_the_rotation_of_a_constant_rate_in_the_body_frame():
    R_body_imu = geometry.so3_exp(np.array([0.0, 0.0, np.pi / 2]))  # IMU x along body y
    stamps_ns = np.arange(1, 11) * 10_000_000
    imu = ImuSamples(stamps_ns, np.tile([0.2, 0.0, 0.0], (10, 1)), np.zeros((10, 3)))
    rotvec, present = gyro_rotation_prior(imu, 0, 100_000_000, R_body_imu)
    assert present
    np.testing.assert_allclose(rotvec, [0.0, 0.02, 0.0], atol=1e-12)
    assert gyro_rotation_prior(imu.select(slice(0, 0)), 0, 100_000_000, R_body_imu)[1] is False


def test_gyro_prior_matches_the_true_rotation_on_kitti(kitti07, oxts07, kitti_gt_poses):
    """On the real KITTI 07 snippet with its OXTS IMU, the prior is within 0.1 degree of the
    ground-truth rotation of every frame (the network only corrects it)."""
    from a2do_slam.config import DatasetConfig
    from a2do_slam.datasets import open_sequence
    from frontend.data import true_relative_motions
    from frontend.imu_prior import sequence_rotation_priors

    seq = open_sequence(kitti07, DatasetConfig(calib_file=str(kitti07 / "calib_with_Tr.txt"), oxts_dir=str(oxts07), gt_file=str(kitti_gt_poses / "07.txt")))
    priors = sequence_rotation_priors(seq)[1:].astype(np.float64)
    truth = true_relative_motions(seq)[:, :3].astype(np.float64)
    errors_deg = [np.degrees(geometry.rotation_angle_rad(geometry.so3_exp(p).T @ geometry.so3_exp(t))) for p, t in zip(priors, truth)]
    assert len(errors_deg) == len(seq) - 1
    assert max(errors_deg) < 0.1, errors_deg


def _trained_looking_checkpoint(path, seed: int):
    """A tiny model whose pose head is not zero (as after training), saved with scale 2."""
    torch.manual_seed(seed)
    cfg = A2doConfig.compact(**TINY)
    model = A2do(cfg).eval()
    torch.nn.init.normal_(model.pose_head.weight, std=0.1)
    save_checkpoint(path, model, 2.0)
    return cfg, model


def test_without_the_rotation_correction_the_rotation_is_the_gyros(tmp_path):
    """Exported with rotation_correction off, a trained-looking model (random pose head) gives the
    gyro's rotation exactly and the same translation as with it on; unknown switches are refused."""
    from frontend.checkpoint import export_checkpoint

    cfg, model = _trained_looking_checkpoint(tmp_path / "trained.pt", seed=1)
    export_checkpoint(tmp_path / "trained.pt", tmp_path / "gyro.pt", {"rotation_correction": False})
    gyro, blob = load_checkpoint(tmp_path / "gyro.pt")
    assert gyro.config.rotation_correction is False and blob["extra"]["export_overrides"] == {"rotation_correction": False}
    b = batch(cfg)
    b["rot_prior"] = torch.randn(2, 3, 3) * 0.05
    with torch.no_grad():
        corrected, plain = model(**b), gyro(**b)
    assert not torch.allclose(corrected["pose"][..., :3], b["rot_prior"])
    torch.testing.assert_close(plain["pose"][..., :3], b["rot_prior"])
    torch.testing.assert_close(plain["pose"][..., 3:], corrected["pose"][..., 3:])
    with pytest.raises(ValueError, match="unknown model config keys"):
        export_checkpoint(tmp_path / "trained.pt", tmp_path / "bad.pt", {"rotation_corection": False})
    export_checkpoint(tmp_path / "gyro.pt", tmp_path / "gyro.pt", {"dropout": 0.1})  # exported again, in place
    again, blob = load_checkpoint(tmp_path / "gyro.pt")
    assert again.config.rotation_correction is False and blob["extra"]["export_overrides"] == {"rotation_correction": False, "dropout": 0.1}


def test_a_half_precision_export_is_half_the_size_and_gives_the_same_motions(tmp_path):
    """float16 weights: the file shrinks to about half, the model loads back in float32 and its
    motions and sigmas differ from the float32 model's by float16 rounding only."""
    from frontend.checkpoint import export_checkpoint

    cfg, model = _trained_looking_checkpoint(tmp_path / "trained.pt", seed=2)
    export_checkpoint(tmp_path / "trained.pt", tmp_path / "full.pt")
    export_checkpoint(tmp_path / "trained.pt", tmp_path / "half.pt", half=True)
    assert (tmp_path / "half.pt").stat().st_size < 0.6 * (tmp_path / "full.pt").stat().st_size
    halved, blob = load_checkpoint(tmp_path / "half.pt")
    assert blob["covariance_scale"] == 2.0
    assert all(p.dtype == torch.float32 for p in halved.parameters())
    assert any(v.dtype == torch.float16 for v in blob["state_dict"].values())
    b = batch(cfg)
    with torch.no_grad():
        ref, out = model(**b), halved(**b)
    assert not torch.equal(ref["pose"], out["pose"])  # the weights were rounded
    torch.testing.assert_close(out["pose"], ref["pose"], rtol=2e-2, atol=2e-3)
    torch.testing.assert_close(out["logvar"], ref["logvar"], rtol=2e-2, atol=2e-2)


def test_the_accuracy_bench_compares_each_degraded_drives_keep_rate_with_clear_noon_of_its_kind():
    """bench.frontend_accuracy's degradation check: the camera in fog and at night, the LiDAR in
    the rain, each drive against the clear noon drive of the same kind; none without a clear drive
    or for a modality the model does not have."""
    from bench.frontend_accuracy import keep_rate_against_clear

    def row(lidar, visual):
        return {"methods": {"m": {"keep_rate": {"lidar": lidar, "visual": visual, "imu": 1.0}}}}

    conditions = {
        "Town05_static_clear_noon": row(1.0, 1.0),
        "Town05_static_foggy_noon": row(1.0, 0.4),
        "Town05_static_rainy_night": row(1.0, 0.0),
        "Town05_dynamic_clear_noon": row(1.0, 0.5),
        "Town05_dynamic_foggy_noon": row(1.0, 0.5),
        "Town05_dynamic_rainy_night": row(0.9, 0.2),
    }
    checks = keep_rate_against_clear(conditions, "m", {"lidar": True, "visual": True, "imu": True})
    assert checks["fog"]["modality"] == "visual" and (checks["fog"]["kept_less_than_clear_noon"], checks["fog"]["of"]) == (1, 2)
    assert [d["keep_rate_clear_noon"] for d in checks["fog"]["drives"]] == [1.0, 0.5]  # each against its own kind
    assert (checks["night"]["kept_less_than_clear_noon"], checks["night"]["of"]) == (2, 2)
    assert checks["rain"]["modality"] == "lidar" and [d["drive"] for d in checks["rain"]["drives"]] == ["Town05_static_rainy_night", "Town05_dynamic_rainy_night"]
    assert checks["rain"]["kept_less_than_clear_noon"] == 1
    assert keep_rate_against_clear({"Town05_static_dense_fog_s1": row(1.0, 0.0)}, "m", {"lidar": True, "visual": True, "imu": True}) is None
    assert set(keep_rate_against_clear(conditions, "m", {"lidar": False, "visual": True, "imu": True})) == {"fog", "night"}  # no LiDAR to drop
    assert keep_rate_against_clear(conditions, "m", {"lidar": False, "visual": False, "imu": True}) is None
    assert keep_rate_against_clear(conditions, "other", {"lidar": True, "visual": True, "imu": True}) is None


def test_the_accuracy_bench_can_move_every_pixel_by_a_grey_level_or_so():
    """bench.frontend_accuracy --image-noise: every pixel moved by at most the given grey levels,
    clipped to 0-255, the same draw for the same seed; nothing changes without it or without an
    image."""
    from bench.frontend_accuracy import with_image_noise

    image = np.full((20, 30, 3), 128, np.uint8)
    image[0, 0] = (0, 255, 7)
    frame = Frame(index=0, stamp_ns=0, image=image)
    noisy = with_image_noise(frame, 1, np.random.default_rng(0))
    delta = noisy.image.astype(int) - image.astype(int)
    assert noisy.image.dtype == np.uint8 and np.abs(delta).max() == 1 and (delta != 0).mean() > 0.5
    assert noisy.image[0, 0, 0] in (0, 1) and noisy.image[0, 0, 1] in (254, 255)  # clipped, not wrapped
    np.testing.assert_array_equal(with_image_noise(frame, 1, np.random.default_rng(0)).image, noisy.image)
    assert np.abs(with_image_noise(frame, 3, np.random.default_rng(1)).image.astype(int) - 128)[1:].max() == 3
    assert with_image_noise(frame, 0, np.random.default_rng(0)) is frame
    blind = Frame(index=0, stamp_ns=0)
    assert with_image_noise(blind, 1, np.random.default_rng(0)) is blind
    np.testing.assert_array_equal(frame.image, image)  # the frame read stays as it was
