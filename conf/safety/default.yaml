# The safety filter (eco_torchrl/physics/safety.py): caps the commanded acceleration so that the
# follower can always stop behind the leader, even if the leader brakes at leader_decel, with a
# standstill gap left. Rule: RSS longitudinal safe distance (Shalev-Shwartz et al. 2017), exact
# on the simulator's 0.1 s grid. It wraps every controlled model (RL policy, IDM, MPC), in
# training and in evaluation; it may brake down to env.a_emergency. safety=none switches it off.
# Every default lives in its dataclass (eco_torchrl/params.py: SafetyParams); this file sets only what differs from it.
