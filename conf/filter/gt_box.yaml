# Rotation tracked by the filter, translation from the 2D box of every frame (paper, T-LESS "GT boxes").
# Frames without a box (detector stand-in miss, e.g. full occlusion) get no estimate.
defaults:
  - rgb
  - _self_
variant: gt_box
