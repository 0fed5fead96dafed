# TQC (TorchRL TQCLoss; Kuznetsov et al. 2020): 5 distributional critics of 25 atoms, the top 2 atoms per critic
# dropped from the pooled target:  python train.py agent=tqc
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
defaults:
  - sac
  - _self_

algo: tqc
num_critics: 5
