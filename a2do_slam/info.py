"""`a2do-slam info`: what a dataset holds, as a dict (for --json) or a few readable lines."""

from __future__ import annotations

import dataclasses

import numpy as np

from a2do_slam.datasets.gyro_bias import MAX_REFERENCE_SPEED_M_S
from a2do_slam.datasets.imu_gaps import imu_gaps
from a2do_slam.datasets.imu_noise import MIN_STREAM_RATE_HZ, NOISE_TAKEN_RATIO, SENSORS, deviation_noise, stream_noise
from a2do_slam.datasets.standstill import find_standstill
from a2do_slam.datasets.lidar_fov import ScanElevations, fov_mismatch, scan_elevations
from a2do_slam.types import LidarModel, Sequence

MAX_SAMPLED_FRAMES = 10
HINT_RATE_DEG_S = 1.0  # a mean rate over the first second above this is a bias worth removing, if at rest


BODY_DESCRIPTIONS = {
    "lidar": "the LiDAR",
    "camera": "the camera (x right, y down, z forward; the learned odometry runs in a car's frame at it)",
    "calibration": "the one the calibration's extrinsics are given in (no LiDAR scans; KITTI: the Velodyne's, through Tr)",
}


def body_frame(seq: Sequence) -> str:
    """What the trajectories' body frame is: 'lidar', 'camera' (a frame with a camera's axes) or
    'calibration' (the frame the calibration's extrinsics are given in)."""
    from frontend.network_frame import body_is_camera

    cal = seq.calibration
    if cal.lidar is not None:
        return "lidar"
    return "camera" if body_is_camera(cal.T_body_cam) else "calibration"


def summarize_sequence(seq: Sequence) -> dict:
    """Frames, sensors, image size, points per scan (sampled), IMU rate, ground truth."""
    n = len(seq)
    sample = np.unique(np.linspace(0, n - 1, min(n, MAX_SAMPLED_FRAMES)).round().astype(int))
    points_per_scan = []
    image_size = None
    dropped = 0
    elevations = None  # of the first sampled scan, against the calibration's LiDAR model
    for i in sample:
        frame = seq[int(i)]
        if frame.points is not None:
            points_per_scan.append(len(frame.points))
            dropped += frame.dropped_points
            if elevations is None and seq.calibration.lidar is not None:
                elevations = scan_elevations(frame.points, seq.calibration.lidar)
        if frame.image is not None and image_size is None:
            image_size = [int(frame.image.shape[1]), int(frame.image.shape[0])]
    duration_s = float((seq.stamps_ns[-1] - seq.stamps_ns[0]) / 1e9) if n > 1 else 0.0
    imu = seq.imu
    gt = seq.ground_truth
    return {
        "name": seq.name,
        "reader": type(seq).__name__,
        "frames": n,
        "duration_s": duration_s,
        "frame_rate_hz": (n - 1) / duration_s if duration_s > 0 else None,
        "sensors": {"lidar": seq.has_lidar, "camera": seq.has_camera, "imu": imu is not None and len(imu) > 0},
        "body": body_frame(seq),
        "image_size": image_size,
        "points_per_scan": None
        if not points_per_scan
        else {
            "mean": float(np.mean(points_per_scan)),
            "min": int(np.min(points_per_scan)),
            "max": int(np.max(points_per_scan)),
            "sampled_frames": len(points_per_scan),
            "dropped_non_finite": int(dropped),
            "elevations": None if elevations is None else elevations.as_dict(),
        },
        "lidar_model": None if seq.calibration.lidar is None else dataclasses.asdict(seq.calibration.lidar),
        "imu_rate_hz": imu.rate_hz if imu is not None and len(imu) > 1 else None,
        "imu_samples": len(imu) if imu is not None else 0,
        "imu_first_second": _imu_first_second(imu, int(seq.stamps_ns[0])) if imu is not None and n else None,
        "imu_gaps": _imu_gaps(imu, seq.stamps_ns) if n else None,
        "standstill": _standstill(seq) if imu is not None and len(imu) and n else None,
        "imu_noise": {
            "calibration": dataclasses.asdict(seq.calibration.imu_noise),
            "stream": _stream_noise(imu, seq.stamps_ns) if imu is not None and n else None,
        },
        "ground_truth": None
        if gt is None
        else {"poses": len(gt), "path_length_m": gt.path_length_m},
        "provenance": seq.provenance,
    }


