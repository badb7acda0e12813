"""Training: a tiny run finishes, writes a checkpoint, resumes, the loss goes down; fine-tuning
starts from the given weights; two processes with gloo (torchrun) train together."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
import yaml

from a2do_slam.config import TrainingConfig
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from frontend.checkpoint import load_checkpoint
from frontend.train import train

TINY = {"lidar_hw": [16, 64], "rgb_hw": [32, 64], "widths": [8, 16, 16, 32], "feature_dim": 32, "imu_hidden": 32, "decoder_hidden": 64}


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    a = simulate(SCENARIOS["Town01_static_clear_noon"], 24, 1, root / "a", workers=2)
    b = simulate(SCENARIOS["Town02_static_foggy_noon"], 24, 2, root / "b", workers=2)
    return [str(a), str(b)]


def tiny_config(drives, tmp_path, **kw) -> TrainingConfig:
    base = dict(
        train_sequences=drives[:1], val_sequences=drives[1:], out_dir=str(tmp_path / "run"), cache_dir=str(tmp_path / "cache"),
        model_overrides=TINY, window=5, stride=1, batch_size=4, epochs=3, warmup_epochs=1, lr=3e-3,
    )
    base.update(kw)
    return TrainingConfig(**base)


def test_tiny_run_trains_checkpoints_and_resumes(drives, tmp_path):
    cfg = tiny_config(drives, tmp_path)
    best = train(cfg, progress=False)
    model, blob = load_checkpoint(tmp_path / "run" / "last.pt")
    history = blob["extra"]["history"]
    assert len(history) == 3 and blob["extra"]["epoch"] == 2
    # The returned checkpoint is the epoch with the lowest validation error.
    val = [h["val_global_t"] for h in history]
    assert best.name == "best.pt" and load_checkpoint(best)[1]["extra"]["epoch"] == val.index(min(val))
    assert history[-1]["pose"] < history[0]["pose"]  # the loss goes down
    assert blob["covariance_scale"] > 0 and "coverage_1sigma" in history[-1]
    assert model.config.lidar_hw == (16, 64)
    # Resume: two more epochs continue from epoch 3 with the saved optimiser.
    more = tiny_config(drives, tmp_path, epochs=5)
    train(more, resume=True, progress=False)
    _, blob2 = load_checkpoint(tmp_path / "run" / "last.pt")
    assert [h["epoch"] for h in blob2["extra"]["history"]] == [0, 1, 2, 3, 4]
    assert blob2["extra"]["history"][:3] == history


def test_fine_tuning_starts_from_the_checkpoint(drives, tmp_path):
    first = train(tiny_config(drives, tmp_path / "one", epochs=1, warmup_epochs=1), progress=False)
    start, _ = load_checkpoint(first)
    cfg = tiny_config(drives, tmp_path / "two", epochs=1, warmup_epochs=0, lr=0.0)  # lr 0: weights stay
    tuned, _ = load_checkpoint(train(cfg, init=first, progress=False))
    for (name, a), (_, b) in zip(start.state_dict().items(), tuned.state_dict().items()):
        if a.dtype.is_floating_point and "running" not in name:
            assert torch.equal(a, b), name


def test_two_processes_with_gloo(drives, tmp_path):
    cfg = tiny_config(drives, tmp_path, epochs=2, warmup_epochs=1)
    config_file = tmp_path / "train.yaml"
    config_file.write_text(yaml.safe_dump({"training": cfg.model_dump(mode="json")}))
    r = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29533", "-m", "a2do_slam.cli", "train", "--config", str(config_file)],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert len(history) == 2
    assert (tmp_path / "run" / "last.pt").is_file() and (tmp_path / "run" / "config.yaml").is_file()


def test_the_shipped_model_is_small_and_loaded_by_default():
    from a2do_slam.config import Config
    from a2do_slam.pipeline import checkpoint_path
    from frontend.checkpoint import SHIPPED_MODEL
    from frontend.odometry import A2doOdometry

    assert checkpoint_path(Config()) == SHIPPED_MODEL
    assert SHIPPED_MODEL.stat().st_size < 20 * 2**20
    odometry = A2doOdometry.from_checkpoint(SHIPPED_MODEL)
    c = odometry.model.config
    assert (c.size, c.variant, c.ablation) == ("compact", "lvio", "full")
    blob = torch.load(SHIPPED_MODEL, weights_only=False)
    # The best validation epoch of its run, with the history up to it.
    extra = blob["extra"]
    assert "optimizer" not in extra and len(extra["history"]) == extra["epoch"] + 1 <= extra["training_config"]["epochs"]
    val = [h["val_global_t"] for h in extra["history"]]
    assert val[-1] == min(val)
    assert c.rotation_prior and c.rotation_correction is False and extra["export_overrides"] == {"rotation_correction": False}
    assert odometry.covariance_scale == blob["covariance_scale"] > 0
    assert odometry.context_steps == blob["extra"]["training_config"]["window"] - 1
