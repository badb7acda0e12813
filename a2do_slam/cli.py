"""The `a2do-slam` command line. Library code raises; only this module decides exit codes."""

from __future__ import annotations

import json
import logging
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from a2do_slam.errors import A2doError, Terminated
from a2do_slam.signals import raise_on_sigterm, sigterm_received, stopped_by

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Hybrid LiDAR-visual-inertial SLAM with a learned A2DO frontend and a GTSAM backend.",
)

EXIT_USER_ERROR = 2


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )


@contextmanager
def _progress_bar(**kwargs):
    """A tqdm bar; the console's log lines go above it instead of into its line."""
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm(), tqdm(**kwargs) as bar:
        yield bar


def _open_dataset(path: Path, config):
    """open_sequence, with a bar while a bag is read through (a long one takes minutes)."""
    from a2do_slam.datasets import open_sequence
    from a2do_slam.datasets.registry import reader_kind

    if reader_kind(path, config) != "bag":
        return open_sequence(path, config)
    with _progress_bar(desc=f"read {Path(path).name}", unit="msg", leave=False) as bar:

        def progress(done: int, total: int | None) -> None:
            if total is not None and bar.total != total:
                bar.total = total
            bar.update(done - bar.n)

        return open_sequence(path, config, progress)


def _stopped_status(err: KeyboardInterrupt) -> int:
    """128 + the signal's number, as a shell gives a job the signal ended: 130 for a Ctrl-C,
    143 for SIGTERM."""
    return 143 if isinstance(err, Terminated) else 130


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_USER_ERROR)


def _dataset_config(kind: str, calib: Optional[Path], gt: Optional[Path], oxts: Optional[Path]):
    from a2do_slam.config import DatasetConfig

    return DatasetConfig(
        kind=kind,
        calib_file=None if calib is None else str(calib),
        gt_file=None if gt is None else str(gt),
        oxts_dir=None if oxts is None else str(oxts),
    )


@app.command()
def info(
    path: Path = typer.Argument(..., help="A dataset (KITTI odometry sequence, EuRoC, bag or MCAP), a run's run.mcap or its folder, a training's folder."),
    kind: str = typer.Option("auto", help="Reader: auto, kitti, euroc, bag."),
    calib: Optional[Path] = typer.Option(None, help="Calibration file to use instead of the folder's own."),
    gt: Optional[Path] = typer.Option(None, help="Ground-truth trajectory file."),
    oxts: Optional[Path] = typer.Option(None, help="KITTI raw OXTS folder to attach as the IMU."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Summarise a dataset, a run's folder, a run's recording or a training's folder.

    A dataset: frames, sensors, image size, points per scan, IMU rate and noise, ground truth. A
    run's folder: what the run printed at its end, then its recording. A run's recording
    (run.mcap): topics, message counts, metadata. A training's folder: its epochs, how it ended,
    best.pt's epoch."""
    _setup_logging(verbose)
    if path.is_dir() and (path / "config.yaml").is_file() and (path / "run.log").is_file():
        _info_run_folder(path, as_json)
        return
    from a2do_slam.training_folder import format_training_summary, is_training_folder, summarize_training

    if is_training_folder(path):
        try:
            summary = summarize_training(path)
        except A2doError as err:
            _fail(str(err))
        typer.echo(json.dumps(summary, indent=2) if as_json else format_training_summary(summary))
        return
    if path.suffix == ".mcap" and path.is_file() and _is_run_recording(path):
        from a2do_slam.recording_reader import format_recording_summary, summarize_recording

        try:
            summary = summarize_recording(path)
        except A2doError as err:
            _fail(str(err))
        typer.echo(json.dumps(summary, indent=2) if as_json else format_recording_summary(summary))
        return
    from a2do_slam.info import format_summary, summarize_sequence

    try:
        seq = _open_dataset(path, _dataset_config(kind, calib, gt, oxts))
        summary = summarize_sequence(seq)
    except A2doError as err:
        _fail(str(err))
    typer.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))


def _info_run_folder(run_dir: Path, as_json: bool) -> None:
    """A run's folder: what the run printed at its end (or that it did not finish, and the last
    line of run.log), then its recording's summary where it wrote one."""
    from a2do_slam.pipeline import read_run_summary
    from a2do_slam.recording_reader import format_recording_summary, summarize_recording

    summary = read_run_summary(run_dir)
    recording = None
    try:
        if (run_dir / "run.mcap").is_file():
            recording = summarize_recording(run_dir / "run.mcap")
    except A2doError as err:
        _fail(str(err))
    if as_json:
        run = None if summary is None else {"timing": summary.timing, "metrics": summary.metrics}
        typer.echo(json.dumps({"run": run, "recording": recording}, indent=2))
        return
    if summary is None:
        lines = [line for line in (run_dir / "run.log").read_text().splitlines() if line.strip()]
        typer.echo(f"{run_dir}: the run did not finish (no timing.json); run.log ends: {lines[-1] if lines else '(empty)'}")
    else:
        _print_run(summary)
    if recording is not None:
        typer.echo(format_recording_summary(recording))


