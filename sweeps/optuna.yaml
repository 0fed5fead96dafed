# Hyperparameter search over the DDPG agent with hydra-optuna-sweeper (TPE, seeded).
# Objective (maximised): the validation score of each trial's best.pt, returned by train.py
# (metrics.json["training"]["best_val_score"]: validation events only, never test).
#   python train.py -m --config-dir sweeps --config-name optuna [hydra.sweeper.n_trials=40]
# The best trial and its test row (chosen on validation; test numbers are only reported):
#   python -m eco_torchrl.sweeps best outputs/multirun/<time>
# Hydra also writes the best parameters in outputs/multirun/<time>/optimization_results.yaml.
defaults:
  - config
  - override hydra/sweeper: optuna
  - override hydra/sweeper/sampler: tpe
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
threads: 1

hydra:
  sweeper:
    direction: maximize
    study_name: ecofollower_ddpg
    storage: null          # in memory; e.g. sqlite:///optuna.db to share or resume a study
    n_trials: 20
    n_jobs: 1              # trials per batch handed to the launcher (with hydra/launcher=joblib: parallel)
    sampler:
      seed: 0
    params:
      agent.lr_actor: tag(log, interval(1.0e-5, 1.0e-3))
      agent.lr_critic: tag(log, interval(1.0e-4, 1.0e-2))
      agent.tau: tag(log, interval(1.0e-3, 2.0e-2))
      agent.sigma_init: interval(0.2, 1.0)
      agent.batch_size: choice(64, 128, 256)
