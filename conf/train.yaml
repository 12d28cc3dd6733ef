# Auto-encoder training: python -m trainers.train object=<name> preset=<smoke|cpu|paper> [key=value ...]
# Trains the AAE on online domain-randomised renders, then saves the encoder and builds the codebook under
# paths.models (outputs/models/<object>/<preset>/), the provenance place the tracker and demo read.
defaults:
  - _self_
  - object: default
  - model: aae
  - data: render_ae
  - trainer: cpu
  - logger: csv
  - preset: cpu
  - preset/train: ${preset}

preset_name: ???          # set by the preset
seed: 0
threads: null             # torch intra-op threads of the training process; null → torch's default (all cores);
                          # auto → 1 when a CPU trains in bf16, else all cores (trainers.train.training_threads)
resume: true              # continue from <run dir>/checkpoints/last.ckpt when it exists (same config; more steps
                          # too under a constant schedule: trainers.train.train_key)
reuse: true               # skip training when paths.models/encoder.pt has this config's train key (a missing,
                          # unreadable or stale codebook beside it is built anew from it)

paths:
  outputs: outputs
  models: ${paths.outputs}/models/${object.name}/${preset_name}
  bench: ${paths.outputs}/bench

view:                     # canonical view (rbpf.codebook.CanonicalView.for_object); size = model.input_size
  focal: null             # pixels; null → 2.25 · size
  fill: 0.8               # share of the image side the object's diameter covers at z0

loss:
  topk: null              # pixels per image; null → topk_textured/topk_textureless (at 128²) by object.textured
  topk_textured: 2000
  topk_textureless: 1000
  code_weight: 0.0        # weight of the code-consistency term (rbpf.autoencoder.code_consistency_loss); 0 → the paper's loss
  code_temperature: 0.1
  code_zoom: null         # [min, max]: one hard negative per input, its clean view zoomed by 1 ± U(min, max)
  code_zoom_input: false  # and its augmented input zoomed in by 1 + U(min, max) as a hard negative of the clean view
  code_wrong_scale: null  # [min, max]: its augmented input at a wrong scale s = 1 − U(min, max): half shrunk by s over
                          # surroundings from another input (a RoI too near), half enlarged by 1/s (too far);
                          # negative queries of every clean view
  code_hard_share: 1.0     # share of the inputs that get those hard crops (each costs an encoder pass like an input)
  code_queue: 0           # memory bank of the last batches' clean-view codes as extra negatives (0 → none; 1,024 hurt, README)
  code_momentum: null     # a momentum copy of the encoder (MoCo), e.g. 0.99: the forward direction compares each input with the copy's codes (its view, the batch, the zoomed views, the bank); null → the trained encoder's (README)

optim:                    # Adam
  lr: 2.0e-4
  schedule: constant      # constant | cosine (decays to min_lr_ratio · lr at trainer.max_steps)
  warmup_steps: 0         # linear warm-up
  min_lr_ratio: 0.0       # cosine only

log:
  image_every: 500        # steps between image grids (input | target | reconstruction)

ckpt_path: null           # start from this Lightning checkpoint (null → resume from the run's own last.ckpt when
                          # `resume` and its configuration matches, else from scratch)

callbacks:                # Lightning callbacks, each built from its _target_ (dirpath is the run's checkpoints/)
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    save_last: true
    every_n_train_steps: ${trainer.ckpt_every_n_steps}
    save_top_k: 1
    monitor: null
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: step

codebook:
  build: true             # build the codebook at the end of training
  grid_step_deg: 10
  batch_size: 256
  device: cpu
  evaluate: true          # lookup accuracy on held-out renders (clean and augmented) → outputs/bench/
  eval_n: 200
  eval_threshold_deg: 15.0
  path: ${paths.models}/codebook.pt

hydra:
  run:
    dir: ${paths.outputs}/train/${object.name}/${preset_name}
  sweep:
    dir: ${paths.outputs}/train/multirun
    subdir: ${object.name}/${preset_name}/${hydra.job.num}
  callbacks:
    failed_jobs:  # a multirun with a failed job exits non-zero once every job has run
      _target_: trainers.jobs.FailedJobsExit
  job:
    chdir: false
