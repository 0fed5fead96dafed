# python -m eco_torchrl.sumo {idm,policy} [data=ngsim] [sumo.step_method=both|euler|ballistic] [checkpoint=<run>]
defaults:
  - sumo_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - _self_

mode: idm
checkpoint: null
split: test
threads: 1
sumo:
  step_method: both  # both | euler | ballistic (ballistic reproduces the env's trapezoid gap update)
  road_length: 10000.0
  use_libsumo: true
  progress_every: 100
  emergency_decel: null  # m/s^2 SUMO emergencyDecel of the IDM follower; null: -env.a_min (the project clamp); SUMO default 9
