# No safety layer: the policy's action, clamped to [env.a_min, env.a_max], is applied as is
# (the behaviour before the safety layer existed).
enabled: false
leader_decel: 8.0
reaction_time: 0.3
standstill_gap: 2.0
buffer_action: applied
penalty: 0.0
