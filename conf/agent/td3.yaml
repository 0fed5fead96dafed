# TD3 (TorchRL TD3Loss): twin critics (clipped double Q), target policy smoothing, delayed actor
# updates; the rest as DDPG:  python train.py agent=td3
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
defaults:
  - ddpg
  - _self_

algo: td3
