# Single-frame baseline (no temporal filter): encoder + codebook lookup at each frame's box, translation
# from the box size (rbpf.filter.single_frame.SingleFrameEstimator). Uses similarity_sigma, lost_threshold,
# box_fill, bf16_encoder and device of the base; the particle keys are unused. No box → no estimate.
defaults:
  - rgb
  - _self_
variant: single_frame
