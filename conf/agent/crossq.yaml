# CrossQ (TorchRL CrossQLoss; Bhatt et al. 2024): SAC without target networks, batch-renormalised critics fed
# the current and next states in one batch, delayed actor updates:  python train.py agent=crossq
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
defaults:
  - sac
  - _self_

algo: crossq
critic_hidden: [256, 256]
lr_actor: 1.0e-3
policy_delay: 3
