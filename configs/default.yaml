# The defaults, written out. Every key here may be omitted; `a2do-slam dump-config` prints them all.
dataset:
  kind: auto
evaluation:
  align: se3
  rpe_delta_frames: 1
  rpe_delta_m: 100.0
