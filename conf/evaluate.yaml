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
idm_extra: []   # more IDM rows, e.g. [calibrated_ngsim] (python -m eco_torchrl.calibrate)
seed: 0
fuel_models: null     # test-table fuel models, e.g. [vt_micro,hbefa4,phemlight5]; null: vt_micro (+ hbefa3, hbefa4, phemlight, phemlight5 with SUMO)

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
