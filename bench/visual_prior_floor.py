"""The camera prior's floor on corner strength (frontend.visual_prior, `min_corner_eigenvalue`):
how strong the camera noise's own corners are, how strong the road's are, and what each floor
does to the prior on given drives. Prints JSON.

    .venv/bin/python -m bench.visual_prior_floor [--data DRIVE ...] [--frames 100] [--floors 0,2e-4,3e-4]

Noise corners: `cv2.cornerMinEigenVal` (3x3 block and Sobel, as the prior ranks corners) of a
flat 8-bit image of 620x188 under Gaussian noise of several grey levels, below the horizon row
the prior uses; the strongest of them is what a floor must clear. Per drive: the strength of
the corners the prior tracks without a floor (median), the noise level of the image
(median absolute Laplacian, a robust estimate that texture inflates a little), and for each
floor the steps solved and failed and the error of the solved steps' translation against the
ground truth. The default drives are the held-out town by day, in its fog, in rain by day over
severity and in dense fog (`a2do-slam simulate --suite heldout|robustness|dense-fog`).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from a2do_slam.datasets import open_sequence
from frontend.data import true_relative_motions
from frontend.imu_prior import sequence_rotation_priors
from frontend.visual_prior import VISUAL_INLIER_SHARE, VisualPriorConfig, VisualTranslationPrior, track_corners

DEFAULT_DRIVES = [
    "data/sim/heldout/Town05_static_clear_noon",
    "data/sim/heldout/Town05_static_foggy_noon",
    "data/sim/robustness/Town05_static_rain_s3",
    "data/sim/dense-fog/Town05_static_dense_fog_s1",
    "data/sim/dense-fog/Town05_static_dense_fog_s2",
]
LAPLACIAN = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)  # its response to unit noise has std 6


def noise_corners(sigmas: list[float], seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    out = {}
    for sigma in sigmas:
        image = np.clip(180.0 + rng.normal(0.0, sigma, (188, 620)), 0, 255).astype(np.uint8)
        strength = cv2.cornerMinEigenVal(image, 3, 3)[102:]  # below the prior's horizon row
        out[f"{sigma:g}"] = {
            "median": float(np.median(strength)), "p99_9": float(np.percentile(strength, 99.9)), "max": float(strength.max()),
        }
    return out


def noise_grey_levels(gray: np.ndarray, row: int) -> float:
    response = cv2.filter2D(gray[row:].astype(np.float32), -1, LAPLACIAN)[1:-1, 1:-1]
    return float(np.median(np.abs(response)) / (0.6745 * 6.0))


def drive_figures(path: str, frames: int, floors: list[float]) -> tuple[str, dict]:
    seq = open_sequence(path)
    n = min(frames, len(seq))
    images = [seq[i].image for i in range(n)]
    rot = sequence_rotation_priors(seq)[:n]
    true_t = true_relative_motions(seq)[: n - 1, 3:]
    cal = seq.calibration
    row = VisualTranslationPrior(cal.camera, cal.T_body_cam).horizon_row
    strengths, noise = [], []
    for a, b in zip(images[:-1], images[1:]):
        g0, g1 = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b))
        p0, _ = track_corners(g0, g1, row, VisualPriorConfig(min_corner_eigenvalue=0.0))
        eig = cv2.cornerMinEigenVal(g0, 3, 3)
        strengths.extend(eig[p0[:, 1].round().astype(int), p0[:, 0].round().astype(int)].tolist())
        noise.append(noise_grey_levels(g0, row))
    result = {"steps": n - 1, "tracked_corner_strength_median": float(np.median(strengths)) if strengths else None,
              "noise_grey_levels_median": float(np.median(noise)), "floors": {}}
    for floor in floors:
        prior = VisualTranslationPrior(cal.camera, cal.T_body_cam, VisualPriorConfig(min_corner_eigenvalue=floor))
        out = np.stack([prior.step(image, rot[i]) for i, image in enumerate(images)])[1:]
        solved = out[:, VISUAL_INLIER_SHARE] > 0
        errors = np.linalg.norm(out[solved, :3] - true_t[solved], axis=1)
        result["floors"][f"{floor:g}"] = {
            "solved": int(solved.sum()), "failed": int((~solved).sum()),
            "error_median_m": float(np.median(errors)) if len(errors) else None, "error_mean_m": float(errors.mean()) if len(errors) else None,
        }
    return Path(path).name, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", default=DEFAULT_DRIVES)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--floors", default="0,2e-4,3e-4")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    floors = [float(x) for x in args.floors.split(",")]
    missing = [p for p in args.data if not Path(p).is_dir()]
    if missing:
        raise SystemExit(f"no such drive: {', '.join(missing)} (render it with `a2do-slam simulate --suite ...`)")
    results = {"noise_corners": noise_corners([2.0, 2.7, 4.0]), "frames": args.frames, "drives": {}}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for name, figures in pool.map(drive_figures, args.data, [args.frames] * len(args.data), [floors] * len(args.data)):
            results["drives"][name] = figures
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