def _imu_gaps(imu, stamps_ns: np.ndarray) -> dict | None:
    gaps = imu_gaps(imu, int(stamps_ns[0]), int(stamps_ns[-1]))
    return None if gaps is None else {**gaps.as_dict(), "description": gaps.describe()}


def _standstill(seq: Sequence) -> dict:
    """The standstill a run with dataset.gyro_bias_at_rest_s auto takes the gyro's bias over."""
    search = find_standstill(seq, range(len(seq)))
    return {"window_s": search.window_s, "found_by": list(search.found_by), "reason": search.reason}


def _imu_first_second(imu, start_ns: int) -> dict | None:
    """The mean gyro rate and specific force over the first second from the first frame, and the
    samples' white-noise densities: at rest, the rate is the gyro's bias and the noise the body's."""
    inside = (imu.stamps_ns >= start_ns) & (imu.stamps_ns <= start_ns + 1_000_000_000)
    if inside.sum() < 2:
        return None
    noise = deviation_noise(imu, inside)
    speed = None if imu.reference_velocity_m_s is None else np.linalg.norm(imu.reference_velocity_m_s[inside], axis=1)
    return {
        "samples": int(inside.sum()),
        "mean_rate_deg_s": float(np.degrees(np.linalg.norm(imu.gyro_rad_s[inside].mean(axis=0)))),
        "specific_force_m_s2": float(np.linalg.norm(imu.accel_m_s2[inside].mean(axis=0))),
        "max_reference_speed_m_s": None if speed is None else float(speed.max()),
        "gyro_noise_density_rad_s_sqrt_hz": noise.gyro_noise_density_rad_s_sqrt_hz,
        "accel_noise_density_m_s2_sqrt_hz": noise.accel_noise_density_m_s2_sqrt_hz,
    }


def _stream_noise(imu, stamps_ns: np.ndarray) -> dict | None:
    """The samples' second-difference noise over the frames' span (None below MIN_STREAM_RATE_HZ)."""
    measured = stream_noise(imu, int(stamps_ns[0]), int(stamps_ns[-1]))
    return None if measured is None else measured.as_dict()


def _noise_line(noise: dict, first: dict | None) -> str:
    """The calibration's white noise beside what the samples show: their second differences over
    the frames and, where the body may stand still, their deviation over the first second; a hint
    where either is more than twice the calibration's."""
    cal = noise["calibration"]
    pair = lambda d: " / ".join(f"{d[key]:.2g}" for _, key, _ in SENSORS)  # noqa: E731
    parts = [f"calibration {pair(cal)}"]
    measures = [("second differences over the frames", noise["stream"]), ("about the mean over the first second", first)]
    for label, d in measures:
        if d is not None:
            parts.append(f"{label} {pair(d)}")
    if noise["stream"] is None:
        parts.append(f"second differences not measured (below {MIN_STREAM_RATE_HZ:g} Hz or too few samples)")
    line = "  imu white noise (gyro rad/s/sqrt(Hz) / accelerometer m/s^2/sqrt(Hz)): " + "; ".join(parts)
    if any(d is not None and d[key] > NOISE_TAKEN_RATIO * cal[key] for _, d in measures for _, key, _ in SENSORS):
        line += " (more than twice the calibration's: the body's vibration; a run's smoother takes the louder measure, the first second's only over a standstill: dataset.gyro_bias_at_rest_s)"
    return line


