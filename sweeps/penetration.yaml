# The string's saving against penetration: 10-car strings with 1, 2 and 5 controlled cars (the rest
# human drivers: platoon.driver), every model row of evaluate.py (docs/platoon.md):
#   python evaluate.py -m --config-dir sweeps --config-name penetration checkpoint=pretrained
#   python -m eco_torchrl.report strings outputs/multirun/<time>
# 0 of 10 is the baseline itself (the recorded human first, the drivers behind it): 0 saving.
defaults:
  - evaluate
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
fuel_models: [vt_micro]

hydra:
  sweep:
    dir: outputs/multirun/penetration/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      platoon.pattern: "'av human*9','av human*4 av human*4','av human av human av human av human av human'"
