# CSV metrics under <run dir>/logs/version_N/ (the default; image grids saved there as PNG).
# Each entry is a Lightning logger built from its _target_; save_dir is the run folder (set by the entry point).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  name: logs
