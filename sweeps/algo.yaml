# DDPG settings: exploration noise x update-to-data ratio x 2 seeds (12 runs), through joblib:
#   python train.py -m --config-dir sweeps --config-name algo
# For a search over the continuous hyperparameters see sweeps/optuna.yaml.
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      agent.noise: ou,gaussian
      agent.updates_per_batch: 16,32,64
      seed: 0,1
