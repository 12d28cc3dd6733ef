# lightning.pytorch.Trainer arguments (plus ckpt_every_n_steps for ModelCheckpoint).
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: bf16-mixed     # ~3x faster per step than 32-true on AMX CPUs; 32-true where the CPU emulates bf16 (rbpf.precision)
max_steps: 1000
val_check_interval: 500   # steps (the training stream is endless)
log_every_n_steps: 10
ckpt_every_n_steps: 200
num_sanity_val_steps: 0
enable_progress_bar: true
