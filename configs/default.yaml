# Every default, written out (`a2do-slam dump-config` prints the same). Override any key in a file
# of your own and pass it with --config, or with --set section.key=value.
dataset:
  kind: auto
  calib_file: null
  gt_file: null
  oxts_dir: null
  max_frames: null
  point_times: auto
  bag_preset: none
  lidar_topic: null
  image_topic: null
  imu_topic: null
  gt_topic: null
  use_record_time: false
  point_time_unit: auto
training:
  train_sequences: []
  val_sequences: []
  out_dir: runs/train
  cache_dir: cache/train
  size: compact
  variant: lvio
  ablation: full
  model_overrides: {}
  window: 11
  stride: 5
  batch_size: 32
  lr: 0.001
  epochs: 10
  warmup_epochs: 2
  warmup_rejection_probability: 0.5
  tau_start: 1.0
  tau_end: 0.2
  usage_lidar: 0.002
  usage_visual: 0.002
  usage_imu: 0.001
  nll_weight: 0.1
  max_steps_per_epoch: null
  seed: 0
  num_workers: 0
  device: cpu
evaluation:
  align: se3
  rpe_delta_frames: 1
  rpe_delta_m: 100.0
smoother:
  use_imu: true
  factorization: QR
  relinearize_threshold_rot_rad: 0.1
  relinearize_threshold_trans_m: 1000.0
  relinearize_threshold_velocity_m_s: 1.0
  relinearize_threshold_bias: 0.1
  relinearize_skip: 1
  wildfire_threshold: 0.1
  extra_iterations: 0
  gravity_m_s2: 9.81
  prior_rot_sigma_rad: 0.001
  prior_trans_sigma_m: 0.001
  prior_velocity_sigma_m_s: 5.0
  prior_bias_gyro_sigma_rad_s: 0.01
  prior_bias_accel_sigma_m_s2: 0.1
  imu_integration_sigma: 0.0001
  robust_kernel: huber
  robust_k: 2.0
  gap_rot_sigma_rad: 0.5
  gap_trans_sigma_m: 10.0
  imu_gap_velocity_sigma_m_s: 2.0
  min_rot_sigma_rad: 1.0e-05
  min_trans_sigma_m: 0.0001
crosscheck:
  enabled: true
  chi2_threshold: 22.458
  imu_velocity_sigma_m_s: 0.3
  downweight_max: 100.0
kiss_icp:
  voxel_size_m: 1.0
  max_range_m: 100.0
  min_range_m: 0.0
  max_points_per_voxel: 20
  deskew: true
  max_threads: 0
  covariance_scale: 5.0
  covariance_neighbours: 8
