# @package _global_
# Auto-encoder training numbers of the `cpu` preset (trainers.train, trainers.codebook): a small 64² network,
# rendered views and occluder sprites pooled (a share re-rendered every step) and composed anew every step
# over photos and procedural backgrounds with clutter, BatchNorm, the code-consistency loss, Adam 5e-4 with
# warm-up and cosine decay. ~9 min (built-in object) to ~15 min (a 15k-face scan) on 2 idle cores with AMX bf16;
# 17–20 min of fitting on 2 AVX-512 BF16 cores without AMX (2026-12-21); ~37 min with the codebook in fp32 on a 2-core
# AVX2-only CPU (measured by make demo before code_hard_share; no native bf16 there, so the trainer's precision falls
# back to 32-true).
threads: auto             # bf16 on the CPU: 1 (the render worker needs the other core; 2 threads + a worker on 2 AMX
                          # cores thrash); fp32 (no native bf16): every core (0.67 → 0.97 steps/s on 2 AVX2 cores)
model:
  input_size: 64
  channels: [32, 64, 64, 128]
  code_dim: 128
  norm: batch             # without it a short run stays at the mean image (measured: loss plateau 0.40)
loss:
  code_weight: 0.2        # without it the codebook collapses once backgrounds get hard (measured on the banana,
                          # 600 steps: 99 % of code pairs at cosine >= 0.992) and lookup fails off the training photos
  code_zoom: [0.08, 0.2]  # zoomed clean view as a hard negative: the best similarity drops by 0.015 / 0.05 at ±5 /
                          # ±10 % of the RoI scale instead of 0.004 / 0.018 (built-in object), so RGB sees depth
  code_zoom_input: true   # and the zoomed-in input (less background) as a hard query: RGB's depth no longer drifts
                          # far (fixture sequence, 900 steps: median translation error 5.0 → 2.7 cm, ADD AUC 51.5 → 64.1)
  code_wrong_scale: [0.1, 0.4]  # and that input at a wrong scale (shrunk over another input, or enlarged) as a
                          # negative of every clean view: RGB no longer settles at a wrong depth (2,400 steps, mean ADD
                          # AUC of sequence seeds 0-2: built-in object 45.2 → 71.3, banana 3.1 → 42.9; README)
  code_hard_share: 0.5     # those three hard crops for half the inputs: 224 encoder crops a step instead of 320, 21 % less
                          # time per step (fuze 200 steps: 0.590 → 0.465 s), lookup and tracking the same within their
                          # noise on three objects (README); the fuze's 2,400 steps in 19.8 min instead of 24
data:
  batch_size: 64
  num_workers: 1
  val_batches: 2
  pool_size: 2048
  pool_refresh: 8
  backgrounds:
    procedural_prob: 0.5  # half procedural families, half training photos
  augment:
    # crop jitter stays small (the base config's ±5 px at 128², zoom ±2.5 %): an encoder trained to be
    # invariant to zoom cannot tell depths apart (measured with zoom ±7 %: best similarity 0.976 / 0.981 /
    # 0.981 at 0.95 / 1 / 1.05 of the RoI scale, and the RGB filter's median depth error 6 cm)
    n_clutter: 2
    retexture_prob: 0.3
    background_prob: 0.9  # 10 % over black, the codebook's background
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
  max_steps: 2400
  val_check_interval: 800
  ckpt_every_n_steps: 200
codebook:
  grid_step_deg: 10
  eval_n: 200
