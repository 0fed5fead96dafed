# A V2V preview of the leader (issue 28): the default configuration with the leader's next
# env.preview_s seconds in the actor's observation (env.obs lead_preview: its speeds at
# env.preview_points evenly spaced look-aheads, as offsets from its speed now; physics/observation.py),
# 5 seeds as one population:
#   python train.py -m --config-dir sweeps --config-name preview hydra/launcher=population threads=1
#   ... env.preview_s=2 env.preview_points=4     (another horizon: the value-of-information curve, docs/preview.md)
defaults:
  - config
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
env:
  obs: [v, gap, rel, lead_preview]
  preview_s: 5.0
  preview_points: 5

hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
