# Beyond I-80: what makes the policy keep its own margin and stay economical off the NGSIM events,
# one change at a time, 3 seeds each, selected on the validation events and validation stress scenarios
# (docs/generalization.md has the commands and the results):
#   python train.py -m --config-dir sweeps --config-name beyond safety.penalty=0.5
# Summarise: python -m eco_torchrl.report outputs/multirun/<time>
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
threads: 1   # one torch thread per job: n_jobs jobs share the cores
fuel_models: [vt_micro]

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      seed: 0,1,2
