# @package _global_
# σ of the codebook-similarity likelihood (the paper picks it between 0.03 and 0.1).
#   python -m trainers.track -m experiment=ablate_similarity_sigma
hydra:
  sweeper:
    params:
      filter.similarity_sigma: 0.03,0.05,0.075,0.1
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
