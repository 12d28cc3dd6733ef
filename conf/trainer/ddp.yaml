# Several GPUs / nodes: each rank renders its own stream (seed, rank, worker id).
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: -1
num_nodes: 1
strategy: ddp
precision: 16-mixed
