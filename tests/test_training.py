"""Training: a tiny run finishes, writes a checkpoint, resumes, the loss goes down; fine-tuning
starts from the given weights; two processes with gloo (torchrun) train together."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from a2do_slam.config import TrainingConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import ConfigError
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.types import ImuSamples
from frontend.checkpoint import export_checkpoint, load_checkpoint, set_calibration
from frontend.data import WindowDataset
from frontend.lidar_prior import LidarPriorConfig
from frontend.model import A2do
from frontend.train import model_config, paired_excess, train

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
    assert len(blob["covariance_scale"]) == 6 and min(blob["covariance_scale"]) > 0 and "coverage_1sigma" in history[-1]
    assert blob["factor_inflation"] == history[-1]["factor_inflation"] and len(blob["factor_inflation"]) == 6
    assert min(blob["factor_inflation"]) >= 1.0
    assert model.config.lidar_hw == (16, 64)
    # Resume: two more epochs continue from epoch 3 with the saved optimiser.
    more = tiny_config(drives, tmp_path, epochs=5)
    train(more, resume=True, progress=False)
    _, blob2 = load_checkpoint(tmp_path / "run" / "last.pt")
    assert [h["epoch"] for h in blob2["extra"]["history"]] == [0, 1, 2, 3, 4]
    assert blob2["extra"]["history"][:3] == history
    # Trained again into that folder unasked: refused before anything is written; asked, from nothing.
    with pytest.raises(ConfigError, match="holds an earlier training"):
        train(more, progress=False)
    assert load_checkpoint(tmp_path / "run" / "last.pt")[1]["extra"]["epoch"] == 4
    with pytest.raises(ConfigError, match="one or the other"):
        train(more, resume=True, overwrite=True, progress=False)
    train(tiny_config(drives, tmp_path, epochs=1), overwrite=True, progress=False)
    assert [h["epoch"] for h in load_checkpoint(tmp_path / "run" / "last.pt")[1]["extra"]["history"]] == [0]


def test_an_epoch_is_set_against_the_lowest_on_the_same_windows():
    lowest = [1.0, 2.0, 3.0, 4.0]
    assert paired_excess(lowest, lowest) == (0.0, 0.0)
    # Worse on one window, better on another: a mean excess of 0.05 with a standard error of 0.087.
    excess, standard_error = paired_excess([1.3, 1.9, 3.0, 4.0], lowest)
    assert excess == pytest.approx(0.05) and standard_error == pytest.approx(0.0866, abs=1e-4)
    # Worse on every window by about as much: the same mean excess, a twelfth of the standard error.
    excess, standard_error = paired_excess([1.05, 2.04, 3.06, 4.05], lowest)
    assert excess == pytest.approx(0.05) and standard_error == pytest.approx(0.0041, abs=1e-4)
    with pytest.raises(ValueError, match="same windows"):
        paired_excess([1.0, 2.0], lowest)


def test_a_margin_in_standard_errors_selects_the_latest_epoch_validation_cannot_tell_apart(drives, tmp_path):
    """With best_within_standard_errors the checkpoint is the latest epoch within that paired
    margin of the lowest (here one so wide that every epoch is), and a resumed run goes on
    judging against the lowest epoch's windows."""
    cfg = tiny_config(drives, tmp_path, epochs=2, best_within_standard_errors=1e9)
    best = train(cfg, progress=False)
    _, blob = load_checkpoint(best)
    assert blob["extra"]["epoch"] == 1
    _, last = load_checkpoint(tmp_path / "run" / "last.pt")
    history = last["extra"]["history"]
    val = [h["val_global_t"] for h in history]
    lowest = last["extra"]["lowest_val_window_global_t"]
    assert len(lowest) > 1 and np.isclose(np.mean(lowest), min(val), rtol=1e-5)
    # The second epoch's excess over the first, recorded with its standard error.
    assert np.isclose(history[1]["val_excess_over_lowest"], val[1] - val[0], rtol=1e-4, atol=1e-9)
    assert history[1]["val_excess_standard_error"] >= 0.0 and "val_excess_over_lowest" not in history[0]
    train(tiny_config(drives, tmp_path, epochs=3, best_within_standard_errors=1e9), resume=True, progress=False)
    assert load_checkpoint(tmp_path / "run" / "best.pt")[1]["extra"]["epoch"] == 2


def test_fine_tuning_starts_from_the_checkpoint(drives, tmp_path):
    first = train(tiny_config(drives, tmp_path / "one", epochs=1, warmup_epochs=1), progress=False)
    start, _ = load_checkpoint(first)
    cfg = tiny_config(drives, tmp_path / "two", epochs=1, warmup_epochs=0, lr=0.0)  # lr 0: weights stay
    tuned, _ = load_checkpoint(train(cfg, init=first, progress=False))
    for (name, a), (_, b) in zip(start.state_dict().items(), tuned.state_dict().items()):
        if a.dtype.is_floating_point and "running" not in name:
            assert torch.equal(a, b), name


def test_fine_tuning_only_the_temporal_filter_leaves_every_other_weight_and_statistic_as_it_was(drives, tmp_path):
    first = train(tiny_config(drives, tmp_path / "one", epochs=1, warmup_epochs=1), progress=False)
    start, _ = load_checkpoint(first)
    cfg = tiny_config(drives, tmp_path / "two", epochs=1, warmup_epochs=0, trainable=["temporal"])
    tuned, _ = load_checkpoint(train(cfg, init=first, progress=False))
    changed = {name.split(".")[0] for (name, a), (_, b) in zip(start.state_dict().items(), tuned.state_dict().items()) if not torch.equal(a, b)}
    assert changed == {"temporal"}  # the batch norms' running statistics too are the init model's
    with pytest.raises(ConfigError, match="temporl"):
        train(tiny_config(drives, tmp_path / "three", epochs=1, warmup_epochs=0, trainable=["temporl"]), init=first, progress=False)


