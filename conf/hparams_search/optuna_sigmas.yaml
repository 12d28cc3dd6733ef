# @package _global_
# Tune the likelihood width σ (similarity_sigma) and the rotation prior's blur (rotation_sigma_deg) with Optuna:
# 6 trials of a TPE sampler, each one tracking run that returns `optimized_metric` (needs the optional extra:
# pip install 'rbpf[optuna]'). Results: the sweep folder's optimization_results.yaml; per trial, its run folder.
#   python -m trainers.track -m hparams_search=optuna_sigmas [preset=cpu] [optimized_metric=add_auc]
# A metric where lower is better (rot_err_deg, trans_err_cm) needs hydra.sweeper.direction=minimize with it.
# Replicates: a seed list here would become one more searched parameter (TPE would pick the easiest sequence);
# check the best σs afterwards with a basic sweep over seeds and trainers.compare.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: add_auc

hydra:
  sweeper:
    direction: maximize
    n_trials: 6
    n_jobs: 1
    study_name: rbpf_sigmas
    storage: null
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 3
    params:
      filter.similarity_sigma: interval(0.02, 0.2)
      filter.rotation_sigma_deg: interval(2.0, 15.0)
