# MLflow (+ the CSV logger). Needs the optional extra: pip install 'rbpf[mlflow]'.
# A local file store by default (mlflow ui --backend-store-uri outputs/mlruns); point tracking_uri at a server.
defaults:
  - csv
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  experiment_name: rbpf
  tracking_uri: file:${paths.outputs}/mlruns
