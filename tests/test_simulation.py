"""The simulator against its own truth: geometry, timing, IMU, calibration, degradations, bytes."""

from __future__ import annotations

import hashlib
import re
from dataclasses import replace

import numpy as np
import pytest

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.simulation.conditions import CLEAR_NOON, Conditions
from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, SCENARIOS, SUITES, TRAINING_TOWNS
from a2do_slam.simulation.writer import T_CAM0_VELO, build_world, simulate
from a2do_slam.simulation.drive import default_T_body_imu
from frontend.lidar_prior import LidarTranslationPrior


@pytest.fixture(scope="module")
def world():
    return build_world(SCENARIOS["Town05_static_clear_noon"], 120, seed=3)


def scan(world, i, conditions, seed=0):
    stamp = int(world.stamps_ns[i])
    cast = world.cast_at(stamp)
    poses = world.T_world_lidar(stamp + world.lidar.column_offsets_ns())
    return world.lidar.scan(cast, poses, conditions, np.random.default_rng(seed)), cast, poses


def test_lidar_points_lie_on_the_scene_surfaces(world):
    clean = replace(world.lidar.noise, mixed_pixel_probability=0.0, foliage_penetration_m=0.0, foliage_pass_through=0.0)
    lidar = world.lidar
    lidar.noise, saved = clean, lidar.noise
    try:
        (points, times), cast, poses = scan(world, 20, CLEAR_NOON)
    finally:
        lidar.noise = saved
    assert len(points) > 40_000
    # Each point, moved into the world with the pose at its own firing time, is where a ray from
    # the sensor hits the scene: within the 2 cm range noise (4 sigma).
    rng = np.random.default_rng(0)
    pick = rng.choice(len(points), 3000, replace=False)
    column = np.round((times[pick] / lidar.sweep_s + 0.5) * lidar.columns - 0.5).astype(int)
    T = poses[column]
    p_world = np.einsum("nij,nj->ni", T[:, :3, :3], points[pick, :3]) + T[:, :3, 3]
    direction = p_world - T[:, :3, 3]
    distance = np.linalg.norm(direction, axis=1)
    hits = cast(T[:, :3, 3], direction / distance[:, None])
    assert np.mean(np.abs(hits.range_m - distance) < 0.08) > 0.99


def test_noise_free_imu_reproduces_ground_truth(world):
    imu, _, _ = world.drive.imu(100.0, default_T_body_imu(), noise=None)
    T_body_imu = default_T_body_imu()
    n = 1001  # 10 s
    body = world.drive.poses(imu.stamps_ns[:n]).poses_T_world_body
    gt = body @ T_body_imu
    R, p = gt[0, :3, :3].copy(), gt[0, :3, 3].copy()
    # The IMU's velocity at its lever arm: v_imu = v_body + R_world_body (w_body x r_body).
    omega_body = T_body_imu[:3, :3] @ imu.gyro_rad_s[0]
    v = world.drive.velocities_world(imu.stamps_ns[:1])[0] + body[0, :3, :3] @ np.cross(omega_body, T_body_imu[:3, 3])
    g = np.array([0.0, 0.0, -9.81])
    dt = 0.01
    for i in range(n - 1):
        w = 0.5 * (imu.gyro_rad_s[i] + imu.gyro_rad_s[i + 1])
        R1 = R @ geometry.so3_exp(w * dt)
        a0, a1 = R @ imu.accel_m_s2[i] + g, R1 @ imu.accel_m_s2[i + 1] + g
        p = p + v * dt + 0.25 * (a0 + a1) * dt * dt
        v = v + 0.5 * (a0 + a1) * dt
        R = R1
    assert np.linalg.norm(p - gt[n - 1, :3, 3]) < 0.05
    assert np.degrees(geometry.rotation_angle_rad(R.T @ gt[n - 1, :3, :3])) < 0.05


