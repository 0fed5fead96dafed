# TD3 (TorchRL TD3Loss): twin critics (clipped double Q), target policy smoothing, delayed actor
# updates; the rest as DDPG:  python train.py agent=td3
defaults:
  - ddpg
  - _self_

algo: td3
policy_delay: 2           # critic updates per actor + target update
policy_noise: 0.2         # target smoothing noise, in units of the action range (TorchRL's convention)
noise_clip: 0.5
