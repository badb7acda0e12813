"""Typed configuration: defaults in code, overrides from YAML files and `key=value` settings.

Every section rejects unknown keys by name, so a typo in a YAML file is an error, not a silently
ignored setting. The resolved config is what a run saves next to its results.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from a2do_slam.errors import ConfigError


SixFloats = tuple[float, float, float, float, float, float]  # one per DoF, rotation first


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class DatasetConfig(Section):
    """How a sequence is opened. `kind: auto` picks the reader from the folder's layout."""

    kind: Literal["auto", "kitti", "euroc", "bag"] = "auto"
    calib_file: str | None = None
    gt_file: str | None = None
    oxts_dir: str | None = None
    # The frames a run processes: max_frames of them (None: all) from first_frame, the place in
    # the sequence of the first (not its file number).
    first_frame: int = Field(default=0, ge=0)
    max_frames: int | None = Field(default=None, ge=1)
    # Per-point LiDAR times: 'azimuth' recovers them from each point's azimuth (a clockwise sweep
    # cut behind the sensor, as the simulator and a Velodyne record); 'auto' does so for simulated
    # drives (a scenario.json beside the scans) and leaves real KITTI scans without times.
    point_times: Literal["auto", "none", "azimuth"] = "auto"
    # ROS bags and MCAP: topics are found by message type unless named; header stamps unless
    # record time is asked for; a preset fills in the topics of a known dataset.
    bag_preset: Literal["none", "carla_loc", "snail_radar"] = "none"
    lidar_topic: str | None = None
    image_topic: str | None = None
    imu_topic: str | None = None
    gt_topic: str | None = None
    use_record_time: bool = False
    point_time_unit: Literal["auto", "s", "ms", "us", "ns"] = "auto"
    # A bag's clouds and images, decoded as it is opened, stay in memory up to this many MiB and
    # go to a temporary file (TMPDIR) past it (a long drive's would not fit; datasets.spill).
    bag_frames_memory_mb: int = Field(1024, ge=0)
    # The camera's height over the road where the body is the camera (no LiDAR): the scale of the
    # learned odometry's road prior. KITTI's cameras and the simulator's are 1.65 m up.
    camera_height_m: float = Field(1.65, gt=0.0)
    # Where the body is the camera: its up from gravity in the first two frames' IMU samples
    # instead of its own -y (a camera mounted pitched; frontend.network_frame). auto: where
    # gravity says the camera is tilted more than network_frame.AUTO_LEVEL_TILT_DEG.
    level_camera_by_gravity: bool | Literal["auto"] = "auto"
    # Seconds from the first frame during which the body stands still: the gyro's mean rate over
    # them is its bias, removed from every sample (a real gyro's, where the simulator's is near
    # zero; a2do_slam.datasets.gyro_bias). 0: the gyro as recorded. auto: as long as the camera
    # and the LiDAR see no motion and a reference velocity with the IMU says rest, each that can
    # tell (a2do_slam.datasets.standstill); none found, the gyro as recorded.
    gyro_bias_at_rest_s: float | Literal["auto"] = "auto"
    # The IMU's white noise the smoother takes, gyro and accelerometer each only where it is more
    # than twice the calibration's (a vibrating body; a2do_slam.datasets.imu_noise): standstill,
    # the samples' deviation over gyro_bias_at_rest_s; stream, their second differences over the
    # run (an IMU at 50 Hz or more); auto, the louder of the two; calibration, as it says.
    imu_noise: Literal["auto", "standstill", "stream", "calibration"] = "auto"
    # The LiDAR by name (types.LIDAR_SENSORS), over what the reader found (a calibration YAML's
    # lidar: block, a bag preset, a simulated drive's scenario.json, else KITTI's HDL-64E).
    lidar_sensor: Literal["auto", "hdl64e", "pandar_xt32", "vlp16"] = "auto"

    @field_validator("gyro_bias_at_rest_s", mode="before")
    @classmethod
    def _seconds_or_auto(cls, value):
        if value == "auto":
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ValueError(f"seconds >= 0 or auto, not {value!r}")
        return float(value)

    @property
    def frames_to_open(self) -> int | None:
        """How many frames from the sequence's start a reader needs (None: all)."""
        return None if self.max_frames is None else self.first_frame + self.max_frames


