# python train.py [data=ngsim] [reward.w_fuel=2] [seed=1] [logger=csv|none] [resume=<run dir>]
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: TrainConfig); this file sets only what differs from it.
defaults:
  - train_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - platoon: default
  - agent: ddpg
  - logger: wandb
  - _self_


hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
