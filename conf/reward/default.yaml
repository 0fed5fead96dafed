# Defaults of eco_torchrl (see conf/reward/paper.yaml for the paper's exact reward and README for why).
# r = w_ttc*F_ttc + w_headway*F_headway + w_fuel*F_fuel + w_jerk*F_jerk - collision_penalty*collision
# Every default lives in its dataclass (eco_torchrl/physics/reward.py: RewardParams); this file sets only what differs from it.