class EvaluationConfig(Section):
    align: Literal["none", "se3", "sim3"] = "se3"
    rpe_delta_frames: int = 1
    rpe_delta_m: float = 100.0


class SmootherConfig(Section):
    """The iSAM2 smoother. QR factorisation by default: Cholesky fails on long IMU+odometry chains."""

    use_imu: bool = True
    factorization: Literal["QR", "CHOLESKY"] = "QR"
    # Relinearisation thresholds per variable type. A correction of the global heading moves far
    # poses by metres while their relative geometry is unchanged; translations enter the factors
    # almost linearly, so only rotations, velocities and biases trigger relinearisation by default.
    relinearize_threshold_rot_rad: float = 0.1
    relinearize_threshold_trans_m: float = 1.0e3
    relinearize_threshold_velocity_m_s: float = 1.0
    relinearize_threshold_bias: float = 0.1
    relinearize_skip: int = 1
    wildfire_threshold: float = 0.1
    extra_iterations: int = 0
    gravity_m_s2: float = 9.81
    prior_rot_sigma_rad: float = 1.0e-3
    # Roll and pitch of the first keyframe when they come from gravity (no initial pose given):
    # the first samples' specific force holds the accelerometer's noise (0.6 degrees in one
    # sample of the simulated IMU) and any acceleration of the car. Wider lets the drive refine
    # them: 0.02 was better on the validation drives and worse on the demo drive and in dense fog
    # with the fused LVIO (docs/backend.md, "Default runs with the IMU corrected"), so the default
    # holds them as the yaw is held.
    prior_tilt_sigma_rad: float = 1.0e-3
    prior_trans_sigma_m: float = 1.0e-3
    prior_velocity_sigma_m_s: float = 5.0
    prior_bias_gyro_sigma_rad_s: float = 1.0e-2
    prior_bias_accel_sigma_m_s2: float = 1.0e-1
    imu_integration_sigma: float = 1.0e-4
    # The trailing window over which the gyro is averaged to take the lever arm's alpha x r out of
    # the accelerometer (backend.imu.ImuIntegrator; 0 leaves it in).
    imu_angular_accel_window_s: Annotated[float, Field(ge=0.0)] = 0.1
    # How the integrator takes a sample: midpoint, the mean of two consecutive samples over the
    # interval between them (instantaneous rates: the simulator's, a MEMS IMU's); held, each sample
    # over the interval before it (rates that are that interval's mean: KITTI's OXTS records, whose
    # step rotation the mean of two errs three times as much: bench.kitti_oxts); auto, held for an
    # OXTS stream (dataset.oxts_dir), else midpoint.
    imu_sample_rule: Literal["auto", "midpoint", "held"] = "auto"
    robust_kernel: Literal["none", "huber", "cauchy"] = "huber"
    robust_k: float = 2.0
    gap_rot_sigma_rad: float = 0.5
    gap_trans_sigma_m: float = 10.0
    imu_gap_velocity_sigma_m_s: float = 2.0
    min_rot_sigma_rad: float = 1.0e-5
    min_trans_sigma_m: float = 1.0e-4
    # Bounded mode for long drives: iSAM2 holds the newest window_keyframes - 1 keyframes (0: all
    # of them) as a fixed-lag smoother; each older keyframe is marginalised out, its pose frozen,
    # as it leaves; loops to frozen keyframes go through a pose graph over every keyframe.
    window_keyframes: int = Field(default=0, ge=0)  # 0, or 2 and more
    # With an IMU the pose graph of such a loop keeps each keyframe's tilt (gravity fixes roll
    # and pitch) to this sigma: the graph would otherwise tilt poses to absorb height drift.
    loop_attitude_sigma_rad: float = 0.005


class CrossCheckConfig(Section):
    """Chi-square consistency test between odometry sources and the IMU prediction."""

    enabled: bool = True
    chi2_threshold: float = 22.458  # chi-square, 6 degrees of freedom, p = 0.999
    imu_velocity_sigma_m_s: float = 0.3
    downweight_max: float = 100.0


