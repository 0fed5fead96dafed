# The MPC of Zhu et al. (2020), github.com/MeixinZhu/Velocity_control MPC_acc.ipynb (eco_torchrl/control/mpc.py).
# python evaluate.py policy=mpc [mpc=eco]. Action bounds: env.a_min..env.a_max (theirs: +-3 m/s^2).
name: mpc          # row name in metrics.json / table.md
horizon: 10        # steps of env.dt (0.1 s): N = 10 (theirs)
headway: 1.2       # s desired time gap: desired spacing = headway * v + standstill (theirs: hdw = 1.2, d0 = 0)
standstill: 0.0    # m
gap_scale: 10.0    # m spacing-error normaliser (theirs: xr_max = 10)
rel_scale: 8.0     # m/s relative-speed normaliser (theirs: vr_max = 8)
jerk_scale: 60.0   # m/s^3 jerk normaliser (theirs: jerk_max = 60; a normaliser, not a bound)
w_gap: 1.0         # weights (theirs: all 1)
w_rel: 1.0
w_jerk: 1.0
jerk_prev: false   # also penalise the jump from the last applied acceleration (not in theirs)
v_max: 41.0        # m/s speed bound over the horizon (theirs)
gap_min: 0.0       # m predicted spacing >= gap_min (theirs: xr >= 0), soft here (see slack_*)
slack_l1: 10.0      # exact-penalty cost of the spacing slack: per m, and per m^2
slack_l2: 1.0
w_fuel: 0.0        # > 0: the eco variant (conf/mpc/eco.yaml)
fuel_v_max: 22.0   # m/s top of the fuel surrogate's fit grid (training events' top speed: 21.2)
fuel_deg: 3        # polynomial degree in v of the surrogate's coefficients
eps_abs: 1.0e-4    # OSQP tolerances. eps_rel = 0: a relative tolerance scales with |q| (the slack cost)
eps_rel: 0.0       #   and, over the Hessian's smallest eigenvalue (0.007), left errors of 0.05 m/s^2 in u
max_iter: 10000
polish: true       # polishing (an active-set refinement) makes the solution exact to ~1e-6 m/s^2
