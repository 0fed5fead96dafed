# Fuel weight x seed on the paper's split (9 runs, run one after another by Hydra's basic launcher):
#   python train.py -m --config-dir sweeps --config-name fuel_weight
# Each run writes metrics.json in outputs/multirun/<time>/<job number>/; summarise with
#   python -m eco_torchrl.report outputs/multirun/<time>
defaults:
  - config
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper

hydra:
  sweeper:
    params:
      reward.w_fuel: 0.5,1,2
      seed: 0,1,2
