# Critic-only inputs (issue 28, agent.critic_obs): the default actor (v, gap, rel), and a critic that also
# sees the leader's next env.preview_s seconds during training (the asymmetric actor-critic of the
# field's controllers): the exported policy needs only the actor's inputs. 5 seeds as one population:
#   python train.py -m --config-dir sweeps --config-name critic_preview hydra/launcher=population threads=1
# compared with the default's seeds 0-4 and with sweeps/preview.yaml (the actor itself sees the preview)
# in docs/preview.md.
defaults:
  - config
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
env:
  preview_s: 5.0
  preview_points: 5
agent:
  critic_obs: [lead_preview]

hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
