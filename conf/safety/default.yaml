# The safety filter (eco_torchrl/physics/safety.py): caps the commanded acceleration so that the
# follower can always stop behind the leader, even if the leader brakes at leader_decel, with a
# standstill gap left. Rule: RSS longitudinal safe distance (Shalev-Shwartz et al. 2017), exact
# on the simulator's 0.1 s grid. It wraps every controlled model (RL policy, IDM, MPC), in
# training and in evaluation; it may brake down to env.a_emergency. safety=none switches it off.
enabled: true
leader_decel: 8.0     # m/s^2 assumed hardest leader braking: full braking, mu*g with mu ~ 0.8
                      # (Treiber & Kesting 2013, ch. 15), the same car class as the follower
reaction_time: 0.3    # s follower response time (RSS rho; 0.2-0.5 s usual for automated vehicles)
standstill_gap: 2.0   # m gap kept at standstill: IDM jam distance s0 = 2 m (Treiber et al. 2000)
buffer_action: applied  # DDPG replay stores the applied (filtered) action | policy: the actor's own
penalty: 0.0          # reward - penalty * (a_policy - a_applied) on interventions (training only)
