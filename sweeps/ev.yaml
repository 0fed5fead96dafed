# An eco-follower trained for an electric car: the reward's energy term is the torch power model of
# FASTSim's Tesla Model 3 (power:<vehicle>, physics/vehicle_energy.py), 5 seeds as one population:
#   python train.py -m --config-dir sweeps --config-name ev hydra/launcher=population
# Its test tables carry VT-Micro and the same power model (evaluate.py with fastsim:<vehicle> gives
# FASTSim's own; docs/energy.md).
defaults:
  - config
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
reward:
  fuel_model: "power:2022 Tesla Model 3 RWD thrml"
fuel_models: [vt_micro, "power:2022 Tesla Model 3 RWD thrml"]

hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
