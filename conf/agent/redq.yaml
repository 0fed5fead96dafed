# REDQ (TorchRL REDQLoss; Chen et al. 2021): 10 critics, the target a minimum over a random 2 of them, twice the
# default's update-to-data ratio (64 updates per 1,280 frames; the paper's 20 is out of a CPU budget):
#   python train.py agent=redq
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
defaults:
  - sac
  - _self_

algo: redq
num_critics: 10
updates_per_batch: 64