class KissIcpConfig(Section):
    """KISS-ICP as a geometric odometry source. The voxel size is always set explicitly."""

    voxel_size_m: float = 1.0
    max_range_m: float = 100.0
    min_range_m: float = 0.0
    max_points_per_voxel: int = 20
    deskew: bool = True
    # KISS-ICP's registration and the covariance's neighbour search; 0: every core. With 1 a rerun
    # writes the fused trajectory byte for byte; with more its last digit can move (python -m bench.reruns).
    max_threads: int = 0
    # Register in a worker process, beside the learned step (KISS-ICP's C++ holds the GIL, so a
    # thread would not run alongside); the same motions (a2do_slam.source_worker; python -m
    # bench.source_worker). Without the learned step KISS-ICP runs in the run's process.
    worker_process: bool = True
    # The point-to-plane covariance is optimistic (errors of neighbouring points correlate): on the
    # real KITTI 07 snippet the mean of error^2 / predicted variance over its 9 motions and 6 DoF
    # is 5.5 (measured with scale 1; see the README), hence 5.
    covariance_scale: float = 5.0
    covariance_neighbours: int = 8
    # Only correspondences on a plane constrain a point-to-plane fit: the normal of a blob of
    # points (fog's backscatter, foliage) points anywhere and seems to constrain every direction.
    # The most a map neighbourhood's surface variation may be (0 = every correspondence, the
    # default; 0.01 in configs/kiss_icp_dense_fog.yaml, without the reach factors below: better
    # than them in the two lighter dense fogs, worse in four of the held-out town's six drives,
    # docs/backend.md, "KISS-ICP's sigma in fog").
    covariance_max_surface_variation: Annotated[float, Field(ge=0.0, le=1.0 / 3.0)] = 0.0
    # Below a full scan's reach (the 1st percentile of the clear simulated training scans'), the
    # sigma of each DoF (rotation first) grows as (full_reach_m / reach_m) ** reach_exponent,
    # reach_m the reach_quantile quantile of the scan's ranges: fog that empties the scan beyond
    # a few metres leaves KISS-ICP sliding while its fit looks as good as ever. The exponents are
    # the ones `python -m bench.kiss_icp_sigma --fit` gave on the 60 simulated training drives
    # with the covariance from every correspondence (zeros turn the factors off; docs/backend.md).
    reach_quantile: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.9
    full_reach_m: Annotated[float, Field(gt=0.0)] = 17.0
    reach_exponent: SixFloats = (0.311, 0.328, 0.497, 4.107, 0.832, 0.627)


