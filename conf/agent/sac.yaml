# SAC (TorchRL SACLoss): tanh-normal actor, twin critics, automatic entropy tuning; explores with
# its own stochastic actor (no OU/Gaussian noise):  python train.py agent=sac
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
defaults:
  - ddpg
  - _self_

algo: sac
lr_actor: 3.0e-4
