# @package _global_
# The paper's setting: 200 particles; σ values of the authors' reference configuration (PoseRBPF
# lib/config.py): similarity σ 0.05 (ROT_VAR; the paper: "between 0.03 and 0.1"), rotation blur of one 5° bin
# (ROT_GAUSSIAN_KERNEL_STD = 1), 500 init hypotheses (N_INIT), depth τ 3 cm (DEPTH_TAU), depth σ 0.1 (DEPTH_STD).
# Where this framework differs on purpose: the failure threshold is calibrated per object at training time
# (the authors' SIM_RGB_THRES = 0.75 for all objects: add `filter.lost_threshold=0.75` to use it), and the
# initial depths span what the 2D box allows for any rotation of the object (`filter.init_depth=box`) instead
# of the authors' fixed INIT_Z_RANGE = [0.2, 3] m (`filter.init_depth=range filter.init_z_range=[0.2,3.0]`).
filter:
  num_particles: 200
  init_hypotheses: 500
  similarity_sigma: 0.05
  rotation_sigma_deg: 5.0
  depth_tau: 0.03
  depth_sigma: 0.1
