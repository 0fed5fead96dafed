# python -m eco_torchrl.oracle [data=ngsim] [split=test] [oracle.solver=ipopt|torch] [oracle.gap_rule=headway] [oracle.objective=power:<vehicle>]
# The fuel-optimal follower with the whole lead trajectory known (eco_torchrl/control/oracle/problem.py).
# Demonstrations for agent.demo_oracle (docs/oracle.md): split=train with the run's data settings.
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
