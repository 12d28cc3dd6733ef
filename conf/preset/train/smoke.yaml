# @package _global_
# Auto-encoder training numbers of the `smoke` preset (trainers.train, trainers.codebook): seconds, yet a
# codebook that tells rotations apart (BatchNorm and the code-consistency loss keep it from collapsing).
model:
  input_size: 64
  channels: [16, 32, 32, 64]
  code_dim: 32
  norm: batch
loss:
  code_weight: 0.2
data:
  batch_size: 8
  num_workers: 0
  val_batches: 1
  pool_size: 64
  pool_refresh: 8
  augment:
    distractor_pool: 6
    sprite_pool: 32
optim:
  lr: 3.0e-3
log:
  image_every: 20
trainer:
  max_steps: 40
  val_check_interval: 40
  ckpt_every_n_steps: 20
  enable_progress_bar: false
codebook:
  grid_step_deg: 15
  eval_n: 32