def test_training_can_start_the_losss_log_variances_at_their_equilibrium(drives, tmp_path):
    """homoscedastic_start: equilibrium: s1 and s2 start at the log of the starting model's mean
    translation and rotation loss over the training windows (where L exp(-s) + s is lowest),
    counted window by window whatever the batches; fixed, at 0 and -3."""
    from frontend.losses import A2doLoss
    from frontend.train import TrainModule, _prepared

    s, paths = {}, {}
    for how in ("equilibrium", "fixed"):
        # lr 0 and the filter alone trainable (so no batch norm moves): the model written is the
        # one it started from, its loss state where s1 and s2 started
        cfg = tiny_config(drives, tmp_path / how, epochs=1, warmup_epochs=0, lr=0.0, trainable=["temporal"], homoscedastic_start=how)
        paths[how] = train(cfg, progress=False)
        s[how] = [float(torch.load(paths[how], weights_only=False)["extra"]["loss_state"][k]) for k in ("s1", "s2")]
    assert s["fixed"] == [0.0, -3.0]
    start, _ = load_checkpoint(paths["equilibrium"])
    module = TrainModule(start.eval(), A2doLoss())
    dataset = WindowDataset(_prepared(cfg.train_sequences, start.config, cfg.cache_dir), cfg.window, cfg.stride)
    per_window = []
    with torch.no_grad():
        for window in torch.utils.data.DataLoader(dataset, batch_size=1):
            losses = module(window)[1]
            per_window.append([float(losses["local_t"] + losses["global_t"]), float(losses["local_r"] + losses["global_r"])])
    expected = np.log(np.mean(per_window, axis=0))
    np.testing.assert_allclose(s["equilibrium"], expected, rtol=1e-4)


def test_a_variant_fine_tuned_from_the_lvio_uses_only_its_own_modalities(drives, tmp_path):
    """The VIO is fine-tuned from an LVIO: its mask comes from its own config, so the LiDAR is
    never kept (also when an older checkpoint stored the LVIO's mask in its weights)."""
    lvio = train(tiny_config(drives, tmp_path / "lvio", epochs=1, warmup_epochs=1), progress=False)
    vio_path = train(tiny_config(drives, tmp_path / "vio", variant="vio", epochs=1, warmup_epochs=0), init=lvio, progress=False)
    vio, blob = load_checkpoint(vio_path)
    assert vio.use_mask.tolist() == [0.0, 1.0, 1.0]
    history = blob["extra"]["history"][-1]
    assert history["keep_lidar"] == 0.0 and history["keep_visual"] > 0.0
    blob["state_dict"]["use_mask"] = torch.ones(3)  # as checkpoints before the fix stored it
    torch.save(blob, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].use_mask.tolist() == [0.0, 1.0, 1.0]


def test_with_the_translation_prior_training_caches_the_priors_and_starts_far_better(drives, tmp_path):
    """One epoch of the tiny model with the LiDAR prior against one without: the priors are
    cached beside the frames, and the validation translation error is a fraction of the other's."""
    with_prior = tiny_config(drives, tmp_path / "prior", epochs=1, warmup_epochs=0, model_overrides={**TINY, "translation_prior": True})
    without = tiny_config(drives, tmp_path / "plain", epochs=1, warmup_epochs=0)
    err = {}
    for name, cfg in (("prior", with_prior), ("plain", without)):
        train(cfg, progress=False)
        err[name] = json.loads((tmp_path / name / "run" / "history.json").read_text())[-1]["val_local_t"]
    assert len(list((tmp_path / "prior" / "cache").glob("*-prior-*.pt"))) == 2  # a training and a validation drive
    assert not list((tmp_path / "plain" / "cache").glob("*-prior-*.pt"))
    assert err["prior"] < 0.2 * err["plain"], err


def test_the_filter_bench_prices_each_modality_by_forcing_it_kept_or_dropped(drives, tmp_path):
    """bench.filter_decisions --worth: with the LiDAR's translation prior, an untrained tiny model's
    translation is the prior's where the LiDAR is kept and its untrained head's where it is
    dropped, so dropping the LiDAR costs it far more than dropping the camera."""
    from bench.filter_decisions import worth

    cfg = tiny_config(drives, tmp_path, model_overrides={**TINY, "translation_prior": True, "translation_correction": False})
    model = A2do(model_config(cfg)).eval()
    errors = worth(model, drives[:1], cfg.cache_dir, cfg.window)
    assert set(errors) == {"filter", "all_kept", "lidar_dropped", "visual_dropped", "imu_dropped"}
    assert errors["lidar_dropped"] > 5 * errors["all_kept"] and errors["lidar_dropped"] > 5 * errors["visual_dropped"], errors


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
    train_log = (tmp_path / "run" / "train.log").read_text()  # rank 0's alone
    assert train_log.count("training into") == 1 and train_log.count(": epoch 2/2: ") == 1 and "2 process(es)" in train_log
    assert "training finished (last.pt holds epoch 2/2)" in train_log.splitlines()[-1]
    # The same command again: one line, and the earlier training's config.yaml as it was.
    written = (tmp_path / "run" / "config.yaml").read_text()
    again = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "train", "--config", str(config_file)], capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and "holds an earlier training (last.pt): --resume continues it" in again.stderr
    assert "Traceback" not in again.stderr and (tmp_path / "run" / "config.yaml").read_text() == written