def test_the_first_sweep_moves_like_the_others(world):
    """The first scan's early columns fire before t = 0, while the car already rolls: aligned
    with the next scan it gives the true motion, as later steps do (a sweep that stood still for
    its first half made the first step 0.1-0.4 m short on every drive; here 0.10 m)."""
    T_world_body = world.drive.poses(world.stamps_ns[:4]).poses_T_world_body
    behind = world.drive.poses(world.stamps_ns[:1] - 50_000_000).poses_T_world_body[0]
    speed_m_s = np.linalg.norm(world.drive.velocities_world(world.stamps_ns[:1])[0])
    assert speed_m_s > 2.0  # drives start rolling
    assert np.linalg.norm(T_world_body[0, :3, 3] - behind[:3, 3]) == pytest.approx(0.05 * speed_m_s, rel=0.02)
    prior = LidarTranslationPrior(world.lidar.model)
    errors_m = []
    for i in range(4):
        (points, _), _, _ = scan(world, i, CLEAR_NOON)
        T_prev_curr = geometry.relative(T_world_body[max(i - 1, 0)][None], T_world_body[i][None])[0]
        t = prior.step(points, geometry.so3_log(T_prev_curr[:3, :3]))[:3]
        if i > 0:
            errors_m.append(np.linalg.norm(t - T_prev_curr[:3, 3]))
    assert max(errors_m) < 0.01, errors_m


def test_lidar_projects_onto_the_rendered_depth(world):
    (points, times), cast, _ = scan(world, 25, CLEAR_NOON)
    frame = world.render_frame(25, np.random.default_rng(1))
    depth = frame["depth"]
    K = world.camera.intrinsics.K
    front = np.abs(times) < 0.004  # fired within 4 ms of the camera's exposure
    p_cam = geometry.transform_points(T_CAM0_VELO, points[front, :3].astype(np.float64))
    p_cam = p_cam[p_cam[:, 2] > 2.0]
    uv = (K @ p_cam.T).T
    u, v = (uv[:, 0] / uv[:, 2]).astype(int), (uv[:, 1] / uv[:, 2]).astype(int)
    inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    assert inside.sum() > 500
    d_lidar = np.linalg.norm(p_cam[inside], axis=1)
    d_cam = depth[v[inside], u[inside]]
    assert np.median(np.abs(d_lidar - d_cam)) < 0.05
    assert np.mean(np.abs(d_lidar - d_cam) < 0.3) > 0.85


def _linear(image):
    return (image.astype(np.float64) / 255.0) ** 2.2


def test_fog_follows_koschmieder_and_hahner(world):
    beta = 0.03
    cast = world.cast_at(int(world.stamps_ns[30]))
    T_cam = world.T_world_lidar(world.stamps_ns[30:31])[0] @ geometry.inverse(T_CAM0_VELO)
    clear, depth = world.camera.render(cast, T_cam, CLEAR_NOON, np.random.default_rng(0))
    fog, _ = world.camera.render(cast, T_cam, Conditions(fog_beta_per_m=beta), np.random.default_rng(0))
    lum_clear, lum_fog = _linear(clear).mean(axis=2), _linear(fog).mean(axis=2)
    # Contrast (std of linear luminance) within a depth band shrinks by t = exp(-beta d).
    for lo, hi in ((8, 12), (20, 30)):
        band = (depth > lo) & (depth < hi)
        assert band.sum() > 2000
        ratio = lum_fog[band].std() / lum_clear[band].std()
        assert ratio == pytest.approx(np.exp(-beta * depth[band].mean()), rel=0.2)
    (clear_pts, _), _, _ = scan(world, 30, CLEAR_NOON)
    (fog_pts, _), _, _ = scan(world, 30, Conditions(fog_beta_per_m=beta))
    r_clear, r_fog = np.linalg.norm(clear_pts[:, :3], axis=1), np.linalg.norm(fog_pts[:, :3], axis=1)
    assert (r_fog > 40).sum() < 0.5 * (r_clear > 40).sum()  # far returns vanish
    assert airborne(fog_pts) > airborne(clear_pts) + 2000  # backscatter from the fog near the sensor


def airborne(points) -> int:
    """Returns within 12 m that float at least 0.7 m above the street (the LiDAR is at 1.73 m)."""
    r = np.linalg.norm(points[:, :3], axis=1)
    return int(((r < 12) & (points[:, 2] > -1.0)).sum())


def short_of_surface(world, points, times, poses, cast) -> int:
    """Returns at least 0.5 m in front of the surface their ray hits: drops, fog, not the scene."""
    column = np.round((times / world.lidar.sweep_s + 0.5) * world.lidar.columns - 0.5).astype(int)
    T = poses[column]
    d = np.einsum("nij,nj->ni", T[:, :3, :3], points[:, :3].astype(np.float64))
    r = np.linalg.norm(d, axis=1)
    hits = cast(T[:, :3, 3], d / r[:, None])
    return int((r < hits.range_m - 0.5).sum())