def _is_run_recording(path: Path) -> bool:
    """A recording written by `a2do-slam run` (its header names this library), not a ROS bag."""
    head = path.read_bytes()[:64]
    return b"a2do-slam" in head


@app.command()
def evaluate(
    gt: Path = typer.Option(..., "--gt", help="Reference trajectory (KITTI, indexed KITTI or TUM)."),
    est: Path = typer.Option(..., "--est", help="Estimated trajectory (KITTI, indexed KITTI or TUM)."),
    align: str = typer.Option("se3", help="Alignment of est onto gt: none, se3, sim3."),
    gt_times: Optional[Path] = typer.Option(None, help="times.txt giving a KITTI reference its stamps."),
    est_times: Optional[Path] = typer.Option(None, help="times.txt giving a KITTI estimate its stamps."),
    rpe_delta_frames: int = typer.Option(1, help="Frame delta of the RPE."),
    rpe_delta_m: float = typer.Option(100.0, help="Distance delta (m) of the distance-based RPE."),
    out: Optional[Path] = typer.Option(None, help="Also write the metrics as JSON to this file."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also draw the estimate beside the reference from above, and its error along the path, into this PNG."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """APE, RPE and KITTI t_rel / r_rel of an estimate against a reference."""
    _setup_logging(verbose)
    from a2do_slam.metrics import evaluate as evaluate_metrics
    from a2do_slam.report import format_metrics, write_json
    from a2do_slam.trajectory_io import detect_format, read_trajectory

    try:
        gt_format, est_format = detect_format(gt), detect_format(est)
        traj_ref = read_trajectory(gt, gt_format, times_path=gt_times)
        traj_est = read_trajectory(est, est_format, times_path=est_times)
        if gt_format == est_format == "kitti" and len(traj_ref) != len(traj_est):
            logging.getLogger(__name__).warning(
                "%s has %d poses and %s %d: plain KITTI files are matched line by line (line i is frame i); "
                "if one skipped frames, evaluate its TUM file or an indexed KITTI file instead",
                gt, len(traj_ref), est, len(traj_est),
            )
        if traj_ref.frame_indices is None or traj_est.frame_indices is None:
            # Match by time: a KITTI side without times cannot take part.
            if traj_ref.stamps_ns is None or traj_est.stamps_ns is None:
                _fail("one trajectory has stamps and the other only frame indices: pass --gt-times / --est-times")
            traj_ref.frame_indices = None
            traj_est.frame_indices = None
        result = evaluate_metrics(traj_ref, traj_est, align, rpe_delta_frames, rpe_delta_m)
        if out is not None:
            write_json(out, result)
    except A2doError as err:
        _fail(str(err))
    if plot is not None:
        from a2do_slam.plots import plot_evaluation

        try:
            plot_evaluation(traj_ref, traj_est, plot, align, est_label=est.name)
        except OSError as err:
            _fail(f"{plot}: cannot write the plot: {err}")
    typer.echo(json.dumps(result, indent=2) if as_json else format_metrics(result))


@app.command("dump-config")
def dump_config_cmd(
    config: Optional[Path] = typer.Option(None, "--config", help="YAML overrides."),
    set_: list[str] = typer.Option([], "--set", help="key=value override, repeatable."),
) -> None:
    """Print the resolved configuration (defaults, then the YAML file, then --set)."""
    _setup_logging(False)
    from a2do_slam.config import dump_config, load_config

    try:
        resolved = load_config(config, set_)
    except A2doError as err:
        _fail(str(err))
    typer.echo(dump_config(resolved), nl=False)


@app.command()
def simulate(
    scenario: str = typer.Option("demo", help="Scenario preset (see --list)."),
    frames: int = typer.Option(300, help="Frames at 10 Hz."),
    seed: int = typer.Option(0, help="Random seed: the same seed gives the same bytes."),
    out: Optional[Path] = typer.Option(None, help="Output folder (KITTI odometry layout + imu.csv)."),
    suite: Optional[str] = typer.Option(None, help="Render a named set of drives into OUT/<scenario>: training, training-night, training-dense-fog, training-blockage, training-downpour, validation, validation-downpour, heldout, robustness, dense-fog, training-dense-fog-severity."),
    list_: bool = typer.Option(False, "--list", help="List the scenario presets and exit."),
    preview: Optional[Path] = typer.Option(None, help="Write a contact sheet PNG of every condition instead."),
    workers: int = typer.Option(2, help="Processes rendering frames in parallel (the bytes do not depend on it)."),
    camera: bool = typer.Option(True, "--camera/--no-camera", help="Render the camera too (off: LiDAR + IMU only)."),
    camera_scale: float = typer.Option(1.0, help="Render a smaller image, same field of view (0.5: 620x188)."),
    lidar: str = typer.Option("hdl64e", help="The LiDAR: hdl64e (KITTI's, what the models were trained on), pandar_xt32 (32 beams, +15 to -16 deg) or vlp16 (16 beams, +15 to -15 deg)."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Render a simulated drive (LiDAR, camera, IMU, ground truth) with degradations."""
    _setup_logging(verbose)
    from a2do_slam.simulation.scenarios import HELD_OUT_TOWN, SCENARIOS, SUITES

    if list_:
        for name, sc in SCENARIOS.items():
            held = " (held out)" if sc.town == HELD_OUT_TOWN else ""
            typer.echo(f"{name:36s} {sc.style:9s} {'dynamic' if sc.dynamic else 'static':8s} {sc.weather}{held}")
        return
    if suite is not None and suite not in SUITES:
        _fail(f"unknown suite '{suite}'; choose one of {', '.join(SUITES)}")
    if scenario not in SCENARIOS:
        _fail(f"unknown scenario '{scenario}'; `a2do-slam simulate --list` shows the presets")
    if preview is not None:
        from a2do_slam.simulation.preview import contact_sheet

        path = contact_sheet(preview, scenario if scenario != "demo" else "Town05_dynamic_clear_noon", seed)
        typer.echo(f"contact sheet: {path}")
        return
    if out is None:
        _fail("--out is required to simulate a drive")
    if frames < 2:
        _fail(f"--frames must be at least 2, got {frames}")
    if not 0.05 <= camera_scale <= 1.0:
        _fail(f"--camera-scale must be in [0.05, 1], got {camera_scale}")
    from a2do_slam.types import LIDAR_SENSORS

    if lidar not in LIDAR_SENSORS:
        _fail(f"unknown --lidar '{lidar}'; choose one of {', '.join(LIDAR_SENSORS)}")
    from a2do_slam.simulation.provenance import render_mismatch
    from a2do_slam.simulation.writer import simulate as run_simulation

    # A suite gives each drive its own seed (seed + position), so routes differ between drives.
    jobs = [(name, seed + k, out / name) for k, name in enumerate(SUITES[suite])] if suite else [(scenario, seed, out)]
    for name, drive_seed, drive_out in jobs:
        # A suite keeps a drive this simulator rendered with these settings and renders the rest.
        if suite and (drive_out / "scenario.json").is_file():
            reason = render_mismatch(drive_out, frames, drive_seed, camera_scale, camera, lidar)
            if reason is None:
                typer.echo(f"{drive_out} exists, kept")
                continue
            typer.echo(f"{drive_out}: {reason}; rendering it again")
        path, rendered, stopped = None, 0, None
        with _progress_bar(total=frames, desc=f"simulate {name}", unit="frame") as bar:
            try:
                path = run_simulation(SCENARIOS[name], frames, drive_seed, drive_out, progress=bar.update, workers=workers, camera=camera, camera_scale=camera_scale, lidar_sensor=lidar)
            except KeyboardInterrupt as err:
                rendered, stopped = bar.n, err
        if path is None:  # (stopped) a drive is moved into place only once whole
            left = f"; {drive_out} as it was" if drive_out.exists() else f"; nothing written to {drive_out}"
            typer.echo(f"{stopped_by(stopped)} after {rendered} of {frames} frames of {name}{left} (the frames so far in {drive_out.name}.partial beside it, rendered again from the start next time)", err=True)
            raise typer.Exit(_stopped_status(stopped))
        typer.echo(f"wrote {frames} frames to {path}")


@app.command("train")
def train_cmd(
    config: Path = typer.Option(..., "--config", help="YAML with a `training:` section."),
    set_: list[str] = typer.Option([], "--set", help="key=value override, repeatable."),
    init: Optional[Path] = typer.Option(None, "--init", help="Start from this checkpoint's weights (fine-tuning)."),
    resume: bool = typer.Option(False, help="Continue from out_dir/last.pt if it exists."),
    overwrite: bool = typer.Option(False, help="Start again from nothing where out_dir holds an earlier training's last.pt."),
    export: Optional[Path] = typer.Option(None, help="Also write the final model, without optimizer state, here."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Train the A2DO network (run under torchrun for several processes or GPUs)."""
    _setup_logging(verbose)
    from a2do_slam.config import dump_config, load_config

    try:
        resolved = load_config(config, set_)
    except A2doError as err:
        _fail(str(err))
    if not resolved.training.train_sequences:
        _fail(f"{config}: training.train_sequences is empty")
    from a2do_slam.logfile import last_message
    from a2do_slam.training_folder import TRAIN_LOG
    from frontend.train import check_out_dir, train

    try:
        check_out_dir(resolved.training, resume, overwrite)  # before config.yaml replaces the earlier one's
    except A2doError as err:
        _fail(str(err))
    out_dir = Path(resolved.training.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(dump_config(resolved))
    try:
        path = train(resolved.training, init=init, resume=resume, overwrite=overwrite)
    except A2doError as err:
        _plot_training(out_dir)
        _fail(str(err))
    except KeyboardInterrupt as err:
        _plot_training(out_dir)
        stopped = last_message(out_dir / TRAIN_LOG) or f"training stopped: {stopped_by(err)}"
        typer.echo(f"{stopped.removeprefix('training stopped: ')} ({out_dir / TRAIN_LOG} has the epochs' records)", err=True)
        raise typer.Exit(_stopped_status(err))
    _plot_training(out_dir)
    typer.echo(f"checkpoint: {path}")
    if export is not None:
        from frontend.checkpoint import export_checkpoint

        typer.echo(f"model: {export_checkpoint(path, export)}")


@app.command("export")
def export_cmd(
    checkpoint: Path = typer.Argument(..., help="A training checkpoint (best.pt, last.pt)."),
    out: Path = typer.Argument(..., help="The model file to write."),
    set_: list[str] = typer.Option([], "--set", help="Model config switch key=value (e.g. rotation_correction=false), repeatable."),
    half: bool = typer.Option(False, "--half", help="Store the weights in float16 (half the file)."),
) -> None:
    """Write a checkpoint's model without its optimizer state, optionally with inference switches changed."""
    import yaml

    from frontend.checkpoint import export_checkpoint

    if not checkpoint.is_file():
        _fail(f"{checkpoint}: no such checkpoint")
    overrides = {}
    for item in set_:
        if "=" not in item:
            _fail(f"--set {item}: expected key=value")
        key, value = item.split("=", 1)
        overrides[key] = yaml.safe_load(value)
    try:
        typer.echo(f"model: {export_checkpoint(checkpoint, out, overrides, half)}")
    except ValueError as err:
        _fail(str(err))


@app.command()
def calibrate(
    model: Path = typer.Argument(..., help="A model file (written by export), updated in place."),
    config: Path = typer.Option(..., "--config", help="YAML with a `training:` section: its val_sequences are used."),
    set_: list[str] = typer.Option([], "--set", help="key=value override, repeatable."),
    refit_scale: bool = typer.Option(False, "--refit-scale", help="Also refit the per-step covariance scale."),
    fit_prior_sigma: bool = typer.Option(
        False, "--fit-prior-sigma", help="First fit the sigma of each prior the model takes as it is (the LiDAR's, the camera's) on the training sequences.",
    ),
    prior: list[str] = typer.Option(
        [], "--prior", help="With --fit-prior-sigma: fit only this prior's sigma (lidar or visual), repeatable; the others keep theirs.",
    ),
    sigma_features: str = typer.Option(
        None, "--sigma-features", help="With --fit-prior-sigma: what the LiDAR's sigma is read from: alignment, extent, observability or observability_age (default: the model's).",
    ),
    without_gyro: bool = typer.Option(
        False, "--without-gyro", help="Instead, fit the covariance scale of steps without gyro samples on the validation sequences with their IMU left out.",
    ),
    gyro_rotation_sigma: bool = typer.Option(
        False, "--gyro-rotation-sigma", help="Instead, fit the sigma of a step's rotation where it is the gyro's, on the gyro's errors over the validation sequences.",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Fit a model's factor inflation (the smoother's covariance over the per-step one) on validation sequences."""
    _setup_logging(verbose)
    from a2do_slam.config import load_config

    if not model.is_file():
        _fail(f"{model}: no such model")
    try:
        resolved = load_config(config, set_)
    except A2doError as err:
        _fail(str(err))
    if not (resolved.training.val_sequences or resolved.training.train_sequences):
        _fail(f"{config}: training.val_sequences is empty")
    unknown = sorted(set(prior) - {"lidar", "visual"})
    if unknown:
        _fail(f"--prior {', '.join(unknown)}: expected lidar or visual")
    if prior and not fit_prior_sigma:
        _fail("--prior chooses which prior's sigma --fit-prior-sigma fits: give --fit-prior-sigma too")
    if sigma_features is not None and not fit_prior_sigma:
        _fail("--sigma-features chooses what --fit-prior-sigma fits the LiDAR's sigma on: give --fit-prior-sigma too")
    if without_gyro and (refit_scale or fit_prior_sigma):
        _fail("--without-gyro fits the scale of steps without gyro samples alone: leave out --refit-scale and --fit-prior-sigma")
    if gyro_rotation_sigma and (refit_scale or fit_prior_sigma or without_gyro):
        _fail("--gyro-rotation-sigma fits the gyro's rotation sigma alone: leave out --refit-scale, --fit-prior-sigma and --without-gyro")
    from frontend.train import calibrate as fit

    try:
        scale, own_scale, inflation = fit(model, resolved.training, refit_scale, fit_prior_sigma, tuple(prior) or None, sigma_features, without_gyro, gyro_rotation_sigma)
    except (A2doError, ValueError) as err:
        _fail(str(err))
    numbers = lambda xs: " ".join(f"{x:.3g}" for x in xs)  # noqa: E731
    if gyro_rotation_sigma:
        typer.echo(f"{model}: the gyro's rotation sigma {numbers(math.degrees(x) for x in scale)} deg per axis (x, y, z)")
        return
    if without_gyro:
        typer.echo(f"{model}: covariance scale without gyro samples {numbers(scale)} (rotation, translation)")
        return
    typer.echo(f"{model}: covariance scale {numbers(scale)} (rotation, translation; the network's own translation: {numbers(own_scale)}), factor inflation {numbers(inflation)}")


@app.command()
def convert(
    path: Path = typer.Argument(..., help="Any dataset a reader opens (KITTI, simulated, EuRoC, bag)."),
    out: Path = typer.Option(..., help="Output ROS 2 bag folder (MCAP storage)."),
    kind: str = typer.Option("auto", help="Reader: auto, kitti, euroc, bag."),
    calib: Optional[Path] = typer.Option(None, help="Calibration file to use instead of the folder's own."),
    gt: Optional[Path] = typer.Option(None, help="Ground-truth trajectory file."),
    oxts: Optional[Path] = typer.Option(None, help="KITTI raw OXTS folder to attach as the IMU."),
    storage: str = typer.Option("mcap", help="ROS 2 storage: mcap or sqlite3."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Write a dataset as a ROS 2 bag (MCAP) that ROS tools, Foxglove and our reader open."""
    _setup_logging(verbose)
    from a2do_slam.datasets.bag_writer import write_sequence_bag

    if storage not in ("mcap", "sqlite3"):
        _fail(f"--storage must be mcap or sqlite3, got '{storage}'")
    if out.exists():
        _fail(f"{out}: already exists; choose a new output path")
    try:
        seq = _open_dataset(path, _dataset_config(kind, calib, gt, oxts))
        with _progress_bar(total=len(seq), desc="convert", unit="frame") as bar:
            write_sequence_bag(seq, out, storage=storage, progress=bar.update)
    except A2doError as err:
        _fail(str(err))
    typer.echo(f"wrote {len(seq)} frames to {out}")
    from a2do_slam.datasets.imu_noise import KALIBR_NOISE_KEYS
    from a2do_slam.types import ImuNoise, LidarModel

    noise = seq.calibration.imu_noise
    if seq.imu is not None and len(seq.imu) and noise != ImuNoise():
        # Nor does a ROS message carry an IMU's noise model: a reader of the bag takes the defaults.
        block = ", ".join(f"{name}: {getattr(noise, field):g}" for name, field in KALIBR_NOISE_KEYS.items())
        typer.echo(f"the bag does not carry the IMU's noise; read it with dataset.calib_file naming a YAML with imu: {{{block}}}")

    lidar = seq.calibration.lidar
    if lidar is not None and lidar != LidarModel():
        # No ROS message carries a LiDAR's geometry: a reader of the bag takes the HDL-64E's.
        typer.echo(
            f"the bag does not carry the LiDAR's model; read it with dataset.lidar_sensor naming it, or dataset.calib_file naming a YAML with "
            f"lidar: {{beams: {lidar.beams}, fov_up_deg: {lidar.fov_up_deg:g}, fov_down_deg: {lidar.fov_down_deg:g}, "
            f"horizontal_resolution: {lidar.horizontal_resolution}, max_range_m: {lidar.max_range_m:g}, scan_rate_hz: {lidar.scan_rate_hz:g}}}"
        )


def _run_with_progress(data: Path, resolved, out: Path, sequence=None):
    from a2do_slam.pipeline import frame_window, preflight, run as run_pipeline

    total = None
    if sequence is not None:
        total = len(frame_window(len(sequence), resolved.dataset))
        preflight(resolved, sequence, data)  # a bad model file or device, no standstill: one line, before the bar
    out.mkdir(parents=True, exist_ok=True)  # (a folder that cannot be made: one line, before the bar)
    with _progress_bar(total=total, desc=f"run {resolved.run.mode}", unit="frame") as bar:

        def progress(n: int, info: dict) -> None:
            bar.update(n)
            bar.set_postfix({k: f"{v:.2f}" for k, v in info.items()})

        return run_pipeline(data, resolved, out, progress=progress, sequence=sequence)


def _print_run(summary) -> None:
    typer.echo(f"{summary.frames} frames in {summary.wall_s:.1f} s ({summary.timing['fps']:.1f} frames/s), {summary.skipped_frames} skipped")
    stages = dict(summary.timing.get("stages_ms") or {})
    if len(summary.timing.get("sources", [])) < 2:
        stages.pop("odometry", None)  # its one source's time again
    if stages:
        label = {"odometry": "learned and icp together"}
        typer.echo("  a frame's stages (median): " + ", ".join(f"{label.get(name, name)} {t['median']:.1f}" for name, t in stages.items()) + " ms")
    at_rest = summary.timing.get("gyro_bias_at_rest")
    if at_rest:
        typer.echo(
            f"  gyro bias at rest: {at_rest['bias_deg_s']:.2f} deg/s over the first {at_rest['window_s']:.3g} s (a standstill by {at_rest.get('given_by', 'dataset.gyro_bias_at_rest_s')}), "
            f"removed (the fused path moved {at_rest['moved_m']:.3f} m there)"
        )
    noise = summary.timing.get("imu_noise")
    if noise and set(noise["taken_from"].values()) != {"calibration"}:
        from a2do_slam.datasets.imu_noise import SENSORS

        taken = [f"{sensor} {noise['used'][key]:.2g} {unit} ({noise['taken_from'][sensor]})" for sensor, key, unit in SENSORS if noise["taken_from"][sensor] != "calibration"]
        typer.echo(f"  IMU white noise from its samples (more than twice the calibration's): {', '.join(taken)}")
    tally = summary.timing.get("crosscheck")
    if tally:
        counts = [f"{name} {t['as_given']} as given, {t['downweighted']} down-weighted, {t['dropped']} dropped of {t['motions']}" for name, t in tally.items()]
        typer.echo(f"  cross-check: {'; '.join(counts)}")
    if summary.metrics:
        for name, m in summary.metrics["sources"].items():
            if "error" in m:
                typer.echo(f"  {name:8s} {m['error']}")
                continue
            t_rel = "n/a (path under 100 m)" if m["t_rel_pct"] is None else f"{m['t_rel_pct']:.2f} %  r_rel {m['r_rel_deg_per_100m']:.2f} deg/100m"
            cov = m.get("coverage")
            inside = "" if cov is None else (
                f"  steps' errors inside 1 / 2 sigma {100 * cov['coverage_1sigma']:.0f} / {100 * cov['coverage_2sigma']:.0f} % (Gaussian 68 / 95)"
                + (f", rotation {100 * cov['rotation_coverage_1sigma']:.0f} / {100 * cov['rotation_coverage_2sigma']:.0f} %" if "rotation_coverage_1sigma" in cov else "")
            )
            typer.echo(f"  {name:8s} APE {m['ape_rmse_m']:.3f} m  t_rel {t_rel}{inside}")
    typer.echo(f"results: {summary.out_dir}")


@app.command()
def run(
    data: Path = typer.Argument(..., help="A dataset (simulated drive, KITTI sequence, EuRoC, bag or MCAP)."),
    out: Path = typer.Option(..., "--out", help="Run folder for trajectories, run.mcap, map.ply, metrics and timing."),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML overrides of the defaults."),
    set_: list[str] = typer.Option([], "--set", help="key=value override, repeatable (e.g. run.mode=icp)."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="PNGs in the run folder: the trajectories from above, the error along the path, the keep decisions, the map."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Streaming hybrid SLAM over a dataset in the configured mode.

    Settings often given with --set (`a2do-slam dump-config` lists them all):
    run.mode: imu, learned, icp, imu_learned or imu_learned_icp (the default)
    run.checkpoint, run.device: the model file, the torch device
    dataset.first_frame, dataset.max_frames: the frames to run
    dataset.gt_file, dataset.calib_file: ground truth, calibration
    dataset.gyro_bias_at_rest_s: seconds the body stands still at the start (auto: found by the camera)
    dataset.imu_noise: auto, standstill, stream or calibration (the IMU noise the smoother takes)
    dataset.lidar_sensor: hdl64e, pandar_xt32 or vlp16 where the data does not say
    loops.enabled: loop closure on a long drive
    """
    _setup_logging(verbose)
    from a2do_slam.config import load_config

    try:
        resolved = load_config(config, set_)
        sequence = _open_dataset(data, resolved.dataset)
        summary = _run_with_progress(data, resolved, out, sequence)
    except A2doError as err:
        _fail(str(err))
    except KeyboardInterrupt as err:
        _stopped_run(out, err)
    _print_run(summary)
    if plots:
        _print_plots(out)


def _plot_training(train_dir: Path) -> None:
    """The training plot of the epochs done, by rank 0 (torchrun starts this command once per
    process); a plot that fails is a warning (the checkpoints stand)."""
    import os

    from a2do_slam.plots import plot_training

    if os.environ.get("RANK", "0") != "0":
        return
    try:
        written = plot_training(train_dir)
    except (A2doError, OSError, ValueError) as err:
        typer.echo(f"warning: the training plot not written: {err}", err=True)
        return
    if written is not None:
        typer.echo(f"plot: {written}", err=True)


def _stopped_run(out: Path, err: KeyboardInterrupt) -> None:
    typer.echo(f"{stopped_by(err)}: {out} holds the frames done (trajectories, diagnostics, run.mcap; no metrics), run.log says how many", err=True)
    raise typer.Exit(_stopped_status(err))


def _print_plots(out: Path) -> None:
    """Write a run folder's plots and name them; a plot that fails is a warning (the run's files stand)."""
    from a2do_slam.plots import plot_run

    try:
        written = plot_run(out)
    except (A2doError, OSError, ValueError) as err:
        typer.echo(f"warning: plots not written: {err}", err=True)
        return
    typer.echo("plots:   " + "  ".join(str(p) for p in written))


@app.command()
def compare(
    data: list[Path] = typer.Argument(..., help="Datasets to run every method on."),
    out: Path = typer.Option(..., "--out", help="Report folder: report.md, report.html, metrics.json, PNGs, runs/."),
    methods: str = typer.Option("a2do-lvio,kiss-icp,imu,fused", help="Comma-separated: a2do-lvio, a2do-vio, a2do-lio, a2do-lvio-fused, kiss-icp, imu, fused."),
    model: list[str] = typer.Option([], "--model", help="variant=CHECKPOINT for lvio, vio, lio or lvio_fused (default: the shipped ones)."),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML overrides applied to every run."),
    set_: list[str] = typer.Option([], "--set", help="key=value override for every run, repeatable."),
    jobs: int = typer.Option(2, help="Runs in parallel (processes)."),
    mcap: bool = typer.Option(False, "--mcap/--no-mcap", help="Record run.mcap for every run."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Run several methods on several sequences; write a report with tables and plots."""
    _setup_logging(verbose)
    from a2do_slam.compare import compare as run_compare
    from a2do_slam.config import load_config
    from a2do_slam.datasets.registry import reader_kind

    names = [m.strip() for m in methods.split(",") if m.strip()]
    try:
        models = dict(_split_model(m) for m in model)
        base = load_config(config, set_ + ([] if mcap else ["run.record_mcap=false"]))
        for d in data:
            reader_kind(d, base.dataset)  # a path no reader knows: one line, before the bar
        with _progress_bar(total=len(data) * len(names), desc="compare", unit="run") as bar:
            result = run_compare(data, names, out, base, models, jobs, progress=lambda _: bar.update(1))
    except A2doError as err:
        _fail(str(err))
    except KeyboardInterrupt as err:
        typer.echo(f"{stopped_by(err)}: no report written; the runs so far are in {out / 'runs'} (a run's timing.json says it finished, its run.log where it stopped)", err=True)
        raise typer.Exit(_stopped_status(err))
    for name, seq in result["sequences"].items():
        cells = "  ".join(f"{m} {seq['methods'][m]['ape_rmse_m']:.3f}" if seq["methods"][m]["ape_rmse_m"] is not None else f"{m} n/a" for m in names)
        typer.echo(f"{name}: APE (m) {cells}  best: {seq['best_ape']}")
    typer.echo(f"report: {out / 'report.md'}  {out / 'report.html'}")


@app.command()
def benchmark(
    suite: str = typer.Option("carla-loc-like", help="carla-loc-like (the held-out town, six conditions), robustness (one degradation at three severities) or kitti (05, 07, 10)."),
    out: Path = typer.Option(Path("runs/benchmark"), "--out", help="Report folder."),
    data: Path = typer.Option(Path("data/sim/benchmark"), help="Where the suite's drives are (rendered there when missing), or the KITTI odometry root."),
    frames: int = typer.Option(600, help="Frames per simulated drive."),
    camera_scale: Optional[float] = typer.Option(None, help="Render simulated drives at this image scale (same field of view); unset: reuse a drive at its own scale, render a new one at 1.0."),
    methods: str = typer.Option("a2do-lvio,a2do-vio,a2do-lio,kiss-icp,imu,fused", help="Comma-separated methods (see compare)."),
    ablations: bool = typer.Option(True, "--ablations/--no-ablations", help="Also the Table III ablations (where their models exist)."),
    jobs: int = typer.Option(2, help="Runs in parallel (processes)."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """The paper's tables on a suite: APE per condition and method, ablations, robustness.

    Suite carla-loc-like: APE per condition and method (the paper's Table I) and the ablations
    (Table III). Suite robustness: the methods over each degradation's severity."""
    _setup_logging(verbose)
    import time

    from a2do_slam.compare import ablation_table, run_methods, suite_datasets, write_report
    from a2do_slam.config import load_config
    from a2do_slam.report import write_json

    names = [m.strip() for m in methods.split(",") if m.strip()]
    t0 = time.perf_counter()
    try:
        datasets = suite_datasets(suite, frames, data, progress=typer.echo, camera_scale=camera_scale)
        base = load_config(None, ["run.record_mcap=false"])
        run_methods(datasets, names, out, base, {}, jobs, progress=lambda d: typer.echo(f"done {d}"))
        table3 = None
        if ablations and suite == "carla-loc-like":
            table3 = ablation_table(out, datasets, base)
            write_json(out / "table3.json", table3)
        result = write_report(out, datasets, names, table3)
    except A2doError as err:
        _fail(str(err))
    except KeyboardInterrupt as err:
        typer.echo(f"{stopped_by(err)}: no report written; the runs so far are in {out / 'runs'} (a run's timing.json says it finished, its run.log where it stopped)", err=True)
        raise typer.Exit(_stopped_status(err))
    typer.echo(f"{suite}: {len(datasets)} sequences x {len(names)} methods in {time.perf_counter() - t0:.0f} s")
    for name, seq in result["sequences"].items():
        typer.echo(f"  {name}: best {seq['best_ape']}  " + "  ".join(f"{m} {seq['methods'][m]['ape_rmse_m']:.2f} m" for m in names if seq["methods"][m]["ape_rmse_m"] is not None))
    typer.echo(f"report: {out / 'report.md'}")


def _split_model(text: str) -> tuple[str, str]:
    from a2do_slam.errors import ConfigError

    if "=" not in text:
        raise ConfigError(f"--model {text}: expected variant=CHECKPOINT")
    variant, _, path = text.partition("=")
    if variant not in ("lvio", "vio", "lio"):
        raise ConfigError(f"--model {text}: the variant must be lvio, vio or lio")
    return variant, path


@app.command()
def demo(
    frames: int = typer.Option(300, help="Frames of the built-in drive (10 Hz)."),
    out: Path = typer.Option(Path("runs/demo"), help="Run folder."),
    data_dir: Path = typer.Option(Path("data/demo"), help="Where the simulated drive is cached."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """The built-in demo: a held-out-town drive into fog, run in the default hybrid mode."""
    _setup_logging(verbose)
    from a2do_slam.config import Config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.simulation.provenance import render_mismatch
    from a2do_slam.simulation.scenarios import SCENARIOS
    from a2do_slam.simulation.writer import simulate as run_simulation

    drive = data_dir / f"demo-{frames}"
    reason = render_mismatch(drive, frames, seed=0, camera_scale=1.0, camera=True, lidar_sensor="hdl64e")
    if reason is None:
        typer.echo(f"simulated drive: {drive} (cached)")
    else:
        if (drive / "scenario.json").is_file():
            typer.echo(f"{drive}: {reason}; rendering it again")
        try:
            with _progress_bar(total=frames, desc="simulate demo drive", unit="frame") as bar:
                run_simulation(SCENARIOS["demo"], frames, 0, drive, progress=bar.update)
        except KeyboardInterrupt as err:
            typer.echo(f"{stopped_by(err)} while rendering the demo drive (nothing moved into {drive}; `a2do-slam demo` renders it again)", err=True)
            raise typer.Exit(_stopped_status(err))
    try:
        resolved = Config()
        summary = _run_with_progress(drive, resolved, out, open_sequence(drive, resolved.dataset))
    except A2doError as err:
        _fail(str(err))
    except KeyboardInterrupt as err:
        _stopped_run(out, err)
    _print_run(summary)
    typer.echo(f"report:  {out / 'metrics.json'}  {out / 'timing.json'}")
    typer.echo(f"MCAP:    {out / 'run.mcap'}  (open it in Foxglove)")
    typer.echo(f"map:     {out / 'map.ply'}")
    _print_plots(out)


def main() -> None:
    raise_on_sigterm()  # a `kill` stops a command as a Ctrl-C does (its log and files closed)
    try:
        app()
    except SystemExit as done:
        # Typer ends a stop no command caught with 130, a Ctrl-C's status: a SIGTERM's is 143.
        if done.code == 130 and sigterm_received():
            sys.exit(143)
        raise
    except OSError as err:
        # A file or folder the command could not read or write (an --out it may not create, a
        # full disk): one line, as for bad input; with --verbose the traceback as well.
        if logging.getLogger().isEnabledFor(logging.INFO):
            raise
        where = f"{err.filename}: " if err.filename is not None else ""
        typer.echo(f"error: {where}{err.strerror or err}", err=True)
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":
    main()
