# python -m eco_torchrl.calibrate [data=ngsim] [calibrate.method=cmaes|gradient] [calibrate.out=<path>]
# Fits the IDM on the training events; see eco_torchrl/calibrate.py for the objective.
defaults:
  - calibrate_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga     # the starting point (literature parameters)
  - safety: default
  - _self_

seed: 0
calibrate:
  method: cmaes       # cmaes | gradient
  generations: 60     # cmaes
  population: 16      # cmaes: candidates per generation, evaluated as one batch
  sigma: 0.2          # cmaes: initial step, share of each bound's width
  iterations: 60      # gradient: Adam steps
  lr: 0.1             # gradient: Adam learning rate
  w_speed: 1.0        # weight of the speed NRMSE beside the gap NRMSE
  collision_penalty: 10.0  # per share of collided events
  bounds:
    v0: [10.0, 45.0]
    T: [0.3, 3.0]
    a: [0.1, 4.0]
    b: [0.1, 5.0]
    delta: [1.0, 8.0]
    s0: [0.1, 6.0]
  out: null           # default conf/idm/calibrated_<data.source>.yaml
  threads: 1
