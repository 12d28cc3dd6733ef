# @package _global_
# α of the constant-velocity translation prior (0: random walk, 1: full velocity).
#   python -m trainers.track -m experiment=ablate_alpha
hydra:
  sweeper:
    params:
      filter.alpha: 0,0.25,0.5,0.75,1
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