def format_summary(summary: dict) -> str:
    s = summary
    lines = [f"{s['name']} ({s['reader']}): {s['frames']} frames over {s['duration_s']:.2f} s"]
    sensors = [k for k, v in s["sensors"].items() if v]
    lines.append(f"  sensors: {', '.join(sensors) if sensors else 'none'}")
    lines.append(f"  body frame: {BODY_DESCRIPTIONS[s['body']]}")
    if s["points_per_scan"]:
        p = s["points_per_scan"]
        lines.append(f"  lidar: {p['mean']:.0f} points per scan (min {p['min']}, max {p['max']}, {p['sampled_frames']} frames sampled)")
        if p.get("elevations") and s.get("lidar_model"):
            e, m = p["elevations"], LidarModel(**s["lidar_model"])
            line = f"  lidar model: {m.beams} beams, {m.fov_up_deg:+.1f} to {m.fov_down_deg:+.1f} deg; a scan spans {e['high_deg']:+.1f} to {e['low_deg']:+.1f} deg"
            mismatch = fov_mismatch(ScanElevations(**e), m)
            lines.append(line + (f" ({mismatch})" if mismatch else ""))
    if s["image_size"]:
        lines.append(f"  camera: {s['image_size'][0]}x{s['image_size'][1]} images")
    if s["imu_rate_hz"]:
        lines.append(f"  imu: {s['imu_samples']} samples at {s['imu_rate_hz']:.1f} Hz")
        first, moving = s.get("imu_first_second"), False
        if first:
            line = f"  imu over the first second: mean rate {first['mean_rate_deg_s']:.2f} deg/s, specific force {first['specific_force_m_s2']:.2f} m/s^2"
            moving = first["max_reference_speed_m_s"] is not None and first["max_reference_speed_m_s"] > MAX_REFERENCE_SPEED_M_S
            if moving:
                line += f", reference speed up to {first['max_reference_speed_m_s']:.1f} m/s"
            elif first["mean_rate_deg_s"] > HINT_RATE_DEG_S:
                line += " (if the body stands still then, that rate is the gyro's bias: dataset.gyro_bias_at_rest_s removes it)"
            lines.append(line)
        if s.get("imu_noise"):
            lines.append(_noise_line(s["imu_noise"], None if moving else first))
        if s.get("imu_gaps"):
            lines.append(f"  imu gaps: {s['imu_gaps']['description']}")
        still = s.get("standstill")
        if still:
            if still["window_s"] > 0:
                line = f"{still['window_s']:.2f} s, by the {' and the '.join(still['found_by'])} ({still['reason']}): a run takes the gyro's bias over it"
            else:
                line = f"none ({still['reason']})"
            lines.append(f"  standstill at the start: {line} (dataset.gyro_bias_at_rest_s: auto)")
    else:
        if s["sensors"]["lidar"]:
            rotation = "from the LiDAR's scans"
        elif s["sensors"]["camera"]:
            rotation = "from the camera (tracked corners; at night or in dense fog often none, and then its rotation sigma is set wide)"
        else:
            rotation = "from nothing (no LiDAR or camera either: its rotation sigma is set wide)"
        lines.append(f"  imu: none; the learned odometry, whose rotation is the gyro's, takes it {rotation}")
    if s["ground_truth"]:
        g = s["ground_truth"]
        lines.append(f"  ground truth: {g['poses']} poses, {g['path_length_m']:.1f} m")
    else:
        lines.append("  ground truth: none")
    if s.get("provenance"):
        r = s["provenance"]
        if r["simulator_digest"] is None:
            by = "an earlier simulator (no digest)"
        else:
            by = f"{'this' if r['current_simulator'] else 'another'} simulator (digest {r['simulator_digest']})"
        lines.append(f"  simulated: {r['scenario']}, seed {r['seed']}, rendered by {by}")
    return "\n".join(lines)
