# Issue 15: what makes the policy catch up instead of stalling behind a leader that pulls away.
# The catch-up reward term (reward.w_far) x far-behind training starts (env.far_start_prob) x seeds,
# each selected on the validation events plus 16 validation stress scenarios per family
# (val_stress, seeded apart from the stress suite's evaluation seeds):
#   python train.py -m --config-dir sweeps --config-name catch_up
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
val_stress:
  n_per_family: 16

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      reward.w_far: 0,1
      env.far_start_prob: 0,0.2
      seed: 0,1,2
