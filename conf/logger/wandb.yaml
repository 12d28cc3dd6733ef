# Weights & Biases (+ the CSV logger). Needs the optional extra: pip install 'rbpf[wandb]'.
# offline: true writes under <run dir>/wandb (sync later with `wandb sync`); set false and `wandb login` to stream.
defaults:
  - csv
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: rbpf
  offline: true
  log_model: false
