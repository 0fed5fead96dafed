# SAC (TorchRL SACLoss): tanh-normal actor, twin critics, automatic entropy tuning; explores with
# its own stochastic actor (no OU/Gaussian noise):  python train.py agent=sac
defaults:
  - ddpg
  - _self_

algo: sac
lr_actor: 3.0e-4
lr_critic: 1.0e-3
alpha_init: 0.1           # entropy temperature; the reward is ~0.4 per step, so TorchRL's sota 1.0 would
lr_alpha: 3.0e-3          # swamp it, and 17k updates (not sota's 1M) need a faster temperature step
target_entropy: null      # null: -(action dim), TorchRL's "auto"