class TrainingConfig(Section):
    """`a2do-slam train`: the paper's schedule (Adam 1e-3, batch 32, windows of 11 frames, a
    warm-up with a fixed 50 % frame-rejection probability, then Gumbel-softmax with a decaying
    temperature)."""

    train_sequences: list[str] = []
    val_sequences: list[str] = []
    out_dir: str = "runs/train"
    cache_dir: str = "cache/train"
    size: Literal["compact", "paper"] = "compact"
    variant: Literal["lvio", "vio", "lio"] = "lvio"
    ablation: Literal["base", "tf", "sf", "full"] = "full"
    model_overrides: dict[str, Any] = {}  # any A2doConfig field, e.g. lidar_hw: [16, 64]
    window: int = 11
    stride: int = 5
    batch_size: int = 32
    lr: float = 1.0e-3
    epochs: int = 10
    warmup_epochs: int = 2
    warmup_rejection_probability: float = 0.5
    # Share of training steps whose camera road prior is replaced by a failed one (models with
    # visual_prior; frontend.visual_prior.with_failures), so that the temporal filter learns a
    # failure from the prior's quality, not from how the image looks.
    visual_prior_failures: float = Field(default=0.0, ge=0.0, le=1.0)
    # After the warm-up: per modality (lidar, visual, imu), the share of steps it is marked
    # missing, so that the decoder's estimate without it is trained in every condition, not only
    # where the filter drops it.
    rejection_after_warmup: dict[Literal["lidar", "visual", "imu"], Annotated[float, Field(ge=0.0, le=1.0)]] = {}
    # Count a step whose camera road solve failed (no inliers) as one without a camera in
    # training, validation and calibration, as streaming inference does for a model exported with
    # drop_failed_visual_prior: the decoder's translation without the camera is then trained
    # where inference takes it (at night in the rain, on every step), and the filter decides only
    # on solves that succeeded (frontend.train.without_failed_road_solves).
    drop_failed_visual_prior: bool = False
    # Weight of the translation head's own error on the steps that take a prior (frontend.losses).
    own_translation_weight: float = 0.0
    # Fine-tune only the parameters whose names start with one of these (e.g. [temporal]: the
    # temporal filter alone, everything else frozen as it was in the init model); empty: all.
    trainable: list[str] = []
    tau_start: float = 1.0
    tau_end: float = 0.2
    usage_lidar: float = 0.002
    usage_visual: float = 0.002
    usage_imu: float = 0.001
    # How a keep decision's gradient reads the translation it chooses: "straight_through", the
    # Gumbel-softmax's slope at the choice taken (a prior kept where it is right gets none);
    # "midpoint", the exact change of the squared translation errors between keeping and
    # dropping (frontend.losses.decision_term).
    decision_gradient: Literal["straight_through", "midpoint"] = "straight_through"
    nll_weight: float = 0.1
    # Where the loss's learnable log variances (s1 translation, s2 rotation; frontend.losses)
    # start: "fixed", at 0 and -3; "equilibrium", where they minimise the loss for the starting
    # model's errors on the training windows (the log of their mean), so a fine-tune weighs its
    # translation errors from the first step as the loss will once s1 has settled, not by a
    # weight 1 that Adam takes thousands of steps to raise (frontend.train.equilibrium_log_variances).
    homoscedastic_start: Literal["fixed", "equilibrium"] = "fixed"
    # How validation fits the covariance scale per DoF (frontend.train.fit_covariance_scale).
    covariance_fit: Literal["coverage", "mean"] = "coverage"
    # best.pt is the latest epoch whose validation error is no worse than the lowest epoch's so
    # far: 0, no worse at all (ties go to the later epoch); n > 0, its mean excess over the same
    # validation windows at most n standard errors of that paired difference, for a schedule whose
    # later, annealed epochs should win where validation cannot tell the epochs apart
    # (frontend.train.paired_excess).
    best_within_standard_errors: float = Field(default=0.0, ge=0.0)
    max_steps_per_epoch: int | None = None
    seed: int = 0
    num_workers: int = 0
    device: str = "cpu"


class LoopClosureConfig(Section):
    """Scan Context place recognition, ICP verification, loop factors (Cauchy kernel)."""

    enabled: bool = False
    keyframe_every: int = 5  # describe every n-th keyframe
    rings: int = 20
    sectors: int = 60
    max_range_m: float = 80.0
    sensor_height_m: float = 2.0  # added to z so that the ground is above zero
    min_separation_s: float = 30.0
    search_radius_m: float = 30.0
    ring_key_candidates: int = 5
    sc_threshold: float = 0.25
    icp_voxel_m: float = 0.5
    min_inlier_ratio: float = 0.6
    max_rmse_m: float = 0.3
    drift_fraction: float = 0.1  # the correction may be up to this share of the path since
    min_correction_allowance_m: float = 1.0
    min_keyframes_between_loops: int = 10
    # A verified loop is accepted once another verified loop close in time agrees with it: the two
    # loops and the odometry between their ends must close as a cycle (a look-alike place or an
    # ICP that slid along a street gives loops that disagree). 1: accept each loop on its own.
    min_consistent_loops: int = 2
    consistency_window_keyframes: int = 60  # a verified loop waits this long for a partner
    consistency_trans_m: float = 0.5  # cycle error allowed: this plus a share of the odometry
    consistency_fraction: float = 0.02  # spans in the cycle
    consistency_rot_rad: float = 0.02
    rot_sigma_rad: float = 0.01
    trans_sigma_m: float = 0.1
    # Verified loops pull with their full weight by default: a Cauchy kernel at the size of a
    # drift correction (tens of sigma) would all but ignore a true loop.
    robust_kernel: Literal["none", "huber", "cauchy"] = "huber"
    robust_k: float = 10.0


