# @package _global_
# Single-frame AAE vs PoseRBPF (RGB), PoseRBPF RGB-D and PoseRBPF++ on the same sequence and encoder.
#   python -m trainers.track -m experiment=ablate_variants [hydra/launcher=joblib]
hydra:
  sweeper:
    params:
      filter: single_frame,rgb,rgbd,plusplus
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
