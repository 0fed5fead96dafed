# Sensitivity to the split: random splits of all events with train ratio 0.5 .. 0.8, 3 split seeds
# (12 runs; the test events change with the split, so rows compare within a ratio), through joblib:
#   python train.py -m --config-dir sweeps --config-name split_ratio
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: random
threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      data.train_ratio: 0.5,0.6,0.7,0.8
      data.split_seed: 0,1,2
