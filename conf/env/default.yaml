# The simulator's settings (dt, action bounds, a_emergency, v_min, gap_update, the fuel clip,
# num_envs, eval_batch). Their defaults and what each means have one home: the dataclass
# EnvConfig in eco_torchrl/params.py (the env group's schema). This file selects the group and
# sets nothing; change a value on the command line (env.a_max=3 env.num_envs=128) or in a config
# of this group of your own (conf/env/<name>.yaml, then env=<name>).
