# @package _global_
# Tracking numbers for a 2-core CPU: 100 particles (with the cpu encoder: 64² input, 10° codebook grid).
filter:
  num_particles: 100
  init_hypotheses: 100
