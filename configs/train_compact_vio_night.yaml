# An experiment, not the shipped VIO (configs/train_compact_vio.yaml): the same fine-tuning with
# 12 clear nights and 12 dusks added (`a2do-slam simulate --suite training-night --frames 150
# --seed 1000 --camera-scale 0.5 --out data/sim/training-night`; in the shipped VIO's drives every
# dark drive is a rainy one, where the road prior always fails) and 15 % of the steps given a
# failed road prior, by day too (training.visual_prior_failures). See the README for what it gave.
training:
  train_sequences:
    - data/sim/training/Town01_static_clear_noon
    - data/sim/training/Town01_static_foggy_noon
    - data/sim/training/Town01_static_rainy_night
    - data/sim/training/Town01_dynamic_clear_noon
    - data/sim/training/Town01_dynamic_foggy_noon
    - data/sim/training/Town01_dynamic_rainy_night
    - data/sim/training/Town02_static_clear_noon
    - data/sim/training/Town02_static_foggy_noon
    - data/sim/training/Town02_static_rainy_night
    - data/sim/training/Town02_dynamic_clear_noon
    - data/sim/training/Town02_dynamic_foggy_noon
    - data/sim/training/Town02_dynamic_rainy_night
    - data/sim/training/Town03_static_clear_noon
    - data/sim/training/Town03_static_foggy_noon
    - data/sim/training/Town03_static_rainy_night
    - data/sim/training/Town03_dynamic_clear_noon
    - data/sim/training/Town03_dynamic_foggy_noon
    - data/sim/training/Town03_dynamic_rainy_night
    - data/sim/training/Town04_static_clear_noon
    - data/sim/training/Town04_static_foggy_noon
    - data/sim/training/Town04_static_rainy_night
    - data/sim/training/Town04_dynamic_clear_noon
    - data/sim/training/Town04_dynamic_foggy_noon
    - data/sim/training/Town04_dynamic_rainy_night
    - data/sim/training/Town06_static_clear_noon
    - data/sim/training/Town06_static_foggy_noon
    - data/sim/training/Town06_static_rainy_night
    - data/sim/training/Town06_dynamic_clear_noon
    - data/sim/training/Town06_dynamic_foggy_noon
    - data/sim/training/Town06_dynamic_rainy_night
    - data/sim/training/Town07_static_clear_noon
    - data/sim/training/Town07_static_foggy_noon
    - data/sim/training/Town07_static_rainy_night
    - data/sim/training/Town07_dynamic_clear_noon
    - data/sim/training/Town07_dynamic_foggy_noon
    - data/sim/training/Town07_dynamic_rainy_night
    - data/sim/training-night/Town01_static_clear_night
    - data/sim/training-night/Town01_dynamic_clear_night
    - data/sim/training-night/Town02_static_clear_night
    - data/sim/training-night/Town02_dynamic_clear_night
    - data/sim/training-night/Town03_static_clear_night
    - data/sim/training-night/Town03_dynamic_clear_night
    - data/sim/training-night/Town04_static_clear_night
    - data/sim/training-night/Town04_dynamic_clear_night
    - data/sim/training-night/Town06_static_clear_night
    - data/sim/training-night/Town06_dynamic_clear_night
    - data/sim/training-night/Town07_static_clear_night
    - data/sim/training-night/Town07_dynamic_clear_night
    - data/sim/training-night/Town01_static_dusk
    - data/sim/training-night/Town01_dynamic_dusk
    - data/sim/training-night/Town02_static_dusk
    - data/sim/training-night/Town02_dynamic_dusk
    - data/sim/training-night/Town03_static_dusk
    - data/sim/training-night/Town03_dynamic_dusk
    - data/sim/training-night/Town04_static_dusk
    - data/sim/training-night/Town04_dynamic_dusk
    - data/sim/training-night/Town06_static_dusk
    - data/sim/training-night/Town06_dynamic_dusk
    - data/sim/training-night/Town07_static_dusk
    - data/sim/training-night/Town07_dynamic_dusk
  val_sequences:
    - data/sim/validation/Town01_static_clear_noon
    - data/sim/validation/Town02_static_foggy_noon
    - data/sim/validation/Town04_static_rainy_night
    - data/sim/validation/Town07_dynamic_clear_noon
    - data/sim/validation/Town03_dynamic_foggy_noon
    - data/sim/validation/Town06_dynamic_rainy_night
  out_dir: runs/train/compact_vio_night
  cache_dir: cache/train
  size: compact
  variant: vio
  ablation: full
  batch_size: 8
  stride: 5
  epochs: 3
  warmup_epochs: 0
  lr: 3.0e-4
  tau_start: 0.5
  visual_prior_failures: 0.15
  model_overrides:
    visual_prior: true
    visual_prior_min_corner_eigenvalue: 0.0  # the camera prior as it was when this was measured
  seed: 0
