# The default configuration over 5 seeds on the paper's split (reproducibility across seeds):
#   python train.py -m --config-dir sweeps --config-name seeds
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
      seed: 0,1,2,3,4