class RunConfig(Section):
    """`a2do-slam run`: which sources feed the smoother, the model, and what is recorded.

    Modes: imu (IMU dead reckoning in the smoother), learned (the network alone), icp (KISS-ICP
    alone), imu_learned (IMU + network), imu_learned_icp (IMU + network + KISS-ICP, cross-checked;
    the default).
    """

    mode: Literal["imu", "learned", "icp", "imu_learned", "imu_learned_icp"] = "imu_learned_icp"
    checkpoint: str | None = None  # None: the shipped compact LVIO model
    # Multiply the learned factors' covariance by the checkpoint's factor inflation (summed-window
    # over per-step error, frontend.train.validate). Off by default: on the held-out drives, the
    # robustness suite and the demo drive the fused APE was a little worse with it (docs/comparison.md).
    learned_factor_inflation: bool = False
    device: str = "cpu"
    record_mcap: bool = True
    record_lidar_every: int = 1
    record_lidar_max_points: int = 20000
    record_image_every: int = 1
    mcap_chunk_bytes: int = 262144
    map_voxel_m: float = 0.5
    map_scan_voxel_m: float = 0.5  # each keyframe's scan is kept downsampled to this
    map_max_range_m: float = 60.0
    map_tile_m: float = 200.0  # the map is assembled, written and recorded a ground tile at a time
    write_map: bool = True
    map_colors: bool = False  # a map of the points the camera sees, in its colours
    # Long drives: keep the keyframe scans of the map and of the loop detector in files under
    # RUN_DIR/scans (removed at the end) instead of memory.
    scans_to_disk: bool = False
    # Frames a worker thread reads (and decodes) ahead of the one being processed; 0: each read
    # when its turn comes. The frames are the same; timing.json's "read" is then the wait for one.
    read_ahead_frames: Annotated[int, Field(ge=0)] = 1


class Config(Section):
    dataset: DatasetConfig = DatasetConfig()
    run: RunConfig = RunConfig()
    loops: LoopClosureConfig = LoopClosureConfig()
    training: TrainingConfig = TrainingConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    smoother: SmootherConfig = SmootherConfig()
    crosscheck: CrossCheckConfig = CrossCheckConfig()
    kiss_icp: KissIcpConfig = KissIcpConfig()


def _close_keys(loc: tuple) -> list[str]:
    """The known keys beside an unknown one that are spelled most like it, as full dotted names."""
    model: type[BaseModel] = Config
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return []
        model = field.annotation
    prefix = "".join(f"{part}." for part in loc[:-1])
    names = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=3, cutoff=0.6)
    return [prefix + name for name in names]


def _describe_validation_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        close = _close_keys(tuple(first["loc"]))
        hint = f" (did you mean {' or '.join(repr(k) for k in close)}?)" if close else ""
        return f"{source}: unknown config key '{where}'{hint}"
    return f"{source}: invalid value for '{where}': {first['msg']}"


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict:
    """'a.b.c=value' -> {'a': {'b': {'c': value}}}, the value parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override '{text}': expected key=value")
    key, _, raw = text.partition("=")
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override '{text}': empty key")
    value: Any = yaml.safe_load(raw) if raw.strip() else None
    for part in reversed(parts):
        value = {part: value}
    return value


def load_config(path: Path | str | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML file at `path`, then each `key=value` override, validated."""
    data: dict = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            loaded = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: the top level must be a mapping of sections")
        data = loaded
    try:
        Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_describe_validation_error(err, source)) from None
    for text in overrides or []:
        data = _merge(data, parse_override(text))
        try:
            Config.model_validate(data)
        except ValidationError as err:
            raise ConfigError(_describe_validation_error(err, f"override '{text}'")) from None
    return Config.model_validate(data)


def dump_config(config: Config) -> str:
    """The config as YAML, every value resolved."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
