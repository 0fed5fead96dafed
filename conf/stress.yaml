# python -m eco_torchrl.stress [policy=idm|checkpoint] [checkpoint=<run dir>] [safety=default|none] [mode=run|falsify]
defaults:
  - stress_schema
  - reward: default
  - env: default
  - idm: ngsim_ga
  - safety: default
  - _self_

policy: idm            # idm | checkpoint (implied by checkpoint=<run dir or .pt>)
checkpoint: null
mode: run              # run: the families below; falsify: search for avoidable collisions
n_per_family: 1500     # random scenarios per family (8 families: 12,000 in all)
families: [stop_and_go, hard_brake, cut_in, cut_out, speed_range, long, noise, initial_gap]  # + pull_away (issue 15's probe)
seed: 0
threads: 1             # torch threads
falsify:
  method: cmaes        # cmaes (the cmaes package) | random
  generations: 8
  popsize: 64          # candidates per generation, one env batch
  sigma: 0.3           # CMA-ES initial step in the unit parameter cube
  families: [stop_and_go, hard_brake, cut_in, cut_out, speed_range, long, noise, initial_gap]
  worst: 5             # worst cases written per family (worst_cases/<family>.npz)
