"""KISS-ICP's sigma against the truth, and the fit of its reach factors per DoF. Prints JSON.

Runs KISS-ICP over the --fit drives (the simulated training drives: the six conditions, dense fog
and a blocked cover), takes a full scan's reach as the 1st percentile of their clear-noon scans'
reach, fits the reach exponents (backend.icp_sigma.fit_icp_sigma), and counts per drive, fit and
--eval drives (the held-out town), the errors inside 1 and 2 sigma per DoF (rotation first): with
the config's sigma (the default's, or --config FILE's kiss_icp section, its reach factors
included) and with the fitted reach factors on top of the config's point-to-plane sigma:

    .venv/bin/python -m bench.kiss_icp_sigma --fit data/sim/training/* data/sim/training-dense-fog/* \\
        data/sim/training-blockage/* --eval data/sim/heldout/* data/sim/dense-fog/* [--workers 2]

Without --fit it only counts on the --eval drives. --save-steps FILE.npz keeps every step;
--steps FILE.npz fits and counts from such a file instead of running KISS-ICP again (its --fit
and --eval drives; saved with the same config).
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from a2do_slam.config import KissIcpConfig, load_config
from a2do_slam.datasets.registry import open_sequence
from backend.icp_sigma import IcpSteps, coverage, fit_icp_sigma, icp_steps, pooled

FIELDS = ("errors", "sigmas", "reach_m")


def drive_steps(path: str, max_frames: int | None, config: KissIcpConfig) -> IcpSteps:
    steps = icp_steps(open_sequence(path), config.model_copy(update={"max_threads": 1}), max_frames)
    steps.drive = Path(path).name
    return steps


def all_steps(paths: list[str], workers: int, max_frames: int | None, config: KissIcpConfig, what: str) -> list[IcpSteps]:
    n = len(paths)
    with ProcessPoolExecutor(max(workers, 1)) as pool:
        return list(tqdm(pool.map(drive_steps, paths, [max_frames] * n, [config] * n), total=n, desc=f"KISS-ICP on the {what} drives", unit="drive"))


def load_steps(path: Path) -> dict[str, list[IcpSteps]]:
    saved = np.load(path)
    out: dict[str, dict[str, dict]] = {"fit": {}, "eval": {}}
    for key in saved.files:
        kind, drive, field = key.split("/")
        out[kind].setdefault(drive, {})[field] = saved[key]
    return {kind: [IcpSteps(d, f["errors"], f["sigmas"], f["reach_m"]) for d, f in sorted(drives.items())] for kind, drives in out.items()}


def table(steps: list[IcpSteps], configs: dict[str, KissIcpConfig]) -> dict:
    rows = {}
    for s in steps:
        rows[s.drive] = {
            "steps": len(s.reach_m),
            "reach_m_median": round(float(np.median(s.reach_m)), 2),
            "forward_error_rms_m": round(float(np.sqrt(np.mean(s.errors[:, 3] ** 2))), 4),
            **{f"coverage_1sigma_{name}": np.round(coverage(s, c), 3).tolist() for name, c in configs.items()},
            **{f"coverage_2sigma_{name}": np.round(coverage(s, c, 2.0), 3).tolist() for name, c in configs.items()},
        }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fit", nargs="*", default=[], help="drives with ground truth to fit on")
    parser.add_argument("--eval", nargs="*", default=[], help="drives to count on, not fitted on")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--save-steps", type=Path, default=None, help="also write every step (errors, sigmas, reach) to this .npz")
    parser.add_argument("--steps", type=Path, default=None, help="fit and count from a --save-steps file instead")
    parser.add_argument("--config", type=Path, default=None, help="a run config whose kiss_icp section KISS-ICP runs with")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    config = load_config(args.config).kiss_icp if args.config else KissIcpConfig()
    if args.steps:
        loaded = load_steps(args.steps)
        fit, evaluated = loaded["fit"], loaded["eval"]
    else:
        if not args.fit and not args.eval:
            raise SystemExit("--fit DRIVE ..., --eval DRIVE ... or --steps FILE.npz")
        fit = all_steps(args.fit, args.workers, args.max_frames, config, "fit") if args.fit else []
        evaluated = all_steps(args.eval, args.workers, args.max_frames, config, "eval") if args.eval else []
    if args.save_steps:
        np.savez(args.save_steps, **{f"{kind}/{s.drive}/{f}": getattr(s, f) for kind, group in (("fit", fit), ("eval", evaluated)) for s in group for f in FIELDS})
    configs = {"config": config}
    report: dict = {"bench": "kiss_icp_sigma", "config": str(args.config) if args.config else "defaults",
                    "covariance_max_surface_variation": config.covariance_max_surface_variation,
                    "reach_exponent": list(config.reach_exponent)}
    if fit:
        clear = [s.reach_m for s in fit if "clear_noon" in s.drive]
        if not clear:
            raise SystemExit("no clear_noon drive among the fit drives: a full scan's reach is taken from them")
        full_reach_m = round(2 * float(np.percentile(np.concatenate(clear), 1))) / 2
        fitted, level = fit_icp_sigma(fit, full_reach_m, config)
        configs["fitted"] = fitted
        every = pooled(fit)
        report["fit"] = {
            "drives": len(fit), "steps": len(every.reach_m), "full_reach_m": full_reach_m,
            "short_reach_steps": int((every.reach_m < full_reach_m).sum()),
            "reach_exponent": [round(v, 3) for v in fitted.reach_exponent],
            "level_beyond_full_reach": [round(float(v), 3) for v in level],
        }
        report["fit_drives"] = table(fit, configs)
    report["eval_drives"] = table(evaluated, configs)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
