# python evaluate.py [data=ngsim] [policy=human|idm|all|checkpoint|mpc] [mpc=eco] [checkpoint=<path>]
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: EvalConfig); this file sets only what differs from it.
defaults:
  - eval_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - platoon: default
  - mpc: default
  - _self_


hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
