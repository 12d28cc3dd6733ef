# @package _global_
# Auto-encoder training numbers of the `cpu` preset (trainers.train, trainers.codebook).
model:
  input_size: 64
  channels: [64, 128, 128, 256]
  code_dim: 128
data:
  batch_size: 32
  num_workers: 1
  val_batches: 2
optim:
  lr: 5.0e-4
log:
  image_every: 250
trainer:
  max_steps: 1500
  val_check_interval: 500
  ckpt_every_n_steps: 200
codebook:
  grid_step_deg: 10
  eval_n: 200
