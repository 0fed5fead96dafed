# SAC (TorchRL SACLoss): tanh-normal actor, twin critics, automatic entropy tuning; explores with
# its own stochastic actor (no OU/Gaussian noise):  python train.py agent=sac
defaults:
  - ddpg
  - _self_

algo: sac
lr_actor: 3.0e-4
lr_critic: 1.0e-3
alpha_init: 1.0
lr_alpha: 3.0e-4
target_entropy: null      # null: -(action dim), TorchRL's "auto"
