# python -m eco_torchrl.oracle [data=ngsim] [split=test] [oracle.solver=ipopt|torch] [oracle.gap_rule=headway]
# The fuel-optimal follower with the whole lead trajectory known (eco_torchrl/oracle/problem.py).
defaults:
  - oracle_schema
  - data: synthetic
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default   # the gap rule's parameters (gap_rule=safety) and the IDM row's filter
  - _self_

split: test
seed: 0
threads: 1          # torch threads of the main process (IPOPT workers use 1 each)
oracle:
  gap_rule: safety  # safety: the safety layer's required_gap (cfg.safety) | headway: s0 + h_min*v
  s0: 2.0           # m, headway rule: IDM jam distance (Treiber et al. 2000), as safety.standstill_gap
  h_min: 1.0        # s, headway rule
  jerk_max: 2.5     # m/s^3: ISO 15622 (ACC) comfort limit on the rate of change of acceleration
  end_margin_m: 0.0 # m the oracle may end behind the human's end position
  slack_penalty: 100.0  # mL per m and step of gap-rule relaxation (exact L1 penalty; only where infeasible)
  fuel_blend: 0.05  # m/s^2 smoothing width of the fuel clip and of VT-Micro's switch at a = 0 (solvers only)
  solver: ipopt     # ipopt (CasADi, per event, joblib) | torch (batched augmented Lagrangian, L-BFGS)
  n_jobs: 2         # IPOPT processes
  max_iter: 3000
  tol: 1.0e-8
  compare_events: 20  # solve the first k events with the other solver too, report the difference (0: off)
  torch_outer: 6
  torch_inner: 200
  torch_rho: 100.0
  torch_coarse: 10 # torch: a first stage with the plan linear between knots this many steps apart (1: off)
  check_tol: 1.0e-3 # tolerance of the constraint check on the env replay (float32)

hydra:
  run:
    dir: outputs/oracle/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/oracle/${now:%Y-%m-%d_%H-%M-%S}
