# No safety layer: the policy's action, clamped to [env.a_min, env.a_max], is applied as is
# (the behaviour before the safety layer existed).
# Every default lives in its dataclass (eco_torchrl/params.py: SafetyParams); this file sets only what differs from it.
enabled: false
