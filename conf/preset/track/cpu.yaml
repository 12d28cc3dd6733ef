# @package _global_
# Tracking numbers for a 2-core CPU: 100 particles (with the cpu encoder: 64² input, 10° codebook grid).
filter:
  num_particles: 100
  init_hypotheses: 100
  lost_threshold: 0.8     # the cpu encoder's max similarity: ~0.97 on the object, 0.6–0.7 when it is hidden
