# python -m eco_torchrl.oracle [data=ngsim] [split=test] [oracle.solver=ipopt|torch] [oracle.gap_rule=headway] [oracle.objective=power:<vehicle>]
# The fuel-optimal follower with the whole lead trajectory known (eco_torchrl/control/oracle/problem.py).
# Demonstrations (docs/oracle.md): split=train relabel.checkpoint=<run> solves from a policy's states (DAgger-style);
# stress.seed=<training seed> stress.n=<per family> solves stress scenarios instead of the data's events.
# Every default lives in its dataclass (eco_torchrl/params.py and eco_torchrl/apps/config.py: OracleAppConfig); this file sets only what differs from it.
defaults:
  - oracle_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - platoon: default  # the drivers behind: the string's oracle (platoon.pattern='av human*5')
  - safety: default   # the gap rule's parameters (gap_rule=safety) and the IDM row's filter
  - _self_


hydra:
  run:
    dir: outputs/oracle/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/oracle/${now:%Y-%m-%d_%H-%M-%S}
