# Tracking: python -m trainers.track filter=<rgb|rgbd|plusplus|gt_box|single_frame> object=<name>
#           preset=<smoke|cpu|paper> data=<synthetic|synthetic_easy|synthetic_hard|ycbv|tless|ycb_video|video>
# Sweeps:   python -m trainers.track -m experiment=<ablate_particles|ablate_variants|...> [hydra/launcher=joblib]
# Reads the encoder + codebook of paths.models (train them with python -m trainers.train object=... preset=...),
# tracks one sequence and writes estimates.csv (BOP results format), metrics.json, diagnostics.csv,
# distances.npz and plots into the run folder.
defaults:
  - _self_
  - object: default
  - data: synthetic
  - filter: rgb
  - boxes: gt            # | bop_detections | csv | first: where (re-)initialisation boxes come from (conf/boxes)
  - preset: cpu
  - preset/track: ${preset}
  - logger: csv            # | tensorboard | wandb | mlflow: per-frame diagnostics and metrics of each run
  - experiment: null
  - hparams_search: null   # e.g. optuna_sigmas (hydra-optuna-sweeper, the optional extra rbpf[optuna])

preset_name: ???          # set by the preset
seed: 0
device: cpu
optimized_metric: add_auc # what `main` returns to a Hydra sweeper (e.g. Optuna); any key of metrics.json

paths:
  outputs: outputs
  models: ${paths.outputs}/models/${object.name}/${preset_name}   # encoder.pt, codebook.pt (trainers.train)
  sequences: ${paths.outputs}/sequences                          # cache of rendered synthetic sequences

track:
  obj_id: null            # object id in the dataset; null → data.obj_id (BOP / YCB-Video), 1 for synthetic
  max_frames: null        # track only the first frames (null → all)
  progress: true          # tqdm progress bar

evaluation:
  coverage: true          # rotation-coverage-percentile curves (filter vs Gaussian baseline around the estimate)
  baseline_sigma_deg: 10.0
  vsd: false              # VSD recall (renders the model twice per frame; needs depth)
  vsd_delta: 0.015        # metres
  vsd_tau: 0.02           # metres
  distribution_frame: null   # frame index of the rotation-distribution plot (null → middle frame)

output:
  save_overlay: false     # overlay.mp4: GT box red, particle RoIs green, model rendered at the estimate
  overlay_format: mp4     # mp4: streamed frame by frame (any length) | gif: held in memory (short sequences)
  overlay_every: 1        # every n-th frame into the overlay
  overlay_fps: 10.0
  plots: true             # auc_add.png, auc_adds.png, coverage.png, rotation_distribution.png

hydra:
  run:
    dir: ${paths.outputs}/track/${object.name}/${filter.variant}/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: ${paths.outputs}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  callbacks:
    failed_jobs:  # a multirun with a failed job exits non-zero once every job has run
      _target_: trainers.jobs.FailedJobsExit
  job:
    chdir: false
