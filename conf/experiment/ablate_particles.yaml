# @package _global_
# Paper, Table "number of particles": accuracy and frame rate for 50 / 100 / 200 / 400 particles.
#   python -m trainers.track -m experiment=ablate_particles [filter=rgbd] [hydra/launcher=joblib]
hydra:
  sweeper:
    params:
      filter.num_particles: 50,100,200,400
      seed: 0,1,2        # three sequences (and filter seeds) per setting: compare reports mean ± std
