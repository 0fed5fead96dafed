# python evaluate.py [data=ngsim] [policy=human|idm|all|checkpoint|mpc] [mpc=eco] [checkpoint=<path>]
defaults:
  - eval_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - mpc: default
  - _self_

policy: all
checkpoint: null
split: test
seed: 0

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
