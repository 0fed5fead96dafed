# Learning from the oracle (issue 28, rl/levers/demonstrations.py): the default configuration with the oracle's
# plans on the training events as demonstrations. First solve them (about a minute with IPOPT):
#   python -m eco_torchrl.oracle data=ngsim split=train hydra.run.dir=outputs/oracle/train
# then 5 seeds as one population per setting (behaviour-cloning pretraining, with and without the
# TD3+BC-style term in the actor loss):
#   python train.py -m --config-dir sweeps --config-name oracle_bc hydra/launcher=population threads=1 agent.bc_weight=0,4
# compared with the default's seeds 0-4 in docs/preview.md ("Learning from the oracle").
defaults:
  - config
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
agent:
  demo_oracle: outputs/oracle/train
  bc_pretrain_steps: 3000
  bc_weight: 4.0
  bc_anneal_frac: 0.5

hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
