# Reward-weight ablation, fuel weight x 3 seeds (15 runs), in parallel through hydra-joblib-launcher
# (pip install -e '.[sweeps]'; hydra/launcher=basic runs them one after another without it):
#   python train.py -m --config-dir sweeps --config-name reward_ablation
# The other weights: reward_ablation_ttc / _headway / _jerk (each keeps w_fuel=1 and sweeps its own weight).
# Summarise: python -m eco_torchrl.report outputs/multirun/<time>
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
threads: 1   # one torch thread per job: n_jobs jobs share the cores
fuel_models: [vt_micro]   # the test table's fuel columns (null: every SUMO model too, slower)

hydra:
  launcher:
    n_jobs: 2   # parallel jobs (processes); set to the number of cores
  sweeper:
    params:
      reward.w_fuel: 0,0.5,1,2,4
      seed: 0,1,2
