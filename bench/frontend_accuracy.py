"""Accuracy of the learned odometry on the held-out town, six conditions (`a2do-slam simulate
--suite heldout`), against constant-velocity and IMU-only dead reckoning. Per condition: t_rel /
r_rel (KITTI devkit) and APE of each model's composed motions; the temporal filter's keep rate
per modality (whole drive and the denser stretch midway); coverage of the relative-translation
errors by the predicted 1-sigma and 2-sigma bounds (pooled over x, y, z, and at 1 sigma per
axis, since the pooled share can hide one axis too narrow and another too wide); with --drop,
the same model with one modality treated as missing (what that modality is worth in each
condition); for a model that fuses the LiDAR's and the camera's priors, the LiDAR's mean share of
each axis; and each model's keep rate of the camera in fog and at night and of the LiDAR in the
rain against the clear noon drive of the same kind (degradation handling that shows in the
filter's decisions). With --image-noise, every image perturbed by a few grey levels (how much the
figures of models that read the camera depend on its last bits). Prints JSON.

    .venv/bin/python -m bench.frontend_accuracy [--data data/sim/heldout] [--model lvio=PATH ...] [--drop vio=visual]
    .venv/bin/python -m bench.frontend_accuracy --suite robustness --data data/sim/robustness  # keep rates over severity
    .venv/bin/python -m bench.frontend_accuracy --suite dense-fog --data data/sim/dense-fog  # where the road prior gives way
    .venv/bin/python -m bench.frontend_accuracy --model vio=frontend/models/a2do_compact_vio.pt --image-noise 1  # the images' last bits

Baselines start from the true initial state: constant velocity repeats the first true motion;
gyro + constant velocity takes each step's rotation from the gyro (the network's prior) and
repeats the first true translation; gyro + LiDAR prior takes the translation of the LiDAR
alignment instead (the priors alone, without the network's correction; from the first model
that has the translation prior, of models exported without the rotation correction); gyro +
camera prior the translation of the camera's road alignment (zero where it failed);
IMU-only integrates the noisy, biased IMU from the true pose and velocity, with gravity's
direction in the ground-truth frame fitted from the ground truth and the accelerometer.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import gtsam
import numpy as np

from a2do_slam import geometry
from a2do_slam.config import SmootherConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.metrics import evaluate
from a2do_slam.simulation.provenance import read_description
from a2do_slam.simulation.scenarios import SCENARIOS, SUITES
from a2do_slam.trajectory import Trajectory
from backend.imu import ImuIntegrator, preintegration_params
from frontend.imu_prior import sequence_rotation_priors
from frontend.model import MODALITIES
from frontend.odometry import A2doOdometry

MODEL_DIR = Path(__file__).resolve().parents[1] / "frontend" / "models"
COVERAGE_BAND_1SIGMA = (0.60, 0.76)  # the share of errors inside 1 sigma that counts as calibrated
COVERAGE_BAND_2SIGMA = (0.85, 0.99)


def compose(T0: np.ndarray, motions: list[np.ndarray]) -> np.ndarray:
    poses = [T0]
    for M in motions:
        poses.append(poses[-1] @ M)
    return np.array(poses)


def gravity_in_world(seq, poses: np.ndarray) -> np.ndarray:
    """g in the ground-truth frame: mean over frames of a_world - R_world_imu f_imu."""
    stamps_s = seq.stamps_ns[: len(poses)] * 1e-9
    p = poses[:, :3, 3]
    acc_world = (p[2:] - 2 * p[1:-1] + p[:-2]) / np.diff(stamps_s)[:-1, None] ** 2
    T_body_imu = seq.calibration.T_body_imu
    g = []
    for k in range(1, len(poses) - 1):
        imu = seq.imu.between(int(seq.stamps_ns[k - 1]), int(seq.stamps_ns[k + 1]))
        if len(imu) == 0:
            continue
        R_world_imu = poses[k, :3, :3] @ T_body_imu[:3, :3]
        g.append(acc_world[k - 1] - R_world_imu @ imu.accel_m_s2.mean(axis=0))
    return np.mean(g, axis=0)


def imu_dead_reckoning(seq, poses: np.ndarray) -> np.ndarray:
    g_world = gravity_in_world(seq, poses)
    base = preintegration_params(seq.calibration.imu_noise, seq.calibration.T_body_imu, SmootherConfig())
    params = gtsam.PreintegrationCombinedParams(g_world)
    params.setGyroscopeCovariance(base.getGyroscopeCovariance())
    params.setAccelerometerCovariance(base.getAccelerometerCovariance())
    params.setIntegrationCovariance(base.getIntegrationCovariance())
    params.setBodyPSensor(gtsam.Pose3(seq.calibration.T_body_imu))
    dt = (seq.stamps_ns[1] - seq.stamps_ns[0]) * 1e-9
    v0 = (poses[1, :3, 3] - poses[0, :3, 3]) / dt
    state = gtsam.NavState(gtsam.Pose3(poses[0]), v0)
    bias = gtsam.imuBias.ConstantBias()
    integrator = ImuIntegrator(params, bias)
    integrator.add(seq.imu.between(None, int(seq.stamps_ns[0])))
    out = [poses[0]]
    for k in range(1, len(poses)):
        integrator.reset(bias)
        integrator.add(seq.imu.between(int(seq.stamps_ns[k - 1]), int(seq.stamps_ns[k])))
        integrator.close_interval(int(seq.stamps_ns[k]))
        state = integrator.pim.predict(state, bias)
        out.append(state.pose().matrix())
    return np.array(out)


def gyro_constant_velocity(seq, T0: np.ndarray, first_motion: np.ndarray, frames: int) -> np.ndarray:
    """The network's rotation prior alone: the gyro's rotation each step, the first true
    translation (in the body frame) repeated."""
    priors = sequence_rotation_priors(seq)[1:frames]
    return compose(T0, [geometry.make_pose(geometry.so3_exp(p.astype(np.float64)), first_motion[:3, 3]) for p in priors])


def with_image_noise(frame, grey_levels: int, rng: np.random.Generator):
    """The frame with every pixel of its image moved by a whole number of grey levels drawn
    uniformly from [-grey_levels, grey_levels] (clipped to 0-255): how much a figure moves with
    images that differ in their last bits (another machine's render, another codec)."""
    if not grey_levels or frame.image is None:
        return frame
    noisy = frame.image.astype(np.int16) + rng.integers(-grey_levels, grey_levels + 1, size=frame.image.shape)
    return dataclasses.replace(frame, image=np.clip(noisy, 0, 255).astype(np.uint8))


def run_models(odometries: dict[str, A2doOdometry], seq, frames: int, image_noise: int = 0, seed: int = 0) -> dict[str, dict]:
    """Every model over the same frames (each frame read once; with `image_noise`, its image
    perturbed once, the same for every model)."""
    rng = np.random.default_rng(seed)
    rows = {
        name: {"motions": [], "keep": [], "keep_prob": [], "sigma_t": [], "prior_taken": [], "prior_motions": [], "visual_prior_motions": [], "lidar_weight": []}
        for name in odometries
    }
    for odometry in odometries.values():
        odometry.use_calibration(seq.calibration)
    for i in range(frames):
        frame = with_image_noise(seq[i], image_noise, rng)
        for name, odometry in odometries.items():
            m = odometry.step(frame)
            if m is None:
                continue
            r = rows[name]
            r["motions"].append(m.T_prev_curr)
            r["keep"].append([m.diagnostics["keep"][k] for k in MODALITIES])
            r["keep_prob"].append([m.diagnostics["keep_prob"][k] for k in MODALITIES])
            r["sigma_t"].append(np.sqrt(np.diag(m.covariance)[3:]))
            r["prior_taken"].append(m.diagnostics["prior_taken"])
            if "lidar_weight" in m.diagnostics:  # a model that fuses the two priors: the LiDAR's share per axis
                r["lidar_weight"].append(m.diagnostics["lidar_weight"])
            if "lidar_prior" in m.diagnostics:  # the priors alone: the gyro's rotation, the LiDAR's translation
                r["prior_motions"].append(geometry.make_pose(m.T_prev_curr[:3, :3], m.diagnostics["lidar_prior"]["t_m"]))
            if "visual_prior" in m.diagnostics:  # the gyro's rotation, the camera's translation (zero where it failed)
                r["visual_prior_motions"].append(geometry.make_pose(m.T_prev_curr[:3, :3], m.diagnostics["visual_prior"]["t_m"]))
    for r in rows.values():
        for key in ("keep", "keep_prob", "sigma_t", "prior_taken", "lidar_weight"):
            r[key] = np.array(r[key], dtype=float)
    return rows


# Which modality's keep rate a degradation should lower (the camera's in fog and at night, the
# LiDAR's in the rain), each drive against the clear noon drive of the same kind (static or
# dynamic) in the same suite.
DEGRADATION_MODALITY = (("fog", "visual"), ("night", "visual"), ("rain", "lidar"))


def keep_rate_against_clear(conditions: dict[str, dict], model: str, uses: dict[str, bool]) -> dict[str, dict] | None:
    """Per degradation (fog, night, rain: the drives whose name holds it), each drive's keep rate
    of the modality that degradation should make the model drop, beside that of the clear noon
    drive of the same kind, and how many of the drives keep it less. uses: which modalities the
    model has (a VIO has no LiDAR to drop). None where the suite has no clear noon drive (dense
    fog) or the model has none of those modalities."""
    dynamic = lambda name: SCENARIOS[name].dynamic  # noqa: E731 the drive's kind
    clear = {dynamic(name): row for name, row in conditions.items() if SCENARIOS[name].weather == "clear_noon"}
    if not clear:
        return None
    out = {}
    for degradation, modality in DEGRADATION_MODALITY:
        if not uses[modality]:
            continue
        drives = []
        for name, row in conditions.items():
            reference = clear.get(dynamic(name))
            if degradation not in name or reference is None or model not in row["methods"]:
                continue
            keep, keep_clear = row["methods"][model]["keep_rate"][modality], reference["methods"][model]["keep_rate"][modality]
            drives.append({"drive": name, "keep_rate": keep, "keep_rate_clear_noon": keep_clear})
        if drives:
            lower = sum(d["keep_rate"] < d["keep_rate_clear_noon"] for d in drives)
            out[degradation] = {"modality": modality, "drives": drives, "kept_less_than_clear_noon": lower, "of": len(drives)}
    return out or None


def scores(traj_ref: Trajectory, poses: np.ndarray) -> dict:
    m = evaluate(traj_ref, Trajectory(poses, traj_ref.stamps_ns), "se3")
    return {"t_rel_pct": m["t_rel_pct"], "r_rel_deg_per_100m": m["r_rel_deg_per_100m"], "ape_rmse_m": m["ape_rmse_m"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--suite", default="heldout", choices=("heldout", "robustness", "dense-fog"),
        help="the six conditions, one degradation at three severities, or fog denser than the six conditions'",
    )
    parser.add_argument("--data", default="data/sim/heldout")
    parser.add_argument("--model", action="append", default=[], help="name=checkpoint (default: every frontend/models/a2do_compact_*.pt)")
    parser.add_argument(
        "--drop", action="append", default=[],
        help="name=modality: also run that model with the modality treated as missing (as name-without-modality), repeatable",
    )
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument(
        "--image-noise", type=int, default=0, metavar="GREY_LEVELS",
        help="move every pixel by up to this many grey levels at random (seeded per drive): how much the figures depend on the images' last bits",
    )
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if not 0 <= args.image_noise <= 255:
        parser.error(f"--image-noise takes 0-255 grey levels, got {args.image_noise}")
    models = dict(m.split("=", 1) for m in args.model) or {p.stem.split("_")[-1]: str(p) for p in sorted(MODEL_DIR.glob("a2do_compact_*.pt"))}
    odometries = {name: A2doOdometry.from_checkpoint(path, args.device, per_step=True) for name, path in models.items()}
    for item in args.drop:  # what a modality is worth: the same model without it
        name, modality = item.split("=", 1)
        odometries[f"{name}-without-{modality}"] = A2doOdometry.from_checkpoint(models[name], args.device, per_step=True, drop_modalities=(modality,))
    results = {"models": models, "image_noise_grey_levels": args.image_noise, "conditions": {}}
    for name in SUITES[args.suite]:
        seq = open_sequence(Path(args.data) / name)
        frames = min(len(seq), args.frames or len(seq))
        poses = seq.ground_truth.interpolate(seq.stamps_ns[:frames]).poses_T_world_body
        traj_ref = Trajectory(poses, seq.stamps_ns[:frames])
        true_rel = geometry.relative(poses[:-1], poses[1:])
        description = read_description(Path(args.data) / name)
        peak = description["timeline"]["segments"][0] if description["timeline"]["segments"] else None
        t_s = seq.stamps_ns[1:frames] * 1e-9
        in_peak = (t_s >= peak["start_s"] + peak["ramp_s"]) & (t_s <= peak["end_s"]) if peak else np.zeros_like(t_s, bool)
        row = {"frames": frames, "path_length_m": traj_ref.path_length_m, "provenance": seq.provenance, "methods": {}}
        row["methods"]["constant_velocity"] = scores(traj_ref, compose(poses[0], [true_rel[0]] * (frames - 1)))
        row["methods"]["imu_only"] = scores(traj_ref, imu_dead_reckoning(seq, poses))
        row["methods"]["gyro_constant_velocity"] = scores(traj_ref, gyro_constant_velocity(seq, poses[0], true_rel[0], frames))
        for model_name, out in run_models(odometries, seq, frames, args.image_noise, seed=len(results["conditions"])).items():
            if out["prior_motions"] and "gyro_lidar_prior" not in row["methods"]:
                row["methods"]["gyro_lidar_prior"] = scores(traj_ref, compose(poses[0], out["prior_motions"]))
            if out["visual_prior_motions"] and "gyro_visual_prior" not in row["methods"] and len(out["visual_prior_motions"]) == frames - 1:
                row["methods"]["gyro_visual_prior"] = scores(traj_ref, compose(poses[0], out["visual_prior_motions"]))
            s = scores(traj_ref, compose(poses[0], out["motions"]))
            err_t = np.abs(np.array([geometry.relative(M_true, M)[:3, 3] for M_true, M in zip(true_rel, out["motions"])]))
            s["coverage_1sigma"] = float(np.mean(err_t <= out["sigma_t"]))
            s["coverage_2sigma"] = float(np.mean(err_t <= 2 * out["sigma_t"]))
            s["coverage_1sigma_axis"] = np.mean(err_t <= out["sigma_t"], axis=0).round(3).tolist()  # x, y, z
            s["keep_rate"] = dict(zip(MODALITIES, out["keep"].mean(axis=0).round(4).tolist()))
            s["keep_prob_mean"] = dict(zip(MODALITIES, out["keep_prob"].mean(axis=0).round(4).tolist()))
            s["prior_taken_rate"] = round(float(out["prior_taken"].mean()), 4)  # steps whose translation is a prior's (LiDAR or camera)
            if len(out["lidar_weight"]):  # mean over the steps, per axis (x, y, z)
                s["lidar_weight_mean"] = out["lidar_weight"].mean(axis=0).round(3).tolist()
            if in_peak.any():
                s["keep_rate_dense_stretch"] = dict(zip(MODALITIES, out["keep"][in_peak].mean(axis=0).round(4).tolist()))
            row["methods"][model_name] = s
        results["conditions"][name] = row
        print(json.dumps({name: row}), flush=True)
    summary = {}
    for method in next(iter(results["conditions"].values()))["methods"]:
        rows = [r["methods"][method] for r in results["conditions"].values()]

        def mean(key):
            values = [r[key] for r in rows if r.get(key) is not None]
            return float(np.mean(values)) if values else None

        summary[method] = {"mean_t_rel_pct": mean("t_rel_pct"), "mean_r_rel_deg_per_100m": mean("r_rel_deg_per_100m"), "mean_ape_rmse_m": mean("ape_rmse_m")}
    results["summary"] = summary
    # Degradation handling: the keep rate of the camera in fog and at night, of the LiDAR in the rain.
    keep_checks = {name: keep_rate_against_clear(results["conditions"], name, o.model.config.uses) for name, o in odometries.items()}
    results["keep_rate_against_clear_noon"] = {name: c for name, c in keep_checks.items() if c is not None}
    conds = list(results["conditions"].values())
    if "lvio" in models:
        t = lambda r, m: r["methods"][m]["t_rel_pct"]  # noqa: E731
        # Counted over the drives long enough for t_rel (at least 100 m).
        rated = lambda *ms: [r for r in conds if all(t(r, m) is not None for m in ms)]  # noqa: E731
        checks = {"conditions_with_t_rel": len(rated("lvio"))}
        if "vio" in models and "lio" in models:
            checks["lvio_no_worse_than_best_of_vio_lio"] = sum(t(r, "lvio") <= min(t(r, "vio"), t(r, "lio")) for r in rated("lvio", "vio", "lio"))
        for base in ("constant_velocity", "imu_only"):
            checks[f"lvio_at_least_twice_as_accurate_as_{base}"] = sum(2 * t(r, "lvio") <= t(r, base) for r in rated("lvio", base))
        # The confidence goal: 60-76 % of the errors inside 1 sigma and 85-99 % inside 2 sigma.
        cover = [r["methods"]["lvio"] for r in conds]
        checks["lvio_coverage_inside_both_bands"] = sum(
            COVERAGE_BAND_1SIGMA[0] <= c["coverage_1sigma"] <= COVERAGE_BAND_1SIGMA[1] and COVERAGE_BAND_2SIGMA[0] <= c["coverage_2sigma"] <= COVERAGE_BAND_2SIGMA[1]
            for c in cover
        )
        checks["conditions"] = len(conds)
        results["checks"] = checks
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
