# The eco MPC: Zhu et al.'s MPC plus w_fuel * sum over the horizon of a convex VT-Micro surrogate
# (eco_torchrl/control/fuel_surrogate.py; python -m eco_torchrl.control.fuel_surrogate prints its fit).
# w_fuel chosen on the validation events (docs/proposed/mpc.md), never on test.
defaults:
  - default
  - _self_
name: mpc_eco
w_fuel: 0.5
