# PoseRBPF++: each frame plusplus_fraction of the particles are redrawn around an external pose estimate.
# source.kind: noisy_gt (benchmark-only: the annotated pose + noise + dropout, like a PoseCNN stand-in)
#            | single_frame (the auto-encoder's own estimate at the detector-stand-in box).
defaults:
  - rgb
  - _self_
variant: plusplus
source:
  kind: noisy_gt
  rotation_noise_deg: 10.0    # std of each rotation-vector component of the noise
  translation_noise: 0.01     # metres per axis
  dropout: 0.0                # probability of no estimate in a frame
  seed: ${seed}
