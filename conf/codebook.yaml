# Codebooks on demand: python -m trainers.codebook object=<name> preset=<name> action=<build|evaluate|bench>
# Same groups and keys as train.yaml (the preset fixes the network and the grid).
defaults:
  - train
  - _self_

action: build             # build | evaluate (build if needed, then lookup accuracy) | bench
rebuild: false            # rebuild a codebook whose provenance key does not match instead of refusing
encoder: ${paths.models}/encoder.pt

hydra:
  run:
    dir: ${paths.outputs}/codebook/${object.name}/${preset_name}
  sweep:                  # its own folders: a codebook job must not write into a training job's run.json
    dir: ${paths.outputs}/codebook/multirun
    subdir: ${object.name}/${preset_name}/${hydra.job.num}
