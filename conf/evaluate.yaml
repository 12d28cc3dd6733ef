# Dataset runner: python -m trainers.evaluate dataset.name=<ycbv|tless|...> dataset.split=<test|test_primesense>
#                 filter=<rgbd|rgb|single_frame|...> preset=<smoke|cpu|paper> [protocol.keyframes=... | protocol.targets=...]
# Tracks every scene × object of a BOP split (every instance a target, every frame in order), scores the frames
# the protocol names and writes <output.dir>/<method>_<dataset>-<split>.csv (BOP results) and tables.{md,csv,json}.
# Each scene × object is a job under <output.dir>/jobs/ with its own run.json: a restart skips finished jobs.
# Models: the encoder + codebook of every object (python -m trainers.train -m object=bop object.obj_id=1,...,21).
defaults:
  - object: bop
  - filter: rgbd
  - boxes: gt              # | bop_detections | csv (conf/boxes)
  - preset: cpu
  - preset/track: ${preset}
  - _self_

seed: 0
device: cpu
progress: true            # tqdm bar per target
action: all               # all: track the jobs not finished, then collect | track | collect

dataset:
  name: ycbv              # the BOP dataset name (folder under BOP_ROOT, and the results file name)
  root: ${oc.env:BOP_ROOT,datasets/bop}/${.name}
  split: test             # the FULL video split: ycbv_test_all.zip → test; tless_test_primesense_all.zip → test_primesense
  scene_ids: null         # null → every scene of the split
  obj_ids: null           # null → every object annotated in a scored frame
  eval_models: models     # the models scored against (T-LESS: models; the tracker may train on models_cad)
  load_depth: true

protocol:                 # which frames are scored (every frame is tracked); neither → every annotated frame
  targets: null           # BOP test_targets_bop19.json
  keyframes: null         # YCB-Video toolbox image_sets/keyframe.txt (2,949 keyframes of the 12 test videos)

boxes:                    # the group's keys (conf/boxes: gt | bop_detections | csv), plus the association of
                          # several instances of one object into targets
  min_iou: 0.3            # a box continues a target's track when its IoU with the target's last box reaches this
  max_age: 10             # a target without a box for more images than this can be re-started by any left-over box

evaluation:
  symmetric_ids: auto     # ADD-S ids of the ADD(-S) column; auto: ycbv → 13,16,19,20,21 (PoseCNN), else models_info
  vsd: auto               # VSD errors per instance (renders twice per instance); auto: on for tless*
  vsd_delta: 0.015        # metres
  vsd_tau: 0.02           # metres
  curves: true            # tables_add.png / tables_adds.png: per-object accuracy–threshold curves
  bop_toolkit: false      # also run bop_toolkit's eval_bop19_pose on the CSV (needs bop_toolkit_lib)

shard:                    # scale-out: this process runs jobs i with i % count == index (then action=collect)
  index: 0
  count: 1

object:
  bop_root: ${dataset.root}
  name: ${dataset.name}_obj_${.obj_id}   # keys paths.models: outputs/models/<name>/<preset>

method: rbpf-${filter.variant}           # the results file's method ('_' dropped: rbpf-singleframe)

paths:
  outputs: outputs
  models: ${paths.outputs}/models/${object.name}/${preset_name}

output:
  dir: ${paths.outputs}/evaluate/${dataset.name}-${dataset.split}/${method}/${preset_name}

hydra:
  run:
    dir: ${output.dir}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: ${output.dir}/runs/multirun-${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  callbacks:
    failed_jobs:  # a sweep of shards with a failed job exits non-zero once every shard has run
      _target_: trainers.jobs.FailedJobsExit
  job:
    chdir: false
