# Reward-weight ablation of w_ttc (w_fuel=1) x 3 seeds (12 runs), through joblib:
#   python train.py -m --config-dir sweeps --config-name reward_ablation_ttc
defaults:
  - reward_ablation
  - _self_

hydra:
  sweeper:
    params:
      reward.w_fuel: 1
      reward.w_ttc: 0,0.5,2,4     # 1 is reward_ablation's w_fuel=1 point (the defaults)
