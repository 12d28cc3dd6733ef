# @package _global_
# Single-frame AAE vs PoseRBPF (RGB), PoseRBPF RGB-D and PoseRBPF++ on the same sequence and encoder.
# plusplus draws half its particles around conf/filter/plusplus.yaml's source: noisy ground truth (a PoseCNN
# stand-in, benchmark-only), so its row is not a detector-only result; add filter.source.kind=single_frame to a
# plusplus run (python -m trainers.track filter=plusplus filter.source.kind=single_frame) for one that is.
#   python -m trainers.track -m experiment=ablate_variants [hydra/launcher=joblib]
hydra:
  sweeper:
    params:
      filter: single_frame,rgb,rgbd,plusplus
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
