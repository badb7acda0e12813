# KISS-ICP's sigma widened where the scan reaches less far than a clear street's (fog that returns
# little beyond a few metres): the exponents per DoF (rotation first) fitted on the simulated
# training drives by `python -m bench.kiss_icp_sigma` (see the README, "KISS-ICP's sigma in fog").
# For drives in fog denser than the six conditions'; in the held-out town's foggy drives it costs.
#   a2do-slam run DRIVE --config configs/kiss_icp_dense_fog.yaml
kiss_icp:
  full_reach_m: 17.0
  reach_exponent: [0.361, 0.369, 0.637, 4.291, 1.105, 0.709]
