# python -m eco_torchrl.calibrate [data=ngsim] [calibrate.method=cmaes|gradient] [calibrate.out=<path>]
# Fits the IDM on the training events; see eco_torchrl/control/calibration.py for the objective.
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: CalibrateConfig); this file sets only what differs from it.
defaults:
  - calibrate_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga     # the starting point (literature parameters)
  - safety: default
  - _self_
