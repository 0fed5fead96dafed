# Training for the string behind (docs/platoon.md): five human drivers behind the car in training and in
# every evaluation, the string term reward.w_fuel_behind x 5 seeds (20 runs), as one population:
#   python train.py -m --config-dir sweeps --config-name string hydra/launcher=population hydra.launcher.max_size=20
#   python -m eco_torchrl.report outputs/multirun/<time> --against reward.w_fuel_behind=0
# w_fuel_behind = 0 is the default policy (the drivers behind then change nothing in its training).
defaults:
  - seeds
  - _self_

platoon:
  pattern: av human*5
generalization: false

hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
      reward.w_fuel_behind: 0,0.5,1,2
