# @package _global_
# Auto-encoder training numbers of the `cpu` preset (trainers.train, trainers.codebook): a small 64² network,
# rendered views and occluder sprites pooled (a share re-rendered every step) and composed anew every step,
# BatchNorm, Adam 5e-4 with warm-up and cosine decay. ~8-9 min on 2 idle cores.
threads: 1                # one core computes, the render worker has the other (2 threads + a worker on 2 cores thrash)
model:
  input_size: 64
  channels: [32, 64, 64, 128]
  code_dim: 128
  norm: batch             # without it a short run stays at the mean image (measured: loss plateau 0.40)
data:
  batch_size: 64
  num_workers: 1
  val_batches: 2
  pool_size: 2048
  pool_refresh: 16
  augment:
    sprite_pool: 512
    sprite_refresh: 16
optim:
  lr: 5.0e-4
  schedule: cosine
  warmup_steps: 50
  min_lr_ratio: 0.05
log:
  image_every: 250
trainer:
  max_steps: 1800
  val_check_interval: 600
  ckpt_every_n_steps: 200
codebook:
  grid_step_deg: 10
  eval_n: 200
