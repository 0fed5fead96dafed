# python -m eco_torchrl.stress [policy=idm|checkpoint] [checkpoint=<run dir>] [safety=default|none] [mode=run|falsify]
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: StressConfig); this file sets only what differs from it.
defaults:
  - stress_schema
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - platoon: default
  - _self_
