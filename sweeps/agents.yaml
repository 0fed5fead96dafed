# DDPG (the paper's algorithm, the default), TD3 and SAC x 3 seeds (9 runs), through joblib:
#   python train.py -m --config-dir sweeps --config-name agents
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
    n_jobs: 2   # parallel jobs (processes); set to the number of cores
  sweeper:
    params:
      agent: ddpg,td3,sac
      seed: 0,1,2
