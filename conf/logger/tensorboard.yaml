# TensorBoard scalars and image grids under <run dir>/logs/ (+ the CSV logger).
# Needs the optional extra: pip install 'rbpf[tensorboard]'.   View: tensorboard --logdir outputs
defaults:
  - csv
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  name: logs