def test_rain_adds_spurious_returns_and_night_darkens(world):
    (clear_pts, clear_t), cast, poses = scan(world, 30, CLEAR_NOON)
    (rain_pts, rain_t), _, _ = scan(world, 30, Conditions(rain=1.0))
    spurious_clear = short_of_surface(world, clear_pts, clear_t, poses, cast)
    spurious_rain = short_of_surface(world, rain_pts, rain_t, poses, cast)
    assert spurious_rain > spurious_clear + 1000
    cast = world.cast_at(int(world.stamps_ns[30]))
    T_cam = world.T_world_lidar(world.stamps_ns[30:31])[0] @ geometry.inverse(T_CAM0_VELO)
    noon, _ = world.camera.render(cast, T_cam, CLEAR_NOON, np.random.default_rng(0))
    night, _ = world.camera.render(cast, T_cam, Conditions(night=1.0), np.random.default_rng(0), world.street_lights)
    assert night.mean() < noon.mean() / 5


def test_written_drive_is_consistent_and_reproducible(tmp_path):
    scenario = SCENARIOS["Town05_dynamic_foggy_noon"]
    a = simulate(scenario, 4, 7, tmp_path / "a", workers=2)
    b = simulate(scenario, 4, 7, tmp_path / "b", workers=1)  # the same bytes whatever the workers
    c = simulate(scenario, 4, 8, tmp_path / "c")

    def digest(folder):
        return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}

    assert digest(a) == digest(b)
    assert digest(a) != digest(c)
    seq = open_sequence(a, DatasetConfig())
    assert len(seq) == 4 and seq.ground_truth is not None and seq.imu is not None
    np.testing.assert_array_equal(seq.ground_truth.stamps_ns, seq.stamps_ns)
    assert seq.imu.rate_hz == pytest.approx(100.0)
    assert seq.imu.stamps_ns[0] == seq.stamps_ns[0] and seq.imu.stamps_ns[-1] >= seq.stamps_ns[-1]
    assert all(len(seq[i].imu) == 10 for i in range(1, 4))
    frame = seq[2]
    assert frame.point_times_s is not None and np.ptp(frame.point_times_s) > 0.09
    assert frame.image.shape == (376, 1241, 3)
    # The GT moves the way the vehicle drives: forward along the LiDAR's x.
    step = geometry.relative(seq.ground_truth.poses_T_world_body[0], seq.ground_truth.poses_T_world_body[3])[:3, 3]
    assert step[0] > 0.9 * np.linalg.norm(step) > 0.5


def test_lidar_only_drive(tmp_path):
    path = simulate(SCENARIOS["Town03_static_clear_noon"], 3, 1, tmp_path / "lidar", camera=False)
    assert not (path / "image_2").exists()
    seq = open_sequence(path, DatasetConfig())
    assert len(seq) == 3 and seq[1].image is None and len(seq[1].points) > 10_000


def test_a_drive_rendered_with_the_pandar_xt32_reads_back_as_one(tmp_path):
    from a2do_slam.datasets.lidar_fov import scan_elevations
    from a2do_slam.simulation.provenance import render_mismatch
    from a2do_slam.types import PANDAR_XT32

    path = simulate(SCENARIOS["Town03_static_clear_noon"], 3, 1, tmp_path / "xt32", camera=False, lidar_sensor="pandar_xt32")
    seq = open_sequence(path, DatasetConfig())
    assert seq.calibration.lidar == PANDAR_XT32
    elevations = scan_elevations(seq[1].points, PANDAR_XT32)
    assert elevations.share_outside == 0.0 and elevations.high_deg > 10.0  # the upper beams, which an HDL-64E lacks
    hdl = simulate(SCENARIOS["Town03_static_clear_noon"], 3, 1, tmp_path / "hdl", camera=False)
    assert len(seq[1].points) < 0.6 * len(open_sequence(hdl, DatasetConfig())[1].points)  # half the beams
    assert render_mismatch(path, 3, 1, lidar_sensor="hdl64e") == "rendered with the LiDAR pandar_xt32, not hdl64e"
    assert render_mismatch(hdl, 3, 1, lidar_sensor="hdl64e") is None
    assert render_mismatch(path, 3, 1) is None  # not asked
    import json

    from a2do_slam.errors import DataError

    description = json.loads((path / "scenario.json").read_text())
    (path / "scenario.json").write_text(json.dumps({**description, "lidar": {"channels": 32}}))
    with pytest.raises(DataError, match=r"scenario.json: 'lidar' is no LiDAR model"):
        open_sequence(path, DatasetConfig())
    with pytest.raises(ValueError, match="unknown LiDAR sensor 'os1'"):
        simulate(SCENARIOS["Town03_static_clear_noon"], 3, 1, tmp_path / "x", lidar_sensor="os1")


