# The paper's reward as published (fuel rate in mL/s unscaled, no falling-behind penalty).
# Trained with it, DDPG learns to stop when the gap is large: see README.
# r = w_ttc*F_ttc + w_headway*F_headway + w_fuel*F_fuel + w_jerk*F_jerk - collision_penalty*collision
# Every default lives in its dataclass (eco_torchrl/physics/reward.py: RewardParams); this file sets only what differs from it.
w_headway: 1.0        # the paper's weights are all 1
headway_mu: 0.4226      # F_headway = lognormal pdf(h; mu, sigma), -1 for h <= 0
headway_sigma: 0.5436   # paper (0.43659 in Zhu et al. 2020 code)
headway_max: .inf
fuel_scale: 1.0         # F_fuel = -VT-Micro fuel rate [mL/s] / fuel_scale
w_far: 0.0              # no catch-up term in the paper (eco_torchrl: w_far * -log(1 + [gap - far_gap0 - headway_max*v]_+ / far_scale))
