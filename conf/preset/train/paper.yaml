# @package _global_
# Auto-encoder training numbers of the `paper` preset (trainers.train, trainers.codebook).
model:
  input_size: 128
  channels: [128, 256, 256, 512]
  code_dim: 128
data:
  batch_size: 64
  num_workers: 6
  val_batches: 4
optim:
  lr: 2.0e-4
log:
  image_every: 1000
trainer:
  max_steps: 150000
  val_check_interval: 5000
  ckpt_every_n_steps: 2000
codebook:
  grid_step_deg: 5
  eval_n: 500