def test_presets_hold_out_one_town():
    assert HELD_OUT_TOWN == "Town05" and HELD_OUT_TOWN not in TRAINING_TOWNS
    for town in TRAINING_TOWNS + (HELD_OUT_TOWN,):
        for dyn in ("static", "dynamic"):
            for weather in ("clear_noon", "foggy_noon", "rainy_night"):
                assert f"{town}_{dyn}_{weather}" in SCENARIOS
    assert any(name.endswith("long_drive") for name in SCENARIOS)
    # The training towns in the held-out town's dense fogs, where settings are chosen for them.
    choice, test = SUITES["training-dense-fog-severity"], SUITES["dense-fog"]
    assert {SCENARIOS[n].town for n in choice} == set(TRAINING_TOWNS)
    betas = lambda names: sorted({SCENARIOS[n].constant.fog_beta_per_m for n in names})  # noqa: E731
    assert betas(choice) == betas(test) and len(betas(test)) == 3
    # Downpours only in the training towns: heavy rain, then rain that breaks the LiDAR midway.
    downpours = SUITES["training-downpour"] + SUITES["validation-downpour"]
    assert {SCENARIOS[n].town for n in SUITES["training-downpour"]} == set(TRAINING_TOWNS)
    assert HELD_OUT_TOWN not in {SCENARIOS[n].town for n in downpours}
    timeline = SCENARIOS[downpours[0]].timeline(15.0)
    assert timeline.at(1.0).rain == 1.0 and timeline.at(8.0).rain == 3.5 and timeline.at(14.0).rain == 1.0


def test_a_cast_over_several_scenes_keeps_the_nearest_hit():
    """Town plus moving cars in one cast: per ray the nearer of the two scenes' own hits, with
    that scene's material and object, and unit normals that face the ray."""
    from a2do_slam.simulation.raycast import cast_scenes

    dyn_world = build_world(SCENARIOS["Town05_dynamic_clear_noon"], 20, seed=0)
    stamp = int(dyn_world.stamps_ns[10])
    cars = dyn_world.traffic.scene_at(stamp)
    origin = dyn_world.T_world_lidar(np.array([stamp]))[0][:3, 3]
    # Rays all around the sensor, near the horizon.
    d = np.random.default_rng(0).normal(size=(200_000, 3)) * [1.0, 1.0, 0.1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(origin, d.shape)
    both = cast_scenes([dyn_world.scene, cars], o, d)
    town, car = dyn_world.scene.cast(o, d), cars.cast(o, d)
    assert np.array_equal(both.range_m, np.minimum(town.range_m, car.range_m))
    from_car = car.range_m < town.range_m
    assert from_car.sum() > 0 and (~from_car & both.hit).sum() > 0
    assert np.array_equal(both.material[from_car], car.material[from_car])
    assert np.array_equal(both.object_id[~from_car], town.object_id[~from_car])
    hit = both.hit
    assert np.allclose(np.linalg.norm(both.normal[hit], axis=1), 1.0, atol=1e-5)
    assert np.all(np.sum(both.normal[hit] * d[hit], axis=1) <= 1e-6)


def test_ctrl_c_while_rendering_leaves_the_drive_there_as_it_was_and_says_so(tmp_path):
    import json
    import signal
    import subprocess
    import sys

    from tests.conftest import restore_sigint, wait_until

    out = simulate(SCENARIOS["Town01_static_clear_noon"], 3, 1, tmp_path / "drive", workers=1, camera=False)
    before = {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    cmd = [sys.executable, "-m", "a2do_slam.cli", "simulate", "--frames", "400", "--out", str(out), "--no-camera", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore_sigint)
    partial = tmp_path / "drive.partial" / "velodyne"
    wait_until(proc, lambda: partial.is_dir() and len(list(partial.iterdir())) >= 5)
    assert proc.poll() is None, "the render ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in stderr and "wrote" not in stdout
    assert re.search(rf"interrupted after (\d+) of 400 frames of demo; {out} as it was \(the frames so far in drive.partial", stderr), stderr
    assert {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    assert json.loads((out / "scenario.json").read_text())["frames"] == 3
