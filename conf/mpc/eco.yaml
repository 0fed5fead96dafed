# The eco MPC: Zhu et al.'s MPC plus w_fuel * sum over the horizon of a convex VT-Micro surrogate
# (eco_torchrl/control/fuel_surrogate.py; python -m eco_torchrl.control.fuel_surrogate prints its fit).
# w_fuel chosen on the 29 validation events (python evaluate.py data=ngsim split=val policy=mpc mpc=eco
# mpc.w_fuel=W for W in 0.1 0.15 0.2 0.3): the largest fuel saving with no collision and at most 1 %
# less distance than the humans (training's select_max_lag_pct rule). Saving / distance vs human:
# 0.1: 20.1 % / +0.96 %, 0.15: 22.1 % / +0.39 %, 0.2: 23.7 % / -0.21 %, 0.3: 25.8 % / -1.68 % (fails),
# 1.0: 34.5 % / -13.1 % (fails). Never tuned on test.
defaults:
  - default
  - _self_
name: mpc_eco
w_fuel: 0.2
