# @package _global_
# σ of the rotation motion prior (the blur of each particle's rotation distribution), degrees.
#   python -m trainers.track -m experiment=ablate_rotation_sigma
hydra:
  sweeper:
    params:
      filter.rotation_sigma_deg: 2.5,5,10,20
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
