cbf_qp:
  alpha1: 1.0
  alpha2: 4.0
  cruise_fraction: 0.8
  platform_gain: 2.0
