# RGB-D PoseRBPF: weights × the depth likelihood of each particle rendered at its most likely rotation.
defaults:
  - rgb
  - _self_
variant: rgbd
