# The selection rule's input (eco_torchrl/report/select.py, docs/selection.md): each trained run evaluated on
# the validation events under VT-Micro, HBEFA4 and FASTSim's Ford Fusion, with five human drivers behind it:
#   python evaluate.py -m --config-dir sweeps --config-name select checkpoint=<run>,<run>,...
#   python -m eco_torchrl.report select outputs/multirun/select/<time> [--against '<setting>']
# (HBEFA4 needs the sumo extra, the Ford Fusion the fastsim extra: pip install -e '.[sumo,fastsim]')
defaults:
  - evaluate
  - _self_

data:
  source: ngsim
  dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
  split: paper
split: val
fuel_models: [vt_micro, hbefa4, "fastsim:2012_Ford_Fusion"]
platoon:
  pattern: av human*5

hydra:
  sweep:
    dir: outputs/multirun/select/${now:%Y-%m-%d_%H-%M-%S}
