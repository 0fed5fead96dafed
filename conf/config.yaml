# python train.py [data=ngsim] [reward.w_fuel=2] [seed=1] [logger=csv|none] [resume=<run dir>]
defaults:
  - train_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - agent: ddpg
  - logger: wandb
  - _self_

seed: 0
episodes: 3000        # training budget, as the paper
eval_interval: 250    # episodes between validation runs + checkpoints
early_stop: 0         # stop after N validations without a better score (0: off, the whole budget)
select_max_lag_pct: 1.0  # best.pt: highest validation reward/step with 0 collisions and <= 1 % distance lag
resume: null          # a previous run dir: continue from its last.pt
threads: 0            # torch threads (0: torch default)
fuel_models: null     # test-table fuel models, e.g. [vt_micro,hbefa4,phemlight5]; null: vt_micro (+ hbefa3, hbefa4, phemlight, phemlight5 with SUMO)
name: ecofollower

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