def test_a_training_stopped_midway_says_where_in_train_log_and_resumes_from_there(drives, tmp_path, monkeypatch):
    import frontend.train as training
    from typer.testing import CliRunner

    from a2do_slam.cli import app
    from a2do_slam.errors import Terminated

    cfg = tiny_config(drives, tmp_path, epochs=2, warmup_epochs=1)
    config_file = tmp_path / "train.yaml"
    config_file.write_text(yaml.safe_dump({"training": cfg.model_dump(mode="json")}))
    validate, calls = training.validate, []

    def ctrl_c_in_the_second_validation(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return validate(*args, **kwargs)

    monkeypatch.setattr(training, "validate", ctrl_c_in_the_second_validation)
    stopped = CliRunner().invoke(app, ["train", "--config", str(config_file)])
    where = "interrupted in epoch 2/2; last.pt holds epoch 1/2 (--resume continues from it)"
    assert stopped.exit_code == 130 and f"{where} ({tmp_path / 'run' / 'train.log'} has the epochs' records)" in stopped.output
    lines = (tmp_path / "run" / "train.log").read_text().splitlines()
    assert "training into" in lines[0] and "epochs 2 (warm-up 1)" in lines[0] and "resuming" not in lines[0]
    assert sum(": epoch 1/2: {" in line for line in lines) == 1 and not any(": epoch 2/2: {" in line for line in lines)
    assert lines[-1].endswith(f"ERROR frontend.train: training stopped: {where}")
    assert len(json.loads((tmp_path / "run" / "history.json").read_text())) == 1
    assert f"plot: {tmp_path / 'run' / 'training.png'}" in stopped.output and (tmp_path / "run" / "training.png").stat().st_size > 10_000
    info = CliRunner().invoke(app, ["info", str(tmp_path / "run")])
    assert info.exit_code == 0 and f"a training, 1/2 epochs in history.json; training stopped: {where}" in info.output
    # Resumed: the same log goes on, the second epoch run and the training finished.
    resumed = CliRunner().invoke(app, ["train", "--config", str(config_file), "--resume"])
    assert resumed.exit_code == 0, resumed.output
    more = (tmp_path / "run" / "train.log").read_text().splitlines()
    assert more[: len(lines)] == lines and "resuming last.pt" in more[len(lines)]
    assert any(": epoch 2/2: {" in line for line in more) and "training finished (last.pt holds epoch 2/2)" in more[-1]
    info = CliRunner().invoke(app, ["info", str(tmp_path / "run")]).output.splitlines()
    best = load_checkpoint(tmp_path / "run" / "best.pt")[1]["extra"]["epoch"] + 1
    assert info[0].endswith("a training, 2/2 epochs in history.json; finished") and info[1].startswith("epoch  phase")
    rows = info[2:4]
    assert rows[0].split()[:2] == ["1", "warm-up"] and rows[1].split()[:2] == ["2", "joint"]
    assert [row.endswith("<- best.pt") for row in rows] == [best == 1, best == 2] and info[-1].endswith("training.png")
    # Started again over it and killed (SIGTERM) before an epoch finished: the log says last.pt is the earlier one's.
    calls.clear()
    monkeypatch.setattr(training, "validate", lambda *a, **k: (_ for _ in ()).throw(Terminated))
    again = CliRunner().invoke(app, ["train", "--config", str(config_file), "--overwrite"])
    assert again.exit_code == 143 and "terminated (SIGTERM) in epoch 1/2; last.pt is still the earlier training's" in again.output
    assert (tmp_path / "run" / "train.log").read_text().count("training into") == 1  # a new training, a new log
    assert load_checkpoint(tmp_path / "run" / "last.pt")[1]["extra"]["epoch"] == 1


def test_a_stop_while_the_checkpoints_are_written_waits_for_them(drives, tmp_path, monkeypatch):
    import os
    import signal

    import frontend.train as training

    cfg = tiny_config(drives, tmp_path, epochs=2, warmup_epochs=1)
    save, saves = training._save, []

    def ctrl_c_once_last_pt_is_written(path, *args):
        save(path, *args)
        saves.append(path.name)
        if len(saves) == 1:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(training, "_save", ctrl_c_once_last_pt_is_written)
    # (a test run in the background inherits SIGINT ignored: Ctrl-C's handler set for the test)
    outside = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            train(cfg, progress=False)
    finally:
        signal.signal(signal.SIGINT, outside)
    # The epoch's files were all written, and train.log says what last.pt holds.
    assert saves == ["last.pt", "best.pt"]
    assert load_checkpoint(tmp_path / "run" / "last.pt")[1]["extra"]["epoch"] == 0
    assert len(json.loads((tmp_path / "run" / "history.json").read_text())) == 1
    last = (tmp_path / "run" / "train.log").read_text().splitlines()[-1]
    assert last.endswith("training stopped: interrupted in epoch 1/2; last.pt holds epoch 1/2 (--resume continues from it)"), last


def test_info_on_a_killed_trainings_folder_says_it_did_not_finish_and_names_a_broken_history(tmp_path):
    from typer.testing import CliRunner

    from a2do_slam.cli import app

    folder = tmp_path / "train"
    folder.mkdir()
    (folder / "train.log").write_text("2026-01-01 10:00:00,000 INFO frontend.train: training into train: epochs 8 (warm-up 2), ...\n")
    (folder / "history.json").write_text("[]\n")
    killed = CliRunner().invoke(app, ["info", str(folder)])
    assert killed.exit_code == 0
    assert killed.output.splitlines() == [f"{folder}: a training, 0 epochs in history.json; not finished (killed, or under way); train.log ends: training into train: epochs 8 (warm-up 2), ..."]
    # A training folder from before train.log: told apart by its history beside last.pt.
    (folder / "train.log").unlink()
    (folder / "last.pt").write_bytes(b"")
    old = CliRunner().invoke(app, ["info", str(folder)])
    assert old.exit_code == 0 and old.output.splitlines() == [f"{folder}: a training, 0 epochs in history.json; how it ended is not known (no train.log: it predates them)"]
    (folder / "history.json").write_text('[{"epoch": 0')  # cut short
    broken = CliRunner().invoke(app, ["info", str(folder)])
    assert broken.exit_code == 2 and f"error: {folder / 'history.json'}: not JSON" in broken.output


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
    # The gyro's rotation and the LiDAR's translation as they are; the network gives the sigmas
    # and the translation where the LiDAR is dropped.
    assert c.rotation_prior and c.rotation_correction is False
    assert c.uses_translation_prior and c.translation_correction is False
    # The LiDAR prior's one-neighbour rule beyond 8 m (nearer where that leaves fewer than 15000
    # returns) and its forward probe, given at export (trained with the strict rule), a LiDAR
    # sigma that reads what the probe found, and a failed alignment counted as a missing scan.
    assert extra["export_overrides"] == {
        "rotation_correction": False, "translation_correction": False, "lidar_prior_neighbours": "one", "lidar_prior_min_range_m": 8.0,
        "lidar_prior_min_range_keep": 15000, "lidar_prior_probe_shift_m": 0.3, "drop_failed_lidar_prior": True,
    }
    assert c.prior_sigma and c.prior_sigma_features == "observability"
    assert odometry.lidar_prior is not None
    assert odometry.lidar_prior.cfg == LidarPriorConfig(neighbours="one", min_range_m=8.0, min_range_keep=15000, probe_shift_m=0.3)
    np.testing.assert_array_equal(odometry.covariance_scale, blob["covariance_scale"])
    assert odometry.covariance_scale.min() > 0
    assert odometry.context_steps == blob["extra"]["training_config"]["window"] - 1


def test_the_shipped_variant_and_ablation_models_match_their_names_and_fit_the_budget():
    """Every model in the package rebuilds the variant and ablation its file name says (`fused`:
    the full LVIO that fuses its two priors), was exported from its best validation epoch without
    optimizer state, and all of them together stay under 20 MB. The LVIO and LIO take the LiDAR
    prior's one-neighbour rule beyond 8 m (or the 15000 farthest returns); the VIO, the fused LVIO
    and the ablations the strict rule and every return (`make model`, `make variants`, `make
    fused`). The LVIO, LIO and fused LVIO count a failed LiDAR alignment as a missing scan; the LVIO
    and LIO have a scale of their own for steps without gyro samples."""
    from frontend.checkpoint import SHIPPED_MODEL

    models = sorted(SHIPPED_MODEL.parent.glob("a2do_compact_*.pt"))
    assert SHIPPED_MODEL in models
    assert sum(p.stat().st_size for p in models) < 20 * 2**20
    for path in models:
        variant, _, ablation = path.stem.removeprefix("a2do_compact_").partition("_")
        fused = ablation == "fused"
        model, blob = load_checkpoint(path)
        c = model.config
        assert (c.variant, c.ablation, c.fuse_priors) == (variant, "full" if fused else ablation or "full", fused), path.name
        assert blob["extra"]["training_config"]["variant"] == variant, path.name
        assert "optimizer" not in blob["extra"] and np.min(blob["covariance_scale"]) > 0, path.name
        val = [h["val_global_t"] for h in blob["extra"]["history"]]
        assert val[-1] == min(val), path.name
        near_returns_left_out = path.stem in ("a2do_compact_lvio", "a2do_compact_lio")
        expected = ("one", 8.0, 15000) if near_returns_left_out else ("all", 0.0, 0)
        assert (c.lidar_prior_neighbours, c.lidar_prior_min_range_m, c.lidar_prior_min_range_keep) == expected, path.name
        # The LVIO and LIO probe the forward motion, and their LiDAR sigma reads what it found.
        probed = near_returns_left_out
        assert (c.lidar_prior_probe_shift_m, c.prior_sigma_features == "observability") == ((0.3, True) if probed else (0.0, False)), path.name
        # They and the fused LVIO count a step whose LiDAR alignment failed as one without the
        # LiDAR (the fused LVIO a failed road solve as one without the camera too, as the VIO).
        assert c.drop_failed_lidar_prior == (probed or fused), path.name
        assert c.drop_failed_visual_prior == (fused or variant == "vio"), path.name
        # The LVIO and LIO have a covariance scale of their own for steps the scans turn (`make
        # model`, `make variants`): narrower than the one with the gyro in every degree of freedom.
        without = blob.get("covariance_scale_without_gyro")
        assert (without is not None) == probed, path.name
        if without is not None:
            assert np.all(np.asarray(without) < np.asarray(blob["covariance_scale"])), path.name
        # In the models a run takes by default (the LVIO, LIO, VIO, fused LVIO; not the ablations)
        # the gyro's rotation has a sigma of its own, fitted on the gyro's errors: the same for
        # each, about 0.018 deg per axis.
        gyro_sigma = blob.get("gyro_rotation_sigma_rad")
        assert (gyro_sigma is not None) == (ablation in ("", "fused")), path.name
        if gyro_sigma is not None:
            assert c.rotation_prior and not c.rotation_correction, path.name
            np.testing.assert_allclose(np.degrees(gyro_sigma), 0.0182, rtol=0.05, err_msg=path.name)


def test_calibrate_fits_the_inflation_of_summed_errors_and_the_odometry_applies_it(drives, tmp_path):
    """The factor inflation is the mean over validation windows of (sum of the steps' errors)^2 /
    (sum of their scaled variances) per DoF, at least 1, computed here by hand from the model's
    outputs; calibrate writes it (keeping the scale unless asked) and the streaming odometry
    multiplies its covariance by it, unless asked for the per-step covariance."""
    from frontend.odometry import A2doOdometry
    from frontend.train import _prepared, calibrate

    cfg = tiny_config(drives, tmp_path, epochs=1, warmup_epochs=0)
    path = tmp_path / "model.pt"
    export_checkpoint(train(cfg, progress=False), path)
    model, blob = load_checkpoint(path)
    scale = blob["covariance_scale"]
    scale_t = torch.tensor(scale)
    windows = WindowDataset(_prepared(cfg.val_sequences, model.config, cfg.cache_dir), cfg.window, cfg.window)
    ratios = []
    with torch.no_grad():
        for i in range(len(windows)):
            w = {k: v[None] for k, v in windows[i].items()}
            out = model(w["vertex"], w["normal"], w["rgb"], w["imu"], w["present"], None, w["rot_prior"])
            err = (out["pose"][0] - w["motion"][0]).sum(0)
            ratios.append((err**2 / (scale_t * torch.exp(out["logvar"][0]).sum(0))).double().numpy())
    expected = np.maximum(np.mean(ratios, axis=0), 1.0)
    set_calibration(path, scale, [1.0] * 6)
    got_scale, _, inflation = calibrate(path, cfg)
    assert got_scale == scale
    np.testing.assert_allclose(inflation, expected, rtol=1e-4)
    assert load_checkpoint(path)[1]["factor_inflation"] == inflation
    set_calibration(path, 7.0, [1.0] * 6)  # refit: the scale training fitted, from the same weights and drives
    refit_scale, _, _ = calibrate(path, cfg, refit_scale=True)
    assert refit_scale == pytest.approx(scale, rel=1e-5)
    assert calibrate(path, cfg.model_copy(update={"covariance_fit": "mean"}), refit_scale=True)[0] != pytest.approx(scale, rel=1e-3)
    set_calibration(path, scale, [1.0, 1.0, 1.0, 4.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="6 values >= 1"):
        set_calibration(path, scale, [0.5] * 6)
    seq = open_sequence(drives[0])
    factor, per_step = A2doOdometry.from_checkpoint(path), A2doOdometry.from_checkpoint(path, per_step=True)
    for odo in (factor, per_step):
        odo.T_body_imu = seq.calibration.T_body_imu
        odo.step(seq[0])
    a, b = factor.step(seq[1]), per_step.step(seq[1])
    np.testing.assert_allclose(np.diag(a.covariance) / np.diag(b.covariance), [1, 1, 1, 4, 2, 1], rtol=1e-9)
    np.testing.assert_array_equal(a.T_prev_curr, b.T_prev_curr)


def test_calibrate_fits_the_prior_sigma_on_the_training_drives(drives, tmp_path, monkeypatch):
    """calibrate with prior_sigma: the fit of the training drive's priors against its true motions
    goes into the model file, which then rebuilds a model that uses it, and the scale is
    refitted on top; models that correct the prior or have none are refused."""
    import frontend.prior_sigma as prior_sigma
    from a2do_slam.errors import ConfigError
    from frontend.checkpoint import save_checkpoint
    from frontend.train import _training_priors, calibrate

    monkeypatch.setattr(prior_sigma, "MIN_STEPS_PER_PARAMETER", 1)  # a 24-frame drive has 23 steps
    cfg = tiny_config(drives, tmp_path, model_overrides={**TINY, "translation_prior": True, "translation_correction": False})
    torch.manual_seed(0)
    path = tmp_path / "model.pt"
    save_checkpoint(path, A2do(model_config(cfg)), 1.0)
    scale_before, _, _ = calibrate(path, cfg, refit_scale=True)
    scale_after, _, _ = calibrate(path, cfg, refit_scale=True, prior_sigma=True)
    model, blob = load_checkpoint(path)
    assert model.config.prior_sigma and blob["covariance_scale"] == scale_after
    assert scale_after[:3] == pytest.approx(scale_before[:3]) and scale_after[3:] != pytest.approx(scale_before[3:], rel=1e-2)
    priors, true_t = _training_priors(cfg, model.config)
    assert len(priors) == 23 and len(list((tmp_path / "cache").glob("*-prior-*.pt"))) == 2  # a training and a validation drive
    weight, bias = prior_sigma.fit_prior_sigma(priors, true_t)
    torch.testing.assert_close(model.prior_sigma_head.weight, weight)
    torch.testing.assert_close(model.prior_sigma_head.bias, bias)
    corrected = tmp_path / "corrected.pt"
    save_checkpoint(corrected, A2do(model_config(cfg.model_copy(update={"model_overrides": {**TINY, "translation_prior": True}}))), 1.0)
    with pytest.raises(ValueError, match="translation_correction=false"):
        calibrate(corrected, cfg, prior_sigma=True)
    plain = tmp_path / "plain.pt"
    save_checkpoint(plain, A2do(model_config(cfg.model_copy(update={"model_overrides": TINY}))), 1.0)
    with pytest.raises(ConfigError, match="takes no prior"):
        calibrate(plain, cfg, prior_sigma=True)


def test_calibrate_fits_the_lidar_sigma_on_the_scans_extent_when_asked(drives, tmp_path, monkeypatch):
    """--sigma-features extent: the model file's LiDAR sigma is refitted on the 18 extent features
    and its config says so; an export that would change the sigma head's shape is refused, and
    the camera's prior has no feature sets."""
    import frontend.prior_sigma as prior_sigma
    from a2do_slam.errors import ConfigError
    from frontend.checkpoint import export_checkpoint, save_checkpoint, set_prior_sigma
    from frontend.train import _training_priors, calibrate

    monkeypatch.setattr(prior_sigma, "MIN_STEPS_PER_PARAMETER", 1)  # a 24-frame drive has 23 steps
    cfg = tiny_config(drives, tmp_path, model_overrides={**TINY, "translation_prior": True, "translation_correction": False})
    torch.manual_seed(0)
    path = tmp_path / "model.pt"
    save_checkpoint(path, A2do(model_config(cfg)), 1.0)
    calibrate(path, cfg, prior_sigma=True)
    with pytest.raises(ValueError, match="sigma-features"):
        export_checkpoint(path, tmp_path / "reshaped.pt", {"prior_sigma_features": "extent"})
    calibrate(path, cfg, prior_sigma=True, sigma_features="extent")
    model, _ = load_checkpoint(path)
    assert model.config.prior_sigma_features == "extent"
    assert model.prior_sigma_head.weight.shape == (3, prior_sigma.SIGMA_FEATURE_SETS["extent"])
    priors, true_t = _training_priors(cfg, model.config)
    weight, bias = prior_sigma.fit_prior_sigma(priors, true_t, feature_set="extent")
    torch.testing.assert_close(model.prior_sigma_head.weight, weight)
    torch.testing.assert_close(model.prior_sigma_head.bias, bias)
    with pytest.raises(ConfigError, match="unknown LiDAR sigma feature set"):
        calibrate(path, cfg, prior_sigma=True, sigma_features="range")
    with pytest.raises(ValueError, match=r"shape \(3, 14\)"):  # an extent fit given to a model told to read the alignment only
        set_prior_sigma(path, weight, bias, "lidar", "alignment")


def test_the_run_uses_the_shipped_inflation_only_when_asked(drives):
    """run.learned_factor_inflation: off, the learned source gives the per-step covariance; on, the
    shipped model's fitted inflation (translation x well above 1)."""
    from a2do_slam.config import load_config
    from a2do_slam.pipeline import build_sources
    from frontend.checkpoint import SHIPPED_MODEL

    seq = open_sequence(drives[0])
    inflation = torch.load(SHIPPED_MODEL, weights_only=False)["factor_inflation"]
    assert inflation[3] > 2.0
    (off,) = build_sources(seq, load_config(None, ["run.mode=learned"]))
    (on,) = build_sources(seq, load_config(None, ["run.mode=learned", "run.learned_factor_inflation=true"]))
    np.testing.assert_array_equal(off.factor_inflation, np.ones(6))
    np.testing.assert_allclose(on.factor_inflation, inflation)


def test_the_coverage_fit_puts_68_percent_inside_one_sigma_where_the_mean_fit_does_not():
    """Per DoF. Gaussian errors of twice the predicted sigma: both fits give a scale of 4.
    Heavy tails (95 % of errors at sigma 1, 5 % at sigma 20): the mean fit, set by the few,
    leaves nearly every error inside 1 sigma; the coverage fit 68 %."""
    from frontend.train import fit_covariance_scale

    g = torch.Generator().manual_seed(0)
    err = torch.randn(20000, 6, generator=g) * 2.0
    for fit in ("mean", "coverage"):
        torch.testing.assert_close(fit_covariance_scale(err**2, fit), torch.full((6,), 4.0), rtol=0.05, atol=0.0)
    heavy = torch.randn(20000, 6, generator=g) * torch.where(torch.rand(20000, 1, generator=g) < 0.05, 20.0, 1.0)
    for fit, low, high in (("mean", 0.95, 1.0), ("coverage", 0.67, 0.70)):
        inside = (heavy.abs() <= fit_covariance_scale(heavy**2, fit).sqrt()).float().mean(dim=0)
        assert torch.all((inside >= low) & (inside <= high)), (fit, inside)
    with pytest.raises(ValueError, match="unknown covariance fit"):
        fit_covariance_scale(err**2, "median")


def test_the_translation_scale_is_fitted_apart_where_a_prior_is_taken_and_where_the_networks_own_is(drives):
    """Steps whose translation is a prior's, 0.3 sigma off, and steps with the network's own, 4
    sigma off (the VIO by day and at night in the rain, with a sigma that hardly changes): each
    kind gets its own translation scale and 68 % of its errors inside 1 sigma, the rotation one
    scale from all steps; with too few steps of a kind, both are fitted on all steps. The
    streaming odometry gives each step the scale of its kind."""
    from frontend.model import A2do, A2doConfig
    from frontend.odometry import A2doOdometry
    from frontend.train import MIN_STEPS_PER_SCALE, fit_covariance_scale, fit_scales

    g = torch.Generator().manual_seed(0)
    taken = torch.arange(6000) < 4000
    err = torch.randn(6000, 6, generator=g) * torch.where(taken[:, None], 0.3, 4.0)
    err[:, :3] = torch.randn(6000, 3, generator=g)
    scale, own = fit_scales(err**2, taken, "coverage")
    torch.testing.assert_close(scale, torch.tensor([1.0, 1.0, 1.0, 0.09, 0.09, 0.09]), rtol=0.08, atol=0.0)
    torch.testing.assert_close(own, torch.full((3,), 16.0), rtol=0.08, atol=0.0)
    for kind in (taken, ~taken):
        inside = (err[kind, 3:].abs() <= torch.where(taken[kind, None], scale[3:], own).sqrt()).float().mean()
        assert 0.66 < inside < 0.71, inside
    few = torch.arange(6000) < MIN_STEPS_PER_SCALE - 1
    scale_all, own_all = fit_scales(err**2, few, "coverage")
    torch.testing.assert_close(scale_all, fit_covariance_scale(err**2, "coverage"))
    torch.testing.assert_close(own_all, scale_all[3:])

    # The odometry: a VIO without filters takes the road prior wherever there is an image.
    seq = open_sequence(drives[0])
    model = A2do(A2doConfig.compact(**TINY, variant="vio", ablation="base", visual_prior=True))
    scale = [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    covariances = {}
    for drop in ((), ("visual",)):
        for own in (None, [50.0, 60.0, 70.0]):
            odometry = A2doOdometry(model, covariance_scale=scale, own_translation_scale=own, context_steps=2, drop_modalities=drop)
            odometry.use_calibration(seq.calibration)
            odometry.step(seq[0])
            motion = odometry.step(seq[1])
            assert motion.diagnostics["prior_taken"] == (not drop)
            covariances[drop, own is None] = np.diag(motion.covariance)
    np.testing.assert_allclose(covariances[(), False] / covariances[(), True], np.ones(6), rtol=1e-9)
    np.testing.assert_allclose(covariances[("visual",), False] / covariances[("visual",), True], [1, 1, 1, 25, 30, 35], rtol=1e-9)


def test_rejection_after_the_warm_up_marks_a_share_of_one_modalitys_steps_missing(drives, tmp_path):
    """training.rejection_after_warmup: the camera marked missing on about a quarter of the steps,
    the other modalities untouched; in a run, the camera's keep rate of an epoch after the
    warm-up falls by about that share. Shares outside 0-1 or unknown modalities are refused."""
    from pydantic import ValidationError

    from frontend.train import with_rejections

    torch.manual_seed(0)
    present = torch.ones(8, 500, 3)
    out = with_rejections(present, {"visual": 0.25})
    assert 0.72 < out[..., 1].mean() < 0.78 and out[..., [0, 2]].all()
    assert present.all()  # the batch's own tensor is left alone
    for bad in ({"visual": 1.5}, {"radar": 0.1}):
        with pytest.raises(ValidationError):
            TrainingConfig(rejection_after_warmup=bad)
    keep = {}
    for share in (0.0, 0.5):
        cfg = tiny_config(drives, tmp_path / str(share), variant="vio", epochs=1, warmup_epochs=0, lr=0.0, rejection_after_warmup={"visual": share})
        train(cfg, progress=False)
        keep[share] = json.loads((tmp_path / str(share) / "run" / "history.json").read_text())[-1]["keep_visual"]
    assert keep[0.5] < 0.7 * keep[0.0], keep


def test_training_can_count_a_failed_road_solve_as_a_missing_camera(drives, tmp_path):
    """training.drop_failed_visual_prior: on a step whose road solve failed (no inliers) the
    camera is missing in the window the model decodes, as streaming inference counts it with the
    model's drop_failed_visual_prior: never kept there, the step decoded as one without an image;
    elsewhere, and without the option, the window is decoded as given. A model without the
    camera's prior is refused."""
    from frontend.losses import A2doLoss
    from frontend.train import TrainModule, _prepared, without_failed_road_solves
    from frontend.visual_prior import VISUAL_INLIER_SHARE

    cfg = tiny_config(drives, tmp_path, variant="vio", model_overrides={**TINY, "visual_prior": True})
    torch.manual_seed(0)
    model = A2do(model_config(cfg)).eval()
    dataset = WindowDataset(_prepared(cfg.train_sequences, model.config, cfg.cache_dir), cfg.window, cfg.stride)
    window = next(iter(torch.utils.data.DataLoader(dataset, batch_size=2)))
    assert bool((window["visual_prior"][..., VISUAL_INLIER_SHARE] > 0).all())  # a clear drive: every solve holds
    failed = torch.zeros(window["present"].shape[:2], dtype=torch.bool)  # (B, T)
    failed[0, 1], failed[1, 3] = True, True
    window["visual_prior"][failed] = 0.0  # what a failed solve gives: no translation, no inliers
    given = window["present"].clone()
    with torch.no_grad():
        out = TrainModule(model, A2doLoss(), drop_failed_visual_prior=True)(window)[0]
        plain = TrainModule(model, A2doLoss())(window)[0]
        missing = TrainModule(model, A2doLoss())({**window, "present": without_failed_road_solves(window["present"], window["visual_prior"])})[0]
    torch.testing.assert_close(window["present"], given)  # the batch's own tensor is left alone
    assert not bool(out["keep"][..., 1][failed].any()) and not bool(out["prior_taken"][failed].any())
    assert bool(plain["keep"][..., 1][failed].all())  # without the option this filter keeps the failed camera
    for key in ("pose", "logvar", "keep"):
        torch.testing.assert_close(out[key], missing[key])
        torch.testing.assert_close(out[key][:, :1], plain[key][:, :1])  # before the first failure, as given
    lvio = tiny_config(drives, tmp_path / "lvio", drop_failed_visual_prior=True)
    with pytest.raises(ConfigError, match="visual_prior"):
        train(lvio, progress=False)


def test_the_own_translation_loss_counts_the_heads_error_only_where_a_prior_replaced_it():
    """LossWeights.own_translation: the head's own translation error on the steps whose
    translation is a prior's (where the pose loss does not see it), none elsewhere."""
    from frontend.losses import A2doLoss, LossWeights

    B, T = 2, 4
    target = torch.zeros(B, T, 6)
    out = {
        "pose": torch.zeros(B, T, 6), "logvar": torch.zeros(B, T, 6), "keep": torch.ones(B, T, 3),
        "own_translation": torch.full((B, T, 3), 0.5), "prior_taken": torch.zeros(B, T),
    }
    out["prior_taken"][:, :2] = 1.0
    out["own_translation"][:, 2:] = 10.0  # where the head's own is taken, the pose loss has it already
    losses = A2doLoss(LossWeights(own_translation=1.0))(out, target)
    torch.testing.assert_close(losses["own_t"], torch.tensor(0.75))
    plain = A2doLoss(LossWeights())(out, target)
    torch.testing.assert_close(losses["total"] - plain["total"], torch.tensor(0.75))  # exp(-s1) = 1 at the start
    out["prior_taken"].zero_()
    assert float(A2doLoss(LossWeights(own_translation=1.0))(out, target)["own_t"]) == 0.0


@pytest.mark.parametrize("kept", [1.0, 0.0])
@pytest.mark.parametrize("other_steps_error_m", [0.0, 0.1])
def test_the_midpoint_decision_gradient_is_the_exact_change_of_the_translation_loss(kept, other_steps_error_m):
    """LossWeights.decision_midpoint: the gradient of the loss with respect to a keep decision
    that chooses a step's translation between a (kept) and b (dropped) is the pose loss's
    difference L(kept) - L(dropped), whichever was taken, also with the other steps' errors in
    the composed translations; straight through it is the slope at the one taken, zero where
    every translation is right however wrong the other choice."""
    from frontend.losses import A2doLoss, LossWeights

    B, T, step = 2, 5, 2
    g = torch.Generator().manual_seed(0)
    target = torch.cat([0.05 * torch.randn(B, T, 3, generator=g), torch.randn(B, T, 3, generator=g)], dim=-1)
    pred = target.clone()
    pred[..., 3:] += other_steps_error_m * torch.randn(B, T, 3, generator=g)
    a = target[0, step, 3:].clone()  # the kept translation is exactly right
    b = a + torch.tensor([0.4, -0.3, 0.2])

    def loss(h: torch.Tensor, midpoint: bool) -> torch.Tensor:
        keep = torch.ones(B, T, 3).index_put((torch.tensor(0), torch.tensor(step), torch.tensor(1)), h)
        pose = pred.clone()
        pose[0, step, 3:] = h * a + (1.0 - h) * b
        gap2 = torch.zeros(B, T, 3)
        gap2[0, step, 1] = ((a - b) ** 2).sum()
        out = {"pose": pose, "logvar": torch.zeros(B, T, 6), "keep": keep, "own_translation": pose[..., 3:], "prior_taken": torch.zeros(B, T), "translation_gap2": gap2}
        fn = A2doLoss(LossWeights(nll=0.0, decision_midpoint=midpoint))
        with torch.no_grad():
            fn.s1.fill_(-2.0)  # a translation weight exp(-s1) other than 1
        return fn(out, target)["total"]

    soft = torch.tensor(0.3, requires_grad=True)
    h = kept + soft - soft.detach()  # straight through: the value taken, the gradient of `soft`
    exact = float((loss(torch.tensor(1.0), False) - loss(torch.tensor(0.0), False)).detach())
    (midpoint_grad,) = torch.autograd.grad(loss(h, True), soft)
    assert exact < 0  # dropping the right translation costs
    assert float(midpoint_grad) == pytest.approx(exact, rel=1e-5)
    (straight_grad,) = torch.autograd.grad(loss(h, False), soft)
    assert float(loss(h, True).detach()) == pytest.approx(float(loss(h, False).detach()))  # the term adds no value
    if other_steps_error_m == 0.0:
        # The blind spot kept; dropped, a quadratic's slope at b is twice its chord.
        assert float(straight_grad) == pytest.approx(0.0 if kept else 2 * exact, abs=1e-6, rel=1e-5)


def test_calibrate_without_gyro_fits_the_scale_of_steps_the_scans_turn_and_the_odometry_applies_it(drives, tmp_path):
    """calibrate with without_gyro: the validation drive with its IMU left out (cached apart), the
    scale fitted there written as the model's covariance_scale_without_gyro and nothing else
    changed (export keeps it); the streaming odometry takes it on a step without gyro samples
    whose rotation the scans gave, and the model's own scale on a step with them."""
    from frontend.checkpoint import save_checkpoint
    from frontend.odometry import A2doOdometry
    from frontend.train import calibrate

    cfg = tiny_config(drives, tmp_path, model_overrides={**TINY, "translation_prior": True, "translation_correction": False})
    torch.manual_seed(0)
    path = tmp_path / "model.pt"
    save_checkpoint(path, A2do(model_config(cfg)), 1.0)
    with_imu, _, _ = calibrate(path, cfg, refit_scale=True)
    before = load_checkpoint(path)[1]
    without, _, _ = calibrate(path, cfg, without_gyro=True)
    after = load_checkpoint(path)[1]
    assert after["covariance_scale_without_gyro"] == without and without != pytest.approx(with_imu, rel=1e-2)
    assert {k: after[k] for k in ("covariance_scale", "factor_inflation", "own_translation_scale")} == {k: before[k] for k in ("covariance_scale", "factor_inflation", "own_translation_scale")}
    assert len({p.name.split("-prior-")[0] for p in (tmp_path / "cache").glob("*-prior-*.pt")}) == 1 and len(list((tmp_path / "cache").glob("*-prior-*.pt"))) == 2
    export_checkpoint(path, tmp_path / "exported.pt")
    assert load_checkpoint(tmp_path / "exported.pt")[1]["covariance_scale_without_gyro"] == without
    plain = tmp_path / "plain.pt"
    save_checkpoint(plain, A2do(model_config(cfg.model_copy(update={"model_overrides": TINY}))), 1.0)
    with pytest.raises(ConfigError, match="without the LiDAR prior takes no rotation from the scans"):
        calibrate(plain, cfg, without_gyro=True)
    # The odometry: the same step with and without its gyro samples.
    seq = open_sequence(drives[1])
    no_gyro = dataclasses.replace(seq[1], imu=ImuSamples.empty())

    def second_step(frame, scale_without_gyro: bool = True):
        odometry = A2doOdometry.from_checkpoint(path, per_step=True, lidar=seq.calibration.lidar)
        if not scale_without_gyro:
            odometry.covariance_scale_without_gyro = None
        odometry.T_body_imu = seq.calibration.T_body_imu
        odometry.step(seq[0])
        return odometry.step(frame)

    with_gyro, scaled, unscaled = second_step(seq[1]), second_step(no_gyro), second_step(no_gyro, False)
    assert (with_gyro.diagnostics["rotation_from"], scaled.diagnostics["rotation_from"]) == ("gyro", "lidar")
    expected = np.array(without) / np.array(after["covariance_scale"])
    if not scaled.diagnostics["prior_taken"]:
        expected[3:] = 1.0  # the network's own translation keeps its own scale
    np.testing.assert_allclose(np.diag(scaled.covariance) / np.diag(unscaled.covariance), expected, rtol=1e-6)
    np.testing.assert_array_equal(scaled.T_prev_curr, unscaled.T_prev_curr)


@pytest.mark.parametrize("flags, message", [
    (["--without-gyro", "--refit-scale"], "--without-gyro fits the scale of steps without gyro samples alone"),
    (["--gyro-rotation-sigma", "--without-gyro"], "--gyro-rotation-sigma fits the gyro's rotation sigma alone"),
])
def test_calibrates_single_fits_are_alone_on_the_command_line(flags, message, tmp_path):
    from tests.test_bad_input import assert_one_line_error, run_cli

    model = tmp_path / "model.pt"
    model.write_bytes(b"")
    config = tmp_path / "c.yaml"
    config.write_text("training:\n  val_sequences: [x]\n")
    assert_one_line_error(run_cli("calibrate", model, "--config", config, *flags), message)


def test_calibrate_fits_the_gyros_rotation_sigma_and_the_odometry_takes_it_where_the_rotation_is_the_gyros(drives, tmp_path):
    """calibrate with gyro_rotation_sigma: per axis the 68.27th percentile of the gyro's rotation
    errors on the validation drive, written as the model's gyro_rotation_sigma_rad (export keeps
    it, nothing else changes); the odometry then gives a step whose rotation is the gyro's that
    sigma instead of the network's, and a step whose rotation the scans gave the network's."""
    from frontend.checkpoint import save_checkpoint
    from frontend.odometry import A2doOdometry
    from frontend.train import calibrate, gyro_rotation_errors

    cfg = tiny_config(drives, tmp_path, model_overrides={**TINY, "translation_prior": True, "translation_correction": False, "rotation_correction": False})
    torch.manual_seed(0)
    path = tmp_path / "model.pt"
    save_checkpoint(path, A2do(model_config(cfg)), 1.0)
    before = load_checkpoint(path)[1]
    sigma, _, _ = calibrate(path, cfg, gyro_rotation_sigma=True)
    after = load_checkpoint(path)[1]
    errors = gyro_rotation_errors(cfg.val_sequences)
    assert len(errors) == 23  # every step of the 24-frame drive but the first
    np.testing.assert_allclose(sigma, np.quantile(errors, 0.6827, axis=0), rtol=1e-3)
    assert np.mean(errors <= np.array(sigma)) == pytest.approx(0.6827, abs=0.03)
    assert after["gyro_rotation_sigma_rad"] == sigma and {k: v for k, v in after.items() if k != "gyro_rotation_sigma_rad"}.keys() == before.keys()
    assert after["covariance_scale"] == before["covariance_scale"]
    export_checkpoint(path, tmp_path / "exported.pt")
    assert load_checkpoint(tmp_path / "exported.pt")[1]["gyro_rotation_sigma_rad"] == sigma
    corrected = tmp_path / "corrected.pt"
    save_checkpoint(corrected, A2do(model_config(cfg.model_copy(update={"model_overrides": {**TINY, "translation_prior": True}}))), 1.0)  # corrects the gyro's
    with pytest.raises(ConfigError, match="does not take the gyro's rotation as it is"):
        calibrate(corrected, cfg, gyro_rotation_sigma=True)
    # The odometry: the second step with its gyro samples and without them.
    seq = open_sequence(drives[1])
    no_gyro = dataclasses.replace(seq[1], imu=ImuSamples.empty())

    def second_step(frame, model_path):
        odometry = A2doOdometry.from_checkpoint(model_path, per_step=True, lidar=seq.calibration.lidar)
        odometry.T_body_imu = seq.calibration.T_body_imu
        odometry.step(seq[0])
        return odometry.step(frame)

    without_sigma = tmp_path / "without_gyro_sigma.pt"
    blob = torch.load(path, weights_only=False)
    blob.pop("gyro_rotation_sigma_rad")
    torch.save(blob, without_sigma)
    gyro_sigma, network_sigma = second_step(seq[1], path), second_step(seq[1], without_sigma)
    assert gyro_sigma.diagnostics["rotation_from"] == "gyro"
    np.testing.assert_allclose(np.sqrt(np.diag(gyro_sigma.covariance)[:3]), sigma, rtol=1e-9)
    np.testing.assert_array_equal(np.diag(gyro_sigma.covariance)[3:], np.diag(network_sigma.covariance)[3:])
    assert not np.allclose(np.diag(gyro_sigma.covariance)[:3], np.diag(network_sigma.covariance)[:3])
    scans, scans_network = second_step(no_gyro, path), second_step(no_gyro, without_sigma)
    assert scans.diagnostics["rotation_from"] == "lidar"
    np.testing.assert_array_equal(scans.covariance, scans_network.covariance)
