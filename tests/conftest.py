"""Shared fixtures and helpers: the real data snippets in ../shared/data (read-only, never copied
here), a tiny network size, random window inputs."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("A2DO_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
# A network small enough for unit tests (A2doConfig.compact overrides).
TINY = dict(lidar_hw=(16, 64), rgb_hw=(32, 64), widths=(8, 16, 16, 32), feature_dim=32, imu_hidden=32, decoder_hidden=64)


def wait_until(proc: subprocess.Popen, done: Callable[[], bool], timeout_s: float = 240) -> None:
    """Until `done()` holds while the running `proc` goes on (or it has ended, or the time is up)."""
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None:
        if done():
            return
        time.sleep(0.05)


def restore_sigint() -> None:
    """For a child that is to be sent Ctrl-C: a test run started in the background inherits SIGINT
    ignored (the shell's rule for background jobs), and Python then installs no KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def shared_path(*parts: str) -> Path:
    """A path inside the shared data folder; skips the test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: {path} is absent (set A2DO_SHARED_DATA)")
    return path


@pytest.fixture
def kitti07() -> Path:
    return shared_path("kitti_odometry_seq07_first10", "sequences", "07")


@pytest.fixture
def kitti00() -> Path:
    return shared_path("kitti_odometry_seq00_first10", "sequences", "00")


@pytest.fixture
def oxts07() -> Path:
    return shared_path("kitti_raw_oxts", "2011_09_30_drive_0027_oxts")


@pytest.fixture
def oxts00() -> Path:
    return shared_path("kitti_raw_oxts", "2011_10_03_drive_0027_oxts")


@pytest.fixture
def kitti_gt_poses() -> Path:
    return shared_path("kitti_odometry_poses", "poses")


@pytest.fixture
def euroc_micro() -> Path:
    return shared_path("euroc_v101_micro")


@pytest.fixture(scope="session")
def untrained_checkpoint(tmp_path_factory) -> Path:
    """A checkpoint of an untrained compact model, for tests of the plumbing around the network."""
    import torch

    from frontend.checkpoint import save_checkpoint
    from frontend.model import A2do, A2doConfig

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "untrained.pt"
    save_checkpoint(path, A2do(A2doConfig.compact()), 1.0)
    return path


def batch(cfg, B=2, T=3, seed=0) -> dict:
    """Random network inputs of a window for model config cfg: (B, T, ...) each, every modality present."""
    g = torch.Generator().manual_seed(seed)
    H, W = cfg.lidar_hw
    h, w = cfg.rgb_hw
    return {
        "vertex": torch.randn(B, T, 6, H, W, generator=g),
        "normal": torch.randn(B, T, 6, H, W, generator=g),
        "rgb": torch.randn(B, T, 6, h, w, generator=g),
        "imu": torch.randn(B, T, 2, cfg.imu_samples, 6, generator=g),
        "present": torch.ones(B, T, 3),
        "rot_prior": torch.zeros(B, T, 3),
    }


# KISS-ICP's reach exponents per DoF (rotation first) that bench.kiss_icp_sigma fitted on the
# simulated training drives' 8940 steps, with the covariance from every correspondence (docs/backend.md,
# "KISS-ICP's sigma in fog"); full reach 17 m. The default config's.
FITTED_REACH_EXPONENT = (0.311, 0.328, 0.497, 4.107, 0.832, 0.627)
