# Long drives (kilometres, revisits): loop closure on, iSAM2 bounded to a window of keyframes,
# keyframe scans on disk. Overrides on top of the defaults:
#   a2do-slam run DATA --config configs/long_drive.yaml --out RUN_DIR
loops:
  enabled: true
smoother:
  window_keyframes: 200
run:
  scans_to_disk: true
  record_lidar_every: 10
  record_image_every: 10
