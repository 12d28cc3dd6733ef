# @package _global_
# The paper's setting: 200 particles; σ values of the authors' reference configuration (PoseRBPF
# lib/config.py): similarity σ 0.05 (ROT_VAR; the paper: "between 0.03 and 0.1"), rotation blur of one 5° bin
# (ROT_GAUSSIAN_KERNEL_STD = 1), lost below similarity 0.75 (SIM_RGB_THRES), 500 init hypotheses over
# z ∈ [0.2, 3] m (N_INIT, INIT_Z_RANGE), depth τ 3 cm (DEPTH_TAU), depth σ 0.1 (DEPTH_STD).
filter:
  num_particles: 200
  init_hypotheses: 500
  init_z_range: [0.2, 3.0]
  similarity_sigma: 0.05
  rotation_sigma_deg: 5.0
  lost_threshold: 0.75
  depth_tau: 0.03
  depth_sigma: 0.1
