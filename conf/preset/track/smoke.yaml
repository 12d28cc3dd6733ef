# @package _global_
# Tracking numbers for tests and CI: few particles and init hypotheses (seconds per sequence on a CPU).
filter:
  num_particles: 20
  init_hypotheses: 32
