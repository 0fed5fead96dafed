# python -m eco_torchrl.sumo {idm,policy} [data=ngsim] [sumo.step_method=both|euler|ballistic] [checkpoint=<run>]
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: SumoAppConfig); this file sets only what differs from it.
defaults:
  - sumo_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - platoon: default
  - _self_
